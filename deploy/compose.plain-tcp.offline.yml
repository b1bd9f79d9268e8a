# deploy/compose.plain-tcp.yml without a registry: the Python router of docker-compose.offline.yml
# on plain TCP (after both: deploy/compose.sh adds it with PINNBOT_BUS_PLAIN_TCP=1).
services:
  zenoh:
    command: ["python", "-m", "services.stack", "--router-only", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      PINNBOT_ZENOH_TLS_DIR: ""
      PINNBOT_ZENOH_INSECURE: "true"
