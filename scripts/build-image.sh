#!/usr/bin/env bash
# Builds and checks the container image deploy/Dockerfile with Debian's
# podman, on a machine that reaches Debian's package mirror but no image
# registry (issue 17). Run by hand, as root; not part of CI.
#
#   scripts/build-image.sh            # image blindspot:dev, then a health check
#
# 1. Installs podman, buildah and debootstrap (Debian 12 packages).
# 2. Makes the Dockerfile's two base images from Debian's packages with
#    debootstrap, since no registry is reachable: `debian:12` (minbase plus
#    apt's needs; the build stage installs its own packages with
#    scripts/install-deps.sh) and `debian:12-slim` (the same minbase; the
#    runtime stage installs only shared libraries). Both are tagged under
#    those names so the Dockerfile builds unchanged.
# 3. Builds deploy/Dockerfile with `--format docker` (the OCI format drops
#    HEALTHCHECK), runs the image on a free loopback port, waits for the
#    container's own health check and asks the server's health with the
#    CLI from the host, then stops the container (SIGTERM, 15 s). Without
#    systemd as PID 1 podman logs "unable to get systemd connection to add
#    healthchecks" (its periodic timer); `podman healthcheck run` below
#    runs the check itself.
# Verified on a Debian 12 sandbox that needed the runc fallback below:
# built, healthy, SERVING, stopped.
# Every step says what it runs; the first that fails ends the script with
# its message.
set -euo pipefail
cd "$(dirname "$0")/.."
image=${IMAGE:-blindspot:dev}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
work=$(mktemp -d)
container=
podman=(podman)
cleanup() {
  [ -n "$container" ] && "${podman[@]}" rm -f "$container" >/dev/null 2>&1
  rm -rf "$work"
}
trap cleanup EXIT
step() { echo "== $*" >&2; }

step "installing podman buildah debootstrap"
if ! command -v podman >/dev/null || ! command -v debootstrap >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends podman buildah debootstrap \
    uidmap slirp4netns fuse-overlayfs ca-certificates >/dev/null
fi

base() {  # TAG: a Debian 12 minbase root file system as image TAG
  local tag=$1 root=$work/${1//[:.]/_}
  if podman image exists "$tag"; then
    step "$tag exists"
    return
  fi
  step "debootstrap bookworm ($mirror) for $tag"
  debootstrap --variant=minbase --include=ca-certificates bookworm "$root" \
    "$mirror" >"$work/debootstrap.log" 2>&1 ||
    { tail -20 "$work/debootstrap.log" >&2; exit 1; }
  rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin
  step "importing $tag"
  tar -C "$root" -c . | podman import \
    --change 'CMD ["/bin/bash"]' --change 'ENV LANG=C.UTF-8' - "$tag" >/dev/null
}
base debian:12
base debian:12-slim

# Podman's defaults raise RLIMIT_NOFILE/NPROC for every container, and its
# default runtime crun refuses hybrid cgroups; a sandbox that forbids
# setrlimit or mounts cgroups v1+v2 then fails every RUN. Tried first as
# is; on failure with runc and no default ulimits, and said so.
podman=(podman)
if ! "${podman[@]}" run --rm debian:12 true 2>"$work/run.err"; then
  step "podman run fails ($(tail -1 "$work/run.err")); retrying with runc and no default ulimits"
  command -v runc >/dev/null || apt-get install -y -qq --no-install-recommends runc >/dev/null
  printf '[containers]\ndefault_ulimits = []\n' >"$work/containers.conf"
  podman=(env CONTAINERS_CONF="$work/containers.conf" podman --runtime runc)
  "${podman[@]}" run --rm debian:12 true ||
    { echo "podman cannot run a container here, even with runc" >&2; exit 1; }
fi

step "podman build --format docker -f deploy/Dockerfile -t $image ."
"${podman[@]}" build --format docker -f deploy/Dockerfile -t "$image" .

port=${PORT:-50151}
step "podman run $image on 127.0.0.1:$port"
container=$("${podman[@]}" run -d -p 127.0.0.1:"$port":50051 "$image")
healthy=
for _ in $(seq 30); do
  status=$("${podman[@]}" healthcheck run "$container" >/dev/null 2>&1 && echo healthy || echo starting)
  if [ "$status" = healthy ]; then healthy=1; break; fi
  sleep 1
done
[ -n "$healthy" ] || { "${podman[@]}" logs "$container" >&2; echo "the image's HEALTHCHECK never passed" >&2; exit 1; }
step "blindspot-cli health against the container"
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build --target blindspot-cli >/dev/null
build/bin/blindspot-cli --target=127.0.0.1:"$port" --deadline_s=5 health
step "stopping (SIGTERM, 15 s)"
"${podman[@]}" stop -t 15 "$container" >/dev/null
"${podman[@]}" rm "$container" >/dev/null
container=
echo "image $image: built, healthy, stopped" >&2
