# pinnbot in containers: the Eclipse Zenoh router and the five services, one image for all five.
#
#   PINNBOT_API_TOKEN=<a secret> make compose-up      # the bus's certificates first, when missing
#   = deploy/compose.sh pki && PINNBOT_API_TOKEN=<a secret> docker compose up --build
#   PINNBOT_ARM=kuka_iiwa PINNBOT_API_TOKEN=<a secret> docker compose up   # a spatial arm
#   robot --rpa --outputdir out/rpa --variable API_TOKEN:<the secret> rpa/pipeline.robot
#
# The gateway listens on 0.0.0.0 inside its container (so that the published port reaches it),
# which it refuses to do without PINNBOT_API_TOKEN; on the host it is published on 127.0.0.1 only.
# Containers carry no UDP multicast: every service connects to the router by name, as a peer that
# listens on a port of its own (in its container's network namespace); the router tells each peer
# where the others listen and the loop's messages then go from container to container directly, as
# in the embedded stack (through the router a stage took up to 0.8 ms more here: README, Docker).
# The env names are the settings fields of services/*/config.py (tests/test_compose.py checks).
#
# The bus is mutual TLS with the access rules (services/common/access.py), as `make up TLS_DIR=`:
# every link, the router's and each peer's, asks for a certificate of the bus CA, and each process
# may do only what its certificate's identity may. The certificates are made on the host, never in
# the image: `python -m services.stack.pki ${PINNBOT_TLS_DIR:-out/pki} --compose`, which
# `make compose-up` (deploy/compose.sh) runs when they are missing (it keeps what exists). Each
# container gets, read only under /run/secrets/pinnbot-tls (PINNBOT_ZENOH_TLS_DIR), ca.pem, its own
# identity's certificate and key (a service presents its kind: pinn, sim_robot, ...) and the
# read-only `observer`'s for its health check; never another service's key, never the CA's key.
# The keys are 0600 on the host: deploy/compose.sh gives those the containers read to their user
# (uid 1000, the image's `pinnbot`). Each peer listens on its compose service name
# (tls/<service>:0), which its certificate carries (`--compose`): the others dial that name and
# check it. Plain TCP instead (a network only pinnbot reaches): deploy/compose.plain-tcp.yml.
x-bus-env: &bus-env
  PINNBOT_ZENOH_MODE: peer
  PINNBOT_ZENOH_CONNECT: tls/zenoh:7447
  PINNBOT_ZENOH_TLS_DIR: /run/secrets/pinnbot-tls
  PINNBOT_ZENOH_MULTICAST: "false"
  PINNBOT_LOG_LEVEL: ${PINNBOT_LOG_LEVEL:-INFO}

x-service: &service
  build: .
  image: pinnbot:latest
  init: true
  # A crashed or OOM-killed service comes back (tests/compose). `docker kill` is a manual stop to
  # the engine: after it no policy restarts the container, `docker compose up -d` does.
  restart: unless-stopped
  stop_grace_period: 15s
  depends_on:
    zenoh:
      condition: service_healthy

# A service is healthy while its liveliness token (pinnbot/alive/<service>/<instance>) is on the bus.
# The check asks as a client (a peer would join the mesh for a second) with the read-only
# observer's certificate, at nice 19: in its container's CPU group it yields to the service it checks.
x-liveliness: &liveliness
  # Each check is a Python process with a Zenoh session (about 0.3 s of CPU): every 10 s, not more.
  interval: 10s
  timeout: 8s
  retries: 6
  start_period: 30s

