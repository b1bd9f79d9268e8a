# The robot host of a two-host deployment (README "Two hosts"): the Zenoh router, sim_robot and
# perception; pinn, the orchestrator and the gateway run on the compute host
# (deploy/compose.compute-host.yml), whose router links to this one.
#
#   PINNBOT_ROBOT_HOST_ADDR=<this host's address the compute host reaches> \
#     docker compose -f docker-compose.yml -f deploy/compose.robot-host.yml up -d
#
# Open TCP 7447 on that address to the compute host (and to nobody else: the bus carries no
# authentication here). The router starts from deploy/zenoh/robot-host.json5.

services:
  zenoh:
    command: ["-c", "/etc/zenoh/pinnbot.json5", "--rest-http-port=8000"]
    volumes:
      - ./deploy/zenoh/robot-host.json5:/etc/zenoh/pinnbot.json5:ro   # paths are the first file's folder's
    ports:
      # Besides the base file's 127.0.0.1:7447 (tools on this host): the compute host's router.
      - "${PINNBOT_ROBOT_HOST_ADDR:?set PINNBOT_ROBOT_HOST_ADDR, the address the compute host connects to}:7447:7447"

  # The compute side is not started here (`--profile compute-host` would, for a one-host test).
  pinn:
    profiles: ["compute-host"]
  orchestrator:
    profiles: ["compute-host"]
  gateway:
    profiles: ["compute-host"]
