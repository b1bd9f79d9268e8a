# The compute host of a two-host deployment (README "Two hosts"): the Zenoh router, linked to the
# robot host's, pinn, the orchestrator and the gateway; sim_robot and perception run on the robot
# host (deploy/compose.robot-host.yml).
#
#   PINNBOT_HOST_SIDE=compute PINNBOT_ROBOT_HOST_ADDR=<the robot host's address> PINNBOT_API_TOKEN=<a secret> \
#     deploy/compose.sh up
#   = docker compose -f docker-compose.yml [-f docker-compose.offline.yml] -f deploy/compose.compute-host.yml up -d
#
# Outbound TCP 7447 to the robot host; nothing inbound but the gateway's 8080, which the base file
# publishes on 127.0.0.1 (reach it through a reverse proxy or an SSH tunnel). The router starts
# from zenohd-compute.json5 of the `pki --compose` folder (the same folder as the robot host's:
# one CA), which is the base file's configuration and a link to tls/robot-host:7447, retried for
# ever; the name is mapped to PINNBOT_ROBOT_HOST_ADDR here and is in the router's certificate.

services:
  zenoh:
    configs:
      - {source: zenohd_compute, target: /etc/zenoh/pinnbot.json5}   # replaces the base file's
    extra_hosts:
      - "robot-host:${PINNBOT_ROBOT_HOST_ADDR:?set PINNBOT_ROBOT_HOST_ADDR, the robot host's address}"

  # The robot side is not started here; the gateway waits for it no longer (it reaches
  # sim_robot across the router link, whenever that is up).
  sim_robot:
    profiles: ["robot-host"]
  perception:
    profiles: ["robot-host"]
  gateway:
    depends_on:
      sim_robot:
        condition: service_healthy
        required: false
      perception:
        condition: service_healthy
        required: false

configs:
  zenohd_compute:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/zenohd-compute.json5
