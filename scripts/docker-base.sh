#!/usr/bin/env bash
# Builds the local base image of the Docker deployment (deploy/Dockerfile), idempotently.
# The machines have no image registry, so nothing can be pulled: the image is a Debian
# bookworm `minbase` root made with debootstrap from the Debian mirror, then imported:
#   debootstrap --variant=minbase bookworm $ESSG_CACHE_DIR/docker/bookworm-minbase $MIRROR
#   tar -C that-folder -c . | docker import - essg-base:bookworm
# The root folder is kept under the build cache ($ESSG_CACHE_DIR, scripts/env.sh), so a warm
# machine whose Docker Engine starts empty only re-imports it; nothing is done when the image
# already exists. Installs debootstrap with apt-get when it is missing (needs root).
# Environment: ESSG_BASE_IMAGE (default essg-base:bookworm), ESSG_DEBIAN_MIRROR (default: the
# mirror this machine's own apt sources use for bookworm, read from /etc/apt/sources.list and
# /etc/apt/sources.list.d/, one-line or deb822 format; no host is named here). Prints
# `docker_base_seconds: S s` at the end.
set -euo pipefail
cd "$(dirname "$0")/.."

ESSG_CACHE_DIR="${ESSG_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/essg}"
IMAGE="${ESSG_BASE_IMAGE:-essg-base:bookworm}"
SUITE=bookworm

# The first apt source of this machine that serves $SUITE itself (not -updates/-security).
apt_mirror() {
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        awk -v s="$SUITE" '$1 == "deb" { u = ""; for (i = 2; i <= NF; i++) { if ($i ~ /^\[/) { while ($i !~ /\]$/ && i < NF) i++; continue } if (u == "") { u = $i; continue } if ($i == s) { print u; exit } break } }' "$f"
    done
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        awk -v s="$SUITE" 'BEGIN { RS = ""; FS = "\n" } {
            t = ""; u = ""; ok = 0
            for (i = 1; i <= NF; i++) {
                if ($i ~ /^Types:/) t = $i
                if ($i ~ /^URIs:/) { u = $i; sub(/^URIs:[ \t]*/, "", u); sub(/[ \t].*/, "", u) }
                if ($i ~ /^Suites:/) { n = split($i, w, /[ \t]+/); for (j = 2; j <= n; j++) if (w[j] == s) ok = 1 }
            }
            if (t ~ /(^|[ \t])deb([ \t]|$)/ && ok && u != "") { print u; exit }
        }' "$f"
    done
}
MIRROR="${ESSG_DEBIAN_MIRROR:-$(apt_mirror | head -n 1)}"
ROOT="$ESSG_CACHE_DIR/docker/$SUITE-minbase"

log() { printf '[docker-base] %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

t0=$(date +%s)
command -v docker >/dev/null 2>&1 || die "docker is not installed"
docker info >/dev/null 2>&1 || die "the Docker Engine does not answer (is dockerd running?)"

if docker image inspect "$IMAGE" >/dev/null 2>&1; then
    log "$IMAGE already exists"
    echo "docker_base_seconds: 0 s"
    exit 0
fi

if [ ! -f "$ROOT/.essg-complete" ]; then
    [ -n "$MIRROR" ] || die "no apt source of this machine serves $SUITE: set ESSG_DEBIAN_MIRROR to a Debian mirror"
    if ! command -v debootstrap >/dev/null 2>&1; then
        [ "$(id -u)" = 0 ] || die "debootstrap is missing and installing it needs root"
        log "installing debootstrap"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null
    fi
    [ "$(id -u)" = 0 ] || die "debootstrap needs root"
    tmp="$ROOT.partial"
    rm -rf "$tmp"
    mkdir -p "$tmp"
    log "debootstrap --variant=minbase $SUITE from $MIRROR into $ROOT"
    debootstrap --variant=minbase "$SUITE" "$tmp" "$MIRROR" >"$ESSG_CACHE_DIR/docker/debootstrap.log" 2>&1 \
        || { tail -n 30 "$ESSG_CACHE_DIR/docker/debootstrap.log" >&2; die "debootstrap failed (log: $ESSG_CACHE_DIR/docker/debootstrap.log)"; }
    # What a container never needs: downloaded packages, package lists, documentation.
    rm -rf "$tmp"/var/cache/apt/archives/*.deb "$tmp"/var/lib/apt/lists/* \
        "$tmp"/usr/share/doc/* "$tmp"/usr/share/man/* "$tmp"/usr/share/info/* "$tmp"/var/log/*.log
    touch "$tmp/.essg-complete"
    rm -rf "$ROOT"
    mv "$tmp" "$ROOT"
else
    log "reusing the root folder $ROOT"
fi

log "importing $ROOT as $IMAGE"
# /dev, /proc and /sys are provided by the container runtime: leave their contents out.
tar --numeric-owner --exclude=./.essg-complete --exclude='./dev/*' --exclude='./proc/*' --exclude='./sys/*' \
    -C "$ROOT" -c . \
    | docker import -c 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        -c 'ENV LANG=C.UTF-8' -c 'CMD ["/bin/bash"]' \
        -m "Debian $SUITE minbase (debootstrap, scripts/docker-base.sh)" - "$IMAGE" >/dev/null
docker image inspect "$IMAGE" >/dev/null 2>&1 || die "docker import did not produce $IMAGE"
log "$IMAGE: $(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}')"
echo "docker_base_seconds: $(( $(date +%s) - t0 )) s"
