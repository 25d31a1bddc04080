#!/usr/bin/env bash
# Makes the base image localhost/debian:bookworm once (podman keeps it):
# pulled when a registry answers, else built with debootstrap from Debian's
# mirror, with the same apt sources as the official debian:bookworm-slim.
set -euo pipefail
image=${HEADWAY_BASE_IMAGE:-localhost/debian:bookworm}
if podman image exists "$image"; then
  echo "base-image: $image (cached)"
  exit 0
fi
if timeout 60 podman pull -q docker.io/library/debian:bookworm-slim >/dev/null 2>&1; then
  podman tag docker.io/library/debian:bookworm-slim "$image"
  echo "base-image: $image from docker.io/library/debian:bookworm-slim"
  exit 0
fi
command -v debootstrap >/dev/null || { echo "base-image: needs debootstrap (scripts/setup-deps.sh)" >&2; exit 1; }
root=$(mktemp -d /tmp/headway-bookworm.XXXXXX)
trap 'rm -rf "$root"' EXIT
echo "base-image: no registry; debootstrap bookworm (about a minute)"
debootstrap --variant=minbase bookworm "$root" http://deb.debian.org/debian >"$root.log" 2>&1 ||
  { tail -20 "$root.log" >&2; rm -f "$root.log"; exit 1; }
rm -f "$root.log" "$root/etc/apt/sources.list"
cat >"$root/etc/apt/sources.list.d/debian.sources" <<'SOURCES'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm bookworm-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb
URIs: http://deb.debian.org/debian-security
Suites: bookworm-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SOURCES
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
tar -C "$root" -c . | podman import -q - "$image" >/dev/null
echo "base-image: $image built with debootstrap"
