#!/usr/bin/env bash
# Builds blindspot (Release) into build/ and runs the main job: flies the
# default scenario (a corridor turn with an obstacle hidden behind the
# corner) with the three planner modes side by side, prints the comparison
# table and writes an SVG plot of the flights.
#   scripts/demo.sh [--scenario=FILE] [--trials=N] [any blindspot-sim flag]
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build -j"$(nproc)" --target blindspot-sim blindspot-plan
build/bin/blindspot-sim --scenario=scenarios/partial/route_1.json \
  --planner=all --trials=3 --plot=build/demo.svg --report=build/demo.json "$@"
