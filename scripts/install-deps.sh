#!/usr/bin/env bash
# Installs every Debian 12 package blindspot needs to build, test and
# benchmark. Idempotent: when everything is already installed it prints
# nothing and touches no package list. Needs root (or sudo) only when
# something is missing.
set -euo pipefail

PACKAGES=(
  cmake g++ make pkg-config git ca-certificates
  libeigen3-dev liboctomap-dev libabsl-dev liblbfgspp-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  grpc-proto python3-grpcio python3-protobuf python3-pytest python3-yaml
  libcpp-httplib-dev
  libgoogle-perftools-dev
  clang-format
  haproxy
  openssl
  dpkg-dev systemd
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
[ ${#missing[@]} -eq 0 ] && exit 0

echo "install-deps: installing ${missing[*]}" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq >/dev/null
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install-deps: done" >&2
