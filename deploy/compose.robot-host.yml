# The robot host of a two-host deployment (README "Two hosts"): the Zenoh router, sim_robot and
# perception; pinn, the orchestrator and the gateway run on the compute host
# (deploy/compose.compute-host.yml), whose router links to this one.
#
#   PINNBOT_HOST_SIDE=robot PINNBOT_ROBOT_HOST_ADDR=<this host's address the compute host reaches> \
#     deploy/compose.sh up
#   = docker compose -f docker-compose.yml [-f docker-compose.offline.yml] -f deploy/compose.robot-host.yml up -d
#
# The link is mutual TLS with the access rules, as every link of docker-compose.yml: the router
# listens on tls/0.0.0.0:7447 (the base file's zenohd.json5) and asks the compute host's router
# for a certificate of the same CA. Both hosts use ONE folder of `pki --compose` (its router
# certificate carries the name `robot-host` the compute host dials): make it on one host, copy it
# to the other (the CA's key need not go), before `up` on either. Open TCP 7447 on that address to
# the compute host only all the same: a refused handshake costs the listener 100 ms
# (docs/capabilities/secure-bus.md).

services:
  zenoh:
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