services:
  zenoh:
    # Keep the tag at the eclipse-zenoh version pinned in requirements.txt.
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    init: true
    restart: unless-stopped
    # tls/0.0.0.0:7447 with client certificates required, the `router` identity, the access rules:
    # the configuration `pki --compose` writes beside the certificates (no secret in it).
    command: ["-c", "/etc/zenoh/pinnbot.json5", "--rest-http-port=8000"]
    configs:
      - {source: zenohd, target: /etc/zenoh/pinnbot.json5}
    secrets:
      - {source: tls_ca, target: /run/secrets/pinnbot-tls/ca.pem}
      - {source: tls_router_pem, target: /run/secrets/pinnbot-tls/router.pem}
      - {source: tls_router_key, target: /run/secrets/pinnbot-tls/router.key}
    ports:
      - "127.0.0.1:${PINNBOT_HOST_ROUTER_PORT:-7447}:7447"   # tools on the host reach the bus here, on TLS with a certificate (observer)
      - "127.0.0.1:${PINNBOT_HOST_REST_PORT:-8000}:8000"     # the router's REST/admin API: never beyond localhost
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 3s
      timeout: 3s
      retries: 20
      start_period: 5s

  pinn:
    <<: *service
    command: ["python", "-m", "services.pinn"]
    secrets:
      - {source: tls_ca, target: /run/secrets/pinnbot-tls/ca.pem}
      - {source: tls_pinn_pem, target: /run/secrets/pinnbot-tls/pinn.pem}
      - {source: tls_pinn_key, target: /run/secrets/pinnbot-tls/pinn.key}
      - {source: tls_observer_pem, target: /run/secrets/pinnbot-tls/observer.pem}
      - {source: tls_observer_key, target: /run/secrets/pinnbot-tls/observer.key}
    environment:
      <<: *bus-env
      PINNBOT_ZENOH_LISTEN: tls/pinn:0
      PINNBOT_DATA_DIR: /data
      PINNBOT_PINN_BOOTSTRAP: "true"
      PINNBOT_ARM: ${PINNBOT_ARM:-planar2r}
      PINNBOT_PINN_INFERENCE_THREADS: "1"
    volumes:
      - pinnbot-data:/data
    healthcheck:
      <<: *liveliness
      # The first start trains the default model before the service declares itself alive.
      start_period: 120s
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('pinn'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  sim_robot:
    <<: *service
    command: ["python", "-m", "services.sim_robot"]
    secrets:
      - {source: tls_ca, target: /run/secrets/pinnbot-tls/ca.pem}
      - {source: tls_sim_robot_pem, target: /run/secrets/pinnbot-tls/sim_robot.pem}
      - {source: tls_sim_robot_key, target: /run/secrets/pinnbot-tls/sim_robot.key}
      - {source: tls_observer_pem, target: /run/secrets/pinnbot-tls/observer.pem}
      - {source: tls_observer_key, target: /run/secrets/pinnbot-tls/observer.key}
    environment:
      <<: *bus-env
      PINNBOT_ZENOH_LISTEN: tls/sim_robot:0
      PINNBOT_SIM_ROBOT_ID: arm0
      PINNBOT_ARM: ${PINNBOT_ARM:-planar2r}
    healthcheck:
      <<: *liveliness
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('sim_robot'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  perception:
    <<: *service
    command: ["python", "-m", "services.perception"]
    secrets:
      - {source: tls_ca, target: /run/secrets/pinnbot-tls/ca.pem}
      - {source: tls_perception_pem, target: /run/secrets/pinnbot-tls/perception.pem}
      - {source: tls_perception_key, target: /run/secrets/pinnbot-tls/perception.key}
      - {source: tls_observer_pem, target: /run/secrets/pinnbot-tls/observer.pem}
      - {source: tls_observer_key, target: /run/secrets/pinnbot-tls/observer.key}
    environment:
      <<: *bus-env
      PINNBOT_ZENOH_LISTEN: tls/perception:0
      PINNBOT_PERCEPTION_ROBOT_ID: arm0
      # The CNN locators that pinn's locator jobs (`POST /train` with `locator`) store on the data
      # volume; read only here (PINNBOT_PERCEPTION_LOCATOR=cnn serves the current one).
      PINNBOT_PERCEPTION_DATA_DIR: /data
    volumes:
      - pinnbot-data:/data:ro
    healthcheck:
      <<: *liveliness
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('perception'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  orchestrator:
    <<: *service
    command: ["python", "-m", "services.orchestrator"]
    secrets:
      - {source: tls_ca, target: /run/secrets/pinnbot-tls/ca.pem}
      - {source: tls_orchestrator_pem, target: /run/secrets/pinnbot-tls/orchestrator.pem}
      - {source: tls_orchestrator_key, target: /run/secrets/pinnbot-tls/orchestrator.key}
      - {source: tls_observer_pem, target: /run/secrets/pinnbot-tls/observer.pem}
      - {source: tls_observer_key, target: /run/secrets/pinnbot-tls/observer.key}
    environment:
      <<: *bus-env
      PINNBOT_ZENOH_LISTEN: tls/orchestrator:0
      PINNBOT_ORCHESTRATOR_ROBOTS: arm0
    healthcheck:
      <<: *liveliness
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('orchestrator'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  gateway:
    <<: *service
    command: ["python", "-m", "services.gateway"]
    secrets:
      - {source: tls_ca, target: /run/secrets/pinnbot-tls/ca.pem}
      - {source: tls_gateway_pem, target: /run/secrets/pinnbot-tls/gateway.pem}
      - {source: tls_gateway_key, target: /run/secrets/pinnbot-tls/gateway.key}
    # The weight of nice 5 (335 against 1024), which the gateway sets itself (PINNBOT_GATEWAY_NICE):
    # a nice ranks a process within its container's CPU group only, this ranks the container.
    cpu_shares: 335
    environment:
      <<: *bus-env
      PINNBOT_ZENOH_LISTEN: tls/gateway:0
      PINNBOT_DATA_DIR: /data
      PINNBOT_GATEWAY_ROBOTS: arm0
      PINNBOT_GATEWAY_HTTP_HOST: 0.0.0.0
      PINNBOT_GATEWAY_HTTP_PORT: "8080"
      PINNBOT_API_TOKEN: ${PINNBOT_API_TOKEN:?set PINNBOT_API_TOKEN, the gateway listens beyond loopback only with a token}
    volumes:
      - pinnbot-data:/data
    ports:
      - "127.0.0.1:${PINNBOT_HOST_GATEWAY_PORT:-8080}:8080"
    depends_on:
      zenoh:
        condition: service_healthy
      pinn:
        condition: service_healthy
      sim_robot:
        condition: service_healthy
      perception:
        condition: service_healthy
      orchestrator:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=3)"]
      interval: 3s
      timeout: 5s
      retries: 20
      start_period: 20s

volumes:
  # The model registry (<data_dir>/models/) and the job store (<data_dir>/jobs.sqlite).
  pinnbot-data:

# The router's configuration (`pki --compose`; the compute host's replaces it: deploy/compose.compute-host.yml).
configs:
  zenohd:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/zenohd.json5

# The bus's files on the host (`pki --compose`), each mounted read only where a service needs it.
secrets:
  tls_ca:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/ca.pem
  tls_router_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/router.pem
  tls_router_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/router.key
  tls_pinn_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/pinn.pem
  tls_pinn_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/pinn.key
  tls_sim_robot_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/sim_robot.pem
  tls_sim_robot_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/sim_robot.key
  tls_perception_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/perception.pem
  tls_perception_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/perception.key
  tls_orchestrator_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/orchestrator.pem
  tls_orchestrator_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/orchestrator.key
  tls_gateway_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/gateway.pem
  tls_gateway_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/gateway.key
  tls_observer_pem:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/observer.pem
  tls_observer_key:
    file: ${PINNBOT_TLS_DIR:-./out/pki}/observer.key
