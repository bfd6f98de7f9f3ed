#!/usr/bin/env bash
# Flies every shipped scenario with the three planner modes (10 trials
# each unless TRIALS is set), writes the JSON reports and plots under
# build/results/, and regenerates docs/RESULTS.md from them.
#   scripts/run_experiments.sh            # all scenarios, 10 trials
#   TRIALS=2 scripts/run_experiments.sh   # quicker
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build -j"$(nproc)" --target blindspot-sim
out=build/results
mkdir -p "$out"
trials=${TRIALS:-10}
for f in scenarios/partial/*.json scenarios/full/*.json scenarios/real/*.json scenarios/stress/*.json; do
  [ -f "$f" ] || continue
  name=$(basename "$(dirname "$f")")_$(basename "$f" .json)
  echo "== $f ($trials trials x 3 planners)" >&2
  build/bin/blindspot-sim --scenario="$f" --planner=all --trials="$trials" \
    --report="$out/$name.json" --plot="$out/$name.svg" --progress=false
done
mkdir -p docs/results
cp "$out"/*.svg docs/results/
/usr/bin/python3 scripts/results_table.py "$out" > docs/RESULTS.md
echo "wrote docs/RESULTS.md" >&2
