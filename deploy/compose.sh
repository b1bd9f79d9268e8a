#!/usr/bin/env bash
# The compose stack on this machine, with or without an image registry.
#
#   deploy/compose.sh build          the base image if needed, then ONE project image (pinnbot:latest)
#   deploy/compose.sh pki            the bus's certificates when missing (kept when good), readable by the containers
#   deploy/compose.sh up             build, pki, then `docker compose up -d --wait` (every service healthy)
#   deploy/compose.sh down           stop the stack, keep the data volume
#   deploy/compose.sh clean          stop it, remove its volumes and the images
#   deploy/compose.sh files          the compose file arguments it uses (-f ... -f ...)
#
# With python:3.11-slim at hand (a registry answers) it is the standard `docker compose` of
# docker-compose.yml. Without, the base is Debian's (deploy/base-image.sh), pip resolves from the
# host's wheel stores served on loopback (deploy/wheelhouse.py, build on the host network), and
# docker-compose.offline.yml runs the router from the project image.
# Env: COMPOSE_PROJECT_NAME (default pinnbot), PINNBOT_API_TOKEN (required by `up`),
# PINNBOT_HOST_{GATEWAY,ROUTER,REST}_PORT (published on 127.0.0.1; defaults 8080, 7447, 8000),
# PINNBOT_HOST_SIDE (robot or compute: one host of two, with PINNBOT_ROBOT_HOST_ADDR; README "Two hosts"),
# PINNBOT_TLS_DIR (the bus's certificates, default out/pki; PINNBOT_PKI_ARGS: more pki options),
# PINNBOT_BUS_PLAIN_TCP=1 (the opt-out: plain TCP, no certificates; deploy/compose.plain-tcp.yml).
set -euo pipefail
cd "$(dirname "$0")/.."

IMAGE=${PINNBOT_IMAGE:-pinnbot:latest}
STANDARD=${PINNBOT_STANDARD_BASE:-python:3.11-slim}
export COMPOSE_PROJECT_NAME=${COMPOSE_PROJECT_NAME:-pinnbot}
say() { echo "compose: $*" >&2; }

offline() { ! docker image inspect "$STANDARD" >/dev/null 2>&1; }

plain_tcp() { [ "${PINNBOT_BUS_PLAIN_TCP:-}" = 1 ]; }

files() {
    local f="-f docker-compose.yml"
    # The opt-out before the offline override, whose build secret it must not reset.
    if plain_tcp; then f="$f -f deploy/compose.plain-tcp.yml"; fi
    if offline; then f="$f -f docker-compose.offline.yml"; fi
    if plain_tcp && offline; then f="$f -f deploy/compose.plain-tcp.offline.yml"; fi
    # One side of the two-host pattern (README "Two hosts"): its services, its router's link.
    case "${PINNBOT_HOST_SIDE:-}" in
        "") ;;
        robot|compute) f="$f -f deploy/compose.${PINNBOT_HOST_SIDE}-host.yml" ;;
    esac
    echo "$f"
}
case "${PINNBOT_HOST_SIDE:-}" in
    ""|robot|compute) ;;
    *) say "PINNBOT_HOST_SIDE: robot or compute (one side of two hosts), not '$PINNBOT_HOST_SIDE'"; exit 2 ;;
esac
if plain_tcp && [ -n "${PINNBOT_HOST_SIDE:-}" ]; then
    say "PINNBOT_BUS_PLAIN_TCP: one host only; the two-host files stay on mutual TLS"; exit 2
fi

# The bus's certificates (docker-compose.yml mounts them; never in the image): a CA and one
# identity per service, with the names the containers dial, and the routers' configurations
# (`python -m services.stack.pki DIR --compose`, which keeps every file that is still good).
TLS_DIR=${PINNBOT_TLS_DIR:-out/pki}
# The image's user (Dockerfile: useradd --uid 1000 pinnbot), who must read the keys it presents.
CONTAINER_UID=${PINNBOT_CONTAINER_UID:-1000}
# The keys a container reads: its own identity's, and the observer's for the health checks. Not
# ca.key (nothing in a container signs) nor ros2_bridge.key (no container of it here).
CONTAINER_KEYS="router sim_robot perception pinn orchestrator gateway observer"

pki() {
    local py=.venv/bin/python ident key owner
    [ -x "$py" ] || py=python3
    # shellcheck disable=SC2086
    "$py" -m services.stack.pki "$TLS_DIR" --compose ${PINNBOT_PKI_ARGS:-} >/dev/null \
        || { say "pki in $TLS_DIR failed (python -m services.stack.pki $TLS_DIR --compose)"; return 1; }
    # Keys are 0600, their maker's. A bind-mounted file keeps its owner and mode (Compose ignores
    # uid/gid/mode of file secrets outside swarm), so the containers' user owns the ones it
    # presents: still 0600, nobody else's; made by root (CI, `sudo`), they are handed over here.
    for ident in $CONTAINER_KEYS; do
        key=$TLS_DIR/$ident.key
        owner=$(stat -c %u "$key")
        [ "$owner" = "$CONTAINER_UID" ] && continue
        if [ "$(id -u)" = 0 ]; then
            chown "$CONTAINER_UID" "$key"
        else
            say "$key belongs to uid $owner, mode 0600: the containers (uid $CONTAINER_UID) cannot read it;"
            say "run this as root or as uid $CONTAINER_UID, or: sudo chown $CONTAINER_UID $TLS_DIR/{${CONTAINER_KEYS// /,}}.key"
            return 1
        fi
    done
    say "bus certificates in $TLS_DIR (mutual TLS; keys readable by uid $CONTAINER_UID only)"
}

