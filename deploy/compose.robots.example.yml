# A second robot for docker-compose.yml: its own sim_robot and perception, the loop and the gateway
# serving both (pinn serves every robot without a setting: it reads their descriptions).
#
#   PINNBOT_API_TOKEN=<a secret> docker compose -f docker-compose.yml -f deploy/compose.robots.example.yml up
#
# Copy the two services per further robot (a new id, PINNBOT_INSTANCE = the id, so that the
# liveliness and stats keys do not collide; PINNBOT_ZENOH_LISTEN on the new service's name) and add
# the id to both ROBOTS lists. Each peer listens on its service name, which its certificate must
# carry: `pki --compose` has sim_robot_arm1 and perception_arm1; a third robot's names come with
# `PINNBOT_PKI_ARGS="--name sim_robot=sim_robot_arm2 --name perception=perception_arm2"`. The
# `make up ROBOTS="..."` launcher does the same for the embedded stack (services/stack/robots.py).

services:
  sim_robot_arm1:
    extends:
      file: docker-compose.yml   # paths of an override file are the first file's folder's
      service: sim_robot
    environment:
      PINNBOT_SIM_ROBOT_ID: arm1
      PINNBOT_INSTANCE: arm1
      PINNBOT_ZENOH_LISTEN: tls/sim_robot_arm1:0   # its service name, in sim_robot's certificate
      PINNBOT_ARM: planar2r
      PINNBOT_SIM_LINK_LENGTHS: "[0.3, 0.25]"
    healthcheck:
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('sim_robot', 'arm1'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  perception_arm1:
    extends:
      file: docker-compose.yml   # paths of an override file are the first file's folder's
      service: perception
    environment:
      PINNBOT_PERCEPTION_ROBOT_ID: arm1
      PINNBOT_INSTANCE: arm1
      PINNBOT_ZENOH_LISTEN: tls/perception_arm1:0
    healthcheck:
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('perception', 'arm1'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  orchestrator:
    environment:
      PINNBOT_ORCHESTRATOR_ROBOTS: arm0,arm1

  gateway:
    environment:
      PINNBOT_GATEWAY_ROBOTS: arm0,arm1
