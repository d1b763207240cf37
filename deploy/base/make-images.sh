#!/usr/bin/env bash
# Builds, on a machine with no container registry, the two local images deploy/Dockerfile
# starts from:
#
#   warpzone-base:bookworm       Debian 12 from debootstrap (minbase), the runtime base
#   warpzone-builder:bookworm    that base plus a C toolchain, python3 and this machine's Rust
#                                toolchain (copied from rustup, so the build needs no network
#                                beyond crates.io and PyPI)
#
# With a registry you don't need this: the Dockerfile defaults to debian:bookworm-slim and
# rust:1.95-bookworm. Idempotent: images that exist are kept; --force rebuilds them.
# Needs root (debootstrap) and a running Docker engine. HOST_CA_BUNDLE (default
# /etc/ssl/certs/ca-certificates.crt) is added to the builder's trusted CAs.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

BASE=${WARPZONE_BASE_IMAGE:-warpzone-base:bookworm}
BUILDER=${WARPZONE_BUILDER_IMAGE:-warpzone-builder:bookworm}
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
force=0
[ "${1:-}" = "--force" ] && force=1

log() { echo "make-images: $*"; }
die() { echo "make-images: error: $*" >&2; exit 1; }
have() { docker image inspect "$1" >/dev/null 2>&1; }

docker info >/dev/null 2>&1 || die "no Docker engine answers: start dockerd (or check DOCKER_HOST)"

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if [ $force = 1 ] || ! have "$BASE"; then
  command -v debootstrap >/dev/null || die "debootstrap is missing: apt-get install debootstrap"
  [ "$(id -u)" = 0 ] || die "debootstrap needs root: run this script as root (or with sudo)"
  log "debootstrap bookworm (minbase) from $MIRROR"
  debootstrap --variant=minbase bookworm "$work/rootfs" "$MIRROR" > "$work/debootstrap.log" 2>&1 \
    || { tail -20 "$work/debootstrap.log" >&2; die "debootstrap failed (log above)"; }
  # A smaller image: no apt lists, docs or locales beyond C.
  rm -rf "$work/rootfs"/var/lib/apt/lists/* "$work/rootfs"/var/cache/apt/*.bin \
    "$work/rootfs"/usr/share/doc/* "$work/rootfs"/usr/share/man/* "$work/rootfs"/usr/share/locale/*
  tar -C "$work/rootfs" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["/bin/bash"]' - "$BASE" >/dev/null
  rm -rf "$work/rootfs"
  log "built $BASE"
else
  log "$BASE exists"
fi

if [ $force = 1 ] || ! have "$BUILDER"; then
  command -v rustc >/dev/null || die "no Rust toolchain on this machine to copy into $BUILDER"
  sysroot=$(rustc --print sysroot)
  log "copying the Rust toolchain at $sysroot ($(rustc --version))"
  mkdir -p "$work/ctx/rust/bin"
  cp -a "$sysroot/bin/cargo" "$sysroot/bin/rustc" "$sysroot/bin/rustdoc" "$work/ctx/rust/bin/"
  cp -a "$sysroot/lib" "$work/ctx/rust/lib"
  # The builder fetches from crates.io and PyPI: it trusts what this host trusts, so it also
  # works behind a TLS-inspecting proxy whose CA only the host knows.
  host_ca=${HOST_CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}
  if [ -f "$host_ca" ]; then cp "$host_ca" "$work/ctx/host-ca.crt"; else : > "$work/ctx/host-ca.crt"; fi
  cp Dockerfile.builder "$work/ctx/Dockerfile"
  docker build --build-arg BASE_IMAGE="$BASE" -t "$BUILDER" "$work/ctx" > "$work/build.log" 2>&1 \
    || { tail -30 "$work/build.log" >&2; die "building $BUILDER failed (log above)"; }
  log "built $BUILDER"
else
  log "$BUILDER exists"
fi
