#!/usr/bin/env bash
# Prints the base image for the project image, making one from Debian's packages when needed.
#
#   deploy/base-image.sh            python:3.11-slim when it is here or a registry serves it,
#                                   else pinnbot-base:bookworm (built once, then reused)
#   deploy/base-image.sh --debian   pinnbot-base:bookworm, whatever a registry would answer
#
# The Debian image: `debootstrap --variant=minbase bookworm` from this machine's apt mirror with
# python3 (3.11, the CPython of the pinned torch wheel), venv and the CA bundle, then `docker import`.
set -euo pipefail

STANDARD=${PINNBOT_STANDARD_BASE:-python:3.11-slim}
DEBIAN=${PINNBOT_DEBIAN_BASE:-pinnbot-base:bookworm}
SUITE=bookworm
PACKAGES=python3,python3-venv,ca-certificates

say() { echo "base-image: $*" >&2; }
have() { docker image inspect "$1" >/dev/null 2>&1; }

debian_mirror() {
    # The first Debian archive of the apt sources (deb822 `URIs:` or one-line `deb URL suite`).
    local url
    url=$(grep -hE '^(URIs:|deb )' /etc/apt/sources.list /etc/apt/sources.list.d/*.sources \
              /etc/apt/sources.list.d/*.list 2>/dev/null \
          | grep -oE 'https?://[^ ]*/debian/?( |$)' | grep -v security | head -1 | tr -d ' ')
    echo "${url:-http://deb.debian.org/debian}"
}

build_debian() {
    command -v debootstrap >/dev/null || { say "debootstrap missing (deploy/engine.sh up installs it)"; return 1; }
    local dir mirror started
    started=$(date +%s)
    mirror=$(debian_mirror)
    dir=$(mktemp -d /tmp/pinnbot-rootfs.XXXXXX)
    trap 'rm -rf "$dir"' RETURN
    say "debootstrap $SUITE from $mirror into $dir"
    debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$dir" "$mirror" >"$dir.log" 2>&1 \
        || { tail -20 "$dir.log" >&2; rm -f "$dir.log"; return 1; }
    rm -f "$dir.log"
    rm -rf "$dir"/var/cache/apt/archives/*.deb "$dir"/var/lib/apt/lists/* "$dir"/var/log/*.log
    tar -C "$dir" -c . | docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["python3"]' - "$DEBIAN" >/dev/null
    say "$DEBIAN imported in $(( $(date +%s) - started )) s"
}

if [ "${1:-}" != --debian ]; then
    if have "$STANDARD"; then echo "$STANDARD"; exit 0; fi
    # No registry on an air-gapped machine: a pull that has not answered in 20 s will not.
    if timeout 20 docker pull -q "$STANDARD" >/dev/null 2>&1; then echo "$STANDARD"; exit 0; fi
    say "no registry serves $STANDARD: using $DEBIAN"
fi
have "$DEBIAN" || build_debian
echo "$DEBIAN"
