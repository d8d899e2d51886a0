#!/usr/bin/env bash
# Build a local Debian bookworm base image with python3, venv and pip — for machines that have
# Docker but cannot pull from a registry — and print its tag (pass it as BASE_IMAGE).
#
#   BASE_IMAGE=$(docker/build-base-image.sh) docker compose -f docker/compose.yaml up --build
#
# debootstrap (minbase variant) from a Debian mirror, then `docker import`. Root is needed
# (debootstrap chroots). Idempotent: an existing image with the tag is kept unless --force.
#
# Environment: BASE_TAG (default inerve/bookworm-python:local), DEBIAN_MIRROR (default: the
# host's bookworm mirror from /etc/apt, else http://deb.debian.org/debian), SUITE (bookworm).
# Only the tag goes to stdout; progress goes to stderr.
set -euo pipefail

TAG="${BASE_TAG:-inerve/bookworm-python:local}"
SUITE="${SUITE:-bookworm}"
FORCE=0
[[ "${1:-}" == "--force" ]] && FORCE=1

log() { echo "build-base-image: $*" >&2; }

if ! command -v docker >/dev/null 2>&1; then
    log "docker is not installed"; exit 1
fi
if [[ $FORCE == 0 ]] && docker image inspect "$TAG" >/dev/null 2>&1; then
    log "$TAG exists (pass --force to rebuild)"
    echo "$TAG"
    exit 0
fi
if ! command -v debootstrap >/dev/null 2>&1; then
    log "debootstrap is not installed (apt-get install debootstrap)"; exit 1
fi
if [[ $(id -u) != 0 ]]; then
    log "debootstrap needs root"; exit 1
fi

mirror="${DEBIAN_MIRROR:-}"
if [[ -z "$mirror" ]]; then
    # The mirror this host already uses for Debian (deb822 or one-line sources), if any.
    mirror=$(grep -rhoE '^(URIs:[[:space:]]*|deb[[:space:]]+(\[[^]]*\][[:space:]]+)?)https?://[^[:space:]]+/debian/?([[:space:]]|$)' \
        /etc/apt/sources.list /etc/apt/sources.list.d/ 2>/dev/null \
        | grep -oE 'https?://[^[:space:]]+' | grep -v security | head -n1 || true)
    mirror="${mirror:-http://deb.debian.org/debian}"
fi

root=$(mktemp -d /tmp/inerve-base.XXXXXX)
cleanup() { rm -rf --one-file-system "$root"; }
trap cleanup EXIT

log "debootstrap $SUITE from $mirror into $root"
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    "$SUITE" "$root" "$mirror" >&2

# What an image needs and a chroot does not: no apt caches, no docs, no resolv.conf of the host.
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* \
    "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/locale/*
: > "$root/etc/resolv.conf"
echo "deb $mirror $SUITE main" > "$root/etc/apt/sources.list"

log "docker import as $TAG"
tar --numeric-owner -C "$root" -c . \
    | docker import \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'CMD ["python3"]' \
        - "$TAG" >&2
docker run --rm "$TAG" python3 -c 'import sys, venv, ensurepip; print("base image:", sys.version.split()[0], file=sys.stderr)'
echo "$TAG"
