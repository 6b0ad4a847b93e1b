#!/usr/bin/env bash
# Makes the Debian base image the Dockerfiles start FROM, locally, where no image registry
# can be reached: debootstrap a minimal bookworm from Debian's mirror and import it into
# podman under the name the Dockerfiles use. Does nothing when podman has the image; the
# root file system is cached as a tarball, so a second import needs no network.
#   usage: docker/base-image.sh [IMAGE]   (default docker.io/library/debian:bookworm-slim)
set -euo pipefail

IMAGE=${1:-docker.io/library/debian:bookworm-slim}
CACHE=${DINO_CACHE_DIR:-/var/cache/dino}
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
TARBALL="$CACHE/debian-bookworm-minbase.tar"

if podman image exists "$IMAGE"; then
    exit 0
fi
mkdir -p "$CACHE"
if [ ! -s "$TARBALL" ]; then
    rootfs=$(mktemp -d "$CACHE/rootfs.XXXXXX")
    trap 'rm -rf "$rootfs"' EXIT
    echo "base-image: debootstrap bookworm (minbase) from $MIRROR" >&2
    debootstrap --variant=minbase bookworm "$rootfs" "$MIRROR" >"$CACHE/debootstrap.log" 2>&1 || {
        tail -20 "$CACHE/debootstrap.log" >&2
        exit 1
    }
    rm -rf "$rootfs"/var/cache/apt/* "$rootfs"/var/lib/apt/lists/* "$rootfs"/tmp/*
    tar -C "$rootfs" -cf "$TARBALL.part" .
    mv "$TARBALL.part" "$TARBALL"
fi
echo "base-image: importing $TARBALL as $IMAGE" >&2
podman import --change 'CMD ["bash"]' "$TARBALL" "$IMAGE" >/dev/null
