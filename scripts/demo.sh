#!/usr/bin/env bash
# Builds blindspot (Release) into build/ and runs the main job: plans a
# trajectory through the shipped corridor world and prints it.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build -j"$(nproc)" --target blindspot-plan
build/bin/blindspot-plan --scenario=scenarios/demo/corridor.json "$@"