# Stops the wheel server and empties the certificate directory, whatever happened to the build.
WHEELHOUSE_PID=""
cleanup_build() {
    if [ -n "$WHEELHOUSE_PID" ]; then kill "$WHEELHOUSE_PID" 2>/dev/null || true; wait "$WHEELHOUSE_PID" 2>/dev/null || true; fi
    find deploy/ca-certificates -name '*.crt' -delete
}

build() {
    local base started previous args=()
    started=$(date +%s)
    previous=$(docker image inspect -f '{{.Id}}' "$IMAGE" 2>/dev/null || true)
    base=$(deploy/base-image.sh)
    # The build trusts what the host trusts beyond Debian's bundle (a TLS-intercepting proxy's CA).
    find deploy/ca-certificates -name '*.crt' -delete
    cp /usr/local/share/ca-certificates/*.crt deploy/ca-certificates/ 2>/dev/null || true
    trap cleanup_build EXIT
    args=(--build-arg "BASE_IMAGE=$base")
    if [ "$base" != "$STANDARD" ]; then
        local out
        out=$(mktemp)
        python3 deploy/wheelhouse.py >"$out" &
        WHEELHOUSE_PID=$!
        for _ in $(seq 1 50); do [ -s "$out" ] && break; sleep 0.1; done
        PINNBOT_PIP_INDEX_ARGS=$(cat "$out"); export PINNBOT_PIP_INDEX_ARGS
        rm -f "$out"
        # Without the host's stores pip would take torch from PyPI: the CUDA build, several GB.
        case "$PINNBOT_PIP_INDEX_ARGS" in
            *--find-links*|*--extra-index-url*) ;;
            *) say "no local wheel store in the host's pip configuration (pip config list)"; return 1 ;;
        esac
        say "offline build: base $base, wheels from the host's stores (wheel server pid $WHEELHOUSE_PID)"
    fi
    # One build (of the pinn service), one tag; `up --no-build` runs every service from that tag.
    # Compose builds with its own BuildKit client: no buildx plugin needed.
    # shellcheck disable=SC2046
    COMPOSE_BAKE=false PINNBOT_API_TOKEN=${PINNBOT_API_TOKEN:-unused} docker compose $(files) --progress plain build "${args[@]}" pinn \
        >"${BUILD_LOG:-/dev/stderr}" 2>&1 \
        || { [ -n "${BUILD_LOG:-}" ] && tail -30 "$BUILD_LOG" >&2; return 1; }
    cleanup_build
    trap - EXIT
    # The tag moved: the image it named is removed unless a container still runs it.
    if [ -n "$previous" ] && [ "$previous" != "$(docker image inspect -f '{{.Id}}' "$IMAGE")" ]; then
        docker image rm "$previous" >/dev/null 2>&1 || true
    fi
    say "built $IMAGE in $(( $(date +%s) - started )) s ($(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.2f GB", $1/1e9}'))"
}

up() {
    : "${PINNBOT_API_TOKEN:?set PINNBOT_API_TOKEN, the gateway listens beyond loopback only with a token}"
    build
    if ! plain_tcp; then pki; fi
    local started
    started=$(date +%s)
    # shellcheck disable=SC2046
    docker compose $(files) up -d --no-build --wait --wait-timeout "${PINNBOT_WAIT_S:-300}"
    say "stack healthy in $(( $(date +%s) - started )) s (project $COMPOSE_PROJECT_NAME)"
}

case "${1:-}" in
    build) build ;;
    pki) pki ;;
    up) up ;;
    # shellcheck disable=SC2046
    down) PINNBOT_API_TOKEN=${PINNBOT_API_TOKEN:-unused} docker compose $(files) down ;;
    clean)
        # shellcheck disable=SC2046
        PINNBOT_API_TOKEN=${PINNBOT_API_TOKEN:-unused} docker compose $(files) down --volumes --remove-orphans
        docker image rm -f "$IMAGE" >/dev/null 2>&1 || true
        if [ -n "${PINNBOT_CLEAN_BASE:-1}" ]; then docker image rm -f "${PINNBOT_DEBIAN_BASE:-pinnbot-base:bookworm}" >/dev/null 2>&1 || true; fi ;;
    files) files ;;
    *) sed -n '2,19p' "$0" >&2; exit 2 ;;
esac
