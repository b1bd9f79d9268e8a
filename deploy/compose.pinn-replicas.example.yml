# A second pinn replica for docker-compose.yml: the same image and data volume (one registry),
# its own instance id. The loop asks each robot's home replica, the gateway sends /infer and
# training jobs to the other one, a deploy on either reaches both, and either may be stopped or
# started at any time (services/common/replicas.py; README "pinn replicas").
#
#   PINNBOT_API_TOKEN=<a secret> docker compose -f docker-compose.yml -f deploy/compose.pinn-replicas.example.yml up
#
# Copy `pinn_1` for a third (instance 2, ...; PINNBOT_ZENOH_LISTEN on its service name, and
# `PINNBOT_PKI_ARGS="--name pinn=pinn_2"` for pinn's certificate) and raise
# PINNBOT_GATEWAY_PINN_REPLICAS: with fewer replicas alive than that, /readyz stays 200 and names
# the stack degraded.

services:
  pinn_1:
    extends:
      file: docker-compose.yml   # paths of an override file are the first file's folder's
      service: pinn
    environment:
      PINNBOT_INSTANCE: "1"
      PINNBOT_ZENOH_LISTEN: tls/pinn_1:0   # its service name, in pinn's certificate (`pki --compose`)
    healthcheck:
      test: ["CMD", "nice", "-n", "19", "python", "-c", "import sys; from services.common import bus, keys, settings; s = bus.open_session(settings.ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')); ok = any(r.ok is not None for r in s.liveliness().get(keys.alive('pinn', '1'), timeout=3.0)); s.close(); sys.exit(0 if ok else 1)"]

  gateway:
    environment:
      PINNBOT_GATEWAY_PINN_REPLICAS: "2"
