# The compute host of a two-host deployment (README "Two hosts"): the Zenoh router, linked to the
# robot host's, pinn, the orchestrator and the gateway; sim_robot and perception run on the robot
# host (deploy/compose.robot-host.yml).
#
#   PINNBOT_ROBOT_HOST_ADDR=<the robot host's address> PINNBOT_API_TOKEN=<a secret> \
#     docker compose -f docker-compose.yml -f deploy/compose.compute-host.yml up -d
#
# Outbound TCP 7447 to the robot host; nothing inbound but the gateway's 8080, which the base file
# publishes on 127.0.0.1 (reach it through a reverse proxy or an SSH tunnel). The router starts
# from deploy/zenoh/compute-host.json5, which connects to `robot-host:7447`; the name is mapped
# to PINNBOT_ROBOT_HOST_ADDR here.

services:
  zenoh:
    command: ["-c", "/etc/zenoh/pinnbot.json5", "--rest-http-port=8000"]
    volumes:
      - ./deploy/zenoh/compute-host.json5:/etc/zenoh/pinnbot.json5:ro   # paths are the first file's folder's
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
