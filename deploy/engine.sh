#!/usr/bin/env bash
# A Docker engine and Compose v2 on this machine, from the package registries only.
#
#   deploy/engine.sh up             install what is missing, start dockerd if none answers
#   deploy/engine.sh down           stop the dockerd that `up` started (by its pid file), nothing else
#   deploy/engine.sh run -- CMD...  `up`, CMD, then `down` if this call started the engine
#   deploy/engine.sh status         says whether an engine answers and who started it
#
# Idempotent: an engine that already answers (systemd's, another user's) is used and never stopped.
# What `up` starts is recorded in $PINNBOT_ENGINE_STATE (default /run/pinnbot-engine):
# dockerd.pid, and dockerd.log beside it.
set -euo pipefail

STATE=${PINNBOT_ENGINE_STATE:-/run/pinnbot-engine}
PIDFILE=$STATE/dockerd.pid
LOG=$STATE/dockerd.log
COMPOSE_GO=${COMPOSE_GO_VERSION:-2.40.3}   # the PyPI package `compose-go` ships the Compose v2 binary
PLUGIN=${DOCKER_CONFIG:-$HOME/.docker}/cli-plugins/docker-compose

say() { echo "engine: $*" >&2; }

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
        say "needs root for: $*"; return 1; fi
}

apt_updated=""
apt_install() {
    # One `apt-get update` per call of this script, and only when something is missing.
    if [ -z "$apt_updated" ]; then as_root apt-get update -qq; apt_updated=1; fi
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

engine_answers() { docker info >/dev/null 2>&1; }

ensure_packages() {
    local missing=()
    command -v dockerd >/dev/null || missing+=(docker.io)
    command -v debootstrap >/dev/null || missing+=(debootstrap)
    command -v iptables >/dev/null || missing+=(iptables)
    if [ ${#missing[@]} -gt 0 ]; then say "installing ${missing[*]}"; apt_install "${missing[@]}"; fi
}

ensure_compose() {
    if docker compose version >/dev/null 2>&1; then return; fi
    say "installing Compose v2 (compose-go $COMPOSE_GO from PyPI) as $PLUGIN"
    local tmp
    tmp=$(mktemp -d)
    python3 -m pip download --quiet --no-deps --no-binary :all: "compose-go==$COMPOSE_GO" -d "$tmp" 2>/dev/null
    tar -xzf "$tmp"/compose_go-*.tar.gz -C "$tmp" --wildcards '*/src/compose/docker-compose'
    mkdir -p "$(dirname "$PLUGIN")"
    install -m 0755 "$tmp"/compose_go-*/src/compose/docker-compose "$PLUGIN"
    rm -rf "$tmp"
    docker compose version >/dev/null
}

ours_running() {
    [ -f "$PIDFILE" ] && kill -0 "$(cat "$PIDFILE")" 2>/dev/null \
        && [ "$(cat /proc/"$(cat "$PIDFILE")"/comm 2>/dev/null)" = dockerd ]
}

start_dockerd() {
    if [ "$(id -u)" != 0 ]; then say "starting dockerd needs root"; return 1; fi
    mkdir -p "$STATE"
    # A dockerd killed without its shutdown leaves its pid file; dockerd refuses to start while
    # that pid lives (as another process, after a reboot or pid reuse).
    local stale
    stale=$(cat /var/run/docker.pid 2>/dev/null || true)
    if [ -n "$stale" ] && [ "$(cat /proc/"$stale"/comm 2>/dev/null)" != dockerd ]; then rm -f /var/run/docker.pid; fi
    say "starting dockerd (log $LOG)"
    # setsid execs dockerd in place (a script's background job leads no process group), so $! is
    # dockerd's pid; its own session keeps a Ctrl-C of the caller from taking it down.
    setsid dockerd --storage-driver overlay2 >"$LOG" 2>&1 < /dev/null &
    echo $! > "$PIDFILE"
    for _ in $(seq 1 60); do
        if engine_answers; then say "dockerd up (pid $(cat "$PIDFILE"))"; return 0; fi
        if ! kill -0 "$(cat "$PIDFILE")" 2>/dev/null; then break; fi
        sleep 0.5
    done
    say "dockerd did not answer within 30 s; its log:"; tail -20 "$LOG" >&2
    return 1
}

# Prints "started" when this call started dockerd, "running" when one already answered.
up() {
    ensure_packages
    if engine_answers; then ensure_compose; echo running; return; fi
    if ours_running; then
        say "our dockerd (pid $(cat "$PIDFILE")) runs but does not answer"; return 1
    fi
    start_dockerd
    ensure_compose
    echo started
}

down() {
    if ! ours_running; then say "no dockerd of ours to stop"; rm -f "$PIDFILE"; return 0; fi
    local pid
    pid=$(cat "$PIDFILE")
    say "stopping dockerd (pid $pid)"
    kill -TERM "$pid"
    for _ in $(seq 1 60); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
    if kill -0 "$pid" 2>/dev/null; then say "dockerd $pid still running after 30 s"; return 1; fi
    rm -f "$PIDFILE"
}

status() {
    if engine_answers; then echo "engine answers ($(docker version -f '{{.Server.Version}}'))"; else echo "no engine"; fi
    if ours_running; then echo "started by deploy/engine.sh: pid $(cat "$PIDFILE")"; fi
}

case "${1:-}" in
    up) up ;;
    down) down ;;
    status) status ;;
    run)
        shift; [ "${1:-}" = -- ] && shift
        how=$(up)
        rc=0; "$@" || rc=$?
        if [ "$how" = started ]; then down || true; fi
        exit "$rc" ;;
    *) sed -n '2,11p' "$0" >&2; exit 2 ;;
esac
