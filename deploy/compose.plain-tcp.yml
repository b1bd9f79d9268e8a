# The opt-out: the bus of docker-compose.yml on plain TCP, with no certificates and no access
# rules, as the compose files were before mutual TLS became their default. Anyone who reaches a
# port of the project network, or the router's published 127.0.0.1 port, may then drive the arm:
# only for a network that only pinnbot's containers reach (PINNBOT_ZENOH_INSECURE says so).
#
#   PINNBOT_BUS_PLAIN_TCP=1 deploy/compose.sh up     (adds this file, and without a registry
#                                                     deploy/compose.plain-tcp.offline.yml)
#   = docker compose -f docker-compose.yml -f deploy/compose.plain-tcp.yml up -d
#
# One host only (the two-host files stay on TLS). No `pki` folder is needed.
x-plain-bus: &plain-bus
  PINNBOT_ZENOH_CONNECT: tcp/zenoh:7447
  PINNBOT_ZENOH_LISTEN: tcp/0.0.0.0:0
  PINNBOT_ZENOH_TLS_DIR: ""   # empty: no TLS (services.common.settings)
  PINNBOT_ZENOH_INSECURE: "true"

services:
  zenoh:
    command: ["--rest-http-port=8000", "--listen=tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    configs: !reset []
    secrets: !reset []
  pinn:
    environment: *plain-bus
    secrets: !reset []
  sim_robot:
    environment: *plain-bus
    secrets: !reset []
  perception:
    environment: *plain-bus
    secrets: !reset []
  orchestrator:
    environment: *plain-bus
    secrets: !reset []
  gateway:
    environment: *plain-bus
    secrets: !reset []

# The base file's certificate files and router configuration are not read.
secrets: !reset {}
configs: !reset {}
