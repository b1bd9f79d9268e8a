# The air-gapped override: no registry, so the router runs from the project image too.
#
#   make compose-up     (deploy/compose.sh up: base image, one project image, this override)
#
# The router is the Python one that `make up` and the embedded stack use
# (`python -m services.stack --router-only`), from the configuration zenohd gets in the standard
# path (mutual TLS, the access rules); it has no REST plugin, so only the bus port is published,
# and its health check opens a Zenoh session to it (no wget in the image).
services:
  zenoh:
    image: pinnbot:latest
    pull_policy: never
    # The configuration the base file mounts (`pki --compose`: tls/0.0.0.0:7447, the access rules);
    # PINNBOT_ZENOH_TLS_DIR makes it the `router` identity on mutual TLS (services.common.bus).
    command: ["python", "-m", "services.stack", "--router-only", "--config", "/etc/zenoh/pinnbot.json5"]
    environment:
      PINNBOT_ZENOH_TLS_DIR: /run/secrets/pinnbot-tls
    ports: !override
      - "127.0.0.1:${PINNBOT_HOST_ROUTER_PORT:-7447}:7447"
    healthcheck:
      # Healthy when a client session (the router's own certificate; plain TCP when
      # PINNBOT_ZENOH_TLS_DIR is empty, deploy/compose.plain-tcp.offline.yml) reaches the router
      # within 2 s and sees its zid.
      test:
        - CMD
        - python
        - -c
        - |
          import sys, zenoh
          from services.common import bus, settings
          s = settings.ServiceSettings(zenoh_mode="client", zenoh_listen=[], zenoh_tls_identity="router")
          s.zenoh_connect = [("tcp" if s.zenoh_tls_dir is None else "tls") + "/127.0.0.1:7447"]
          conf = bus.zenoh_config(s)
          for key, value in (("connect/timeout_ms", "2000"), ("connect/exit_on_failure", "true")):
              conf.insert_json5(key, value)
          try:
              session = zenoh.open(conf)
          except Exception:
              sys.exit(1)
          ok = bool(list(session.info.routers_zid()))
          session.close()
          sys.exit(0 if ok else 1)
      interval: 3s
      timeout: 8s
      retries: 20
      start_period: 5s
  pinn:
    pull_policy: never
    build:
      # The build reaches the host's wheel server on 127.0.0.1 (deploy/wheelhouse.py); where it
      # is comes as a secret, so that a new port does not invalidate the layer cache.
      network: host
      secrets: [pip_index]
  sim_robot:
    pull_policy: never
  perception:
    pull_policy: never
  orchestrator:
    pull_policy: never

secrets:
  pip_index:
    environment: PINNBOT_PIP_INDEX_ARGS
