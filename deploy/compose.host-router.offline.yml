# Either host of the two-host pattern without a registry (deploy/compose.sh with PINNBOT_HOST_SIDE):
# docker-compose.offline.yml runs the router from the project image, and this file has that router
# start from the host's Zenoh configuration (deploy/zenoh/<side>-host.json5, mounted by
# deploy/compose.<side>-host.yml) as zenohd does with `-c`: listen, links to the other router,
# no multicast.
#
#   PINNBOT_HOST_SIDE=robot PINNBOT_ROBOT_HOST_ADDR=<addr> deploy/compose.sh up
#   = docker compose -f docker-compose.yml -f docker-compose.offline.yml \
#       -f deploy/compose.robot-host.yml -f deploy/compose.host-router.offline.yml up -d
services:
  zenoh:
    command: ["python", "-m", "services.stack", "--router-only", "--config", "/etc/zenoh/pinnbot.json5"]
