#!/usr/bin/env bash
# The paper's experiments, all of them, from one script (issue 15, part 4).
# Flies every shipped scenario on the scenario's flight loop (REALISTIC by
# default, docs/SCENARIOS.md) and regenerates docs/RESULTS.md:
#   main      the three planner modes on the guided initial planner, and the
#             framework and the optimistic mode on the ego initial planner
#             (EGO-Planner as released: the paper's baseline): Tables 1, 6
#   heldout   framework and optimistic (guided) on seeds 101-110, which no
#             decision of issue 15 part 3 looked at
#   measured  framework and optimistic (guided) with --plan_latency=measured
#   known     optimistic (guided) with --known_world: the world's truth in
#             the map before the flight, what foresight could give
#   weights   the framework on full_a with one score weight varied at a
#             time (the paper's Tables 2-4)
#   speeds    every guided planner on every scenario at 2-6 m/s (the
#             scenario's own speed is the main run); full_b at 3-5 m/s is
#             the paper's Table 5. SWEEP_EGO=1 adds the two ego planners
#             (hours: EGO's A* dominates).
# 10 trials each unless TRIALS is set. Reports and plots go to
# build/results/<part>/, plots shown by RESULTS.md to docs/results/.
#   scripts/run_experiments.sh                # everything (~1.5 h, 2 cores)
#   PARTS="main heldout" scripts/run_experiments.sh
#   TRIALS=2 scripts/run_experiments.sh       # quicker
# Parts not run keep their reports from an earlier run; the table is built
# from whatever build/results holds.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build -j"$(nproc)" --target blindspot-sim
out=build/results
trials=${TRIALS:-10}
parts=${PARTS:-main heldout measured known weights speeds}
sim=build/bin/blindspot-sim
scenarios=(scenarios/partial/*.json scenarios/full/*.json scenarios/real/*.json
           scenarios/stress/*.json)
name_of() { echo "$(basename "$(dirname "$1")")_$(basename "$1" .json)"; }
speed_of() {  # the scenario's limits.max_speed
  /usr/bin/python3 -c 'import json,sys; print(float(json.load(open(sys.argv[1]))["limits"]["max_speed"]))' "$1"
}
log() { echo "$(date +%T) $*" >&2; }

# fly DIR INITIAL PLANNERS [sim flags...]: every scenario into DIR.
fly() {
  local dir=$1 initial=$2 planners=$3 f
  shift 3
  mkdir -p "$dir"
  for f in "${scenarios[@]}"; do
    log "$dir: $(name_of "$f") ($trials trials, $planners on $initial)"
    "$sim" --scenario="$f" --planner="$planners" --initial_planner="$initial" \
      --trials="$trials" --report="$dir/$(name_of "$f").json" \
      --plot="$dir/$(name_of "$f").svg" --progress=false "$@" >/dev/null
  done
}

# Provenance: each part's commit (a `-dirty` suffix for uncommitted
# changes) in $out/commits.txt, the newest line per part counting;
# scripts/results_table.py prints them.
commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
if [ "$commit" != unknown ] && ! git diff --quiet HEAD -- 2>/dev/null; then
  commit="$commit-dirty"
fi
mkdir -p "$out"

# Two queues, one per core; each line of a queue is one command.
queue_a=() queue_b=()
for part in $parts; do
  echo "$part $commit" >> "$out/commits.txt"
  case $part in
    main)
      rm -rf "$out/guided" "$out/ego"
      queue_a+=("fly $out/guided guided framework,optimistic,conservative")
      queue_b+=("fly $out/ego ego framework,optimistic") ;;
    heldout)
      rm -rf "$out/heldout"
      queue_a+=("fly $out/heldout guided framework,optimistic --seed=101") ;;
    measured)
      rm -rf "$out/measured"
      queue_b+=("fly $out/measured guided framework,optimistic --plan_latency=measured") ;;
    known)
      rm -rf "$out/known"
      queue_b+=("fly $out/known guided optimistic --known_world") ;;
    weights)
      rm -rf "$out/weights"
      mkdir -p "$out/weights"
      # The paper's values (Tables 2-4); the other two weights at its
      # fixed values w_t = 1.0, w_e = 0.5, w_s = 0.5.
      for v in 0 0.1 0.5 1.0 2.0 10 100; do
        queue_a+=("$sim --scenario=scenarios/full/a.json --planner=framework --trials=$trials --full_weights=$v,0.5,0.5 --report=$out/weights/w_t_$v.json --progress=false")
      done
      for v in 0 0.1 0.3 0.5 1.0 10 100; do
        queue_b+=("$sim --scenario=scenarios/full/a.json --planner=framework --trials=$trials --full_weights=1.0,$v,0.5 --report=$out/weights/w_e_$v.json --progress=false")
      done
      for v in 0 0.1 0.5 1.0 10 30 100; do
        queue_a+=("$sim --scenario=scenarios/full/a.json --planner=framework --trials=$trials --full_weights=1.0,0.5,$v --report=$out/weights/w_s_$v.json --progress=false")
      done ;;
    speeds)
      rm -rf "$out/speeds"
      mkdir -p "$out/speeds"
      k=0
      for f in "${scenarios[@]}"; do
        own=$(speed_of "$f")
        for v in 2 3 4 5 6; do
          # The scenario's own speed is the main run.
          if /usr/bin/python3 -c "import sys; sys.exit(float(sys.argv[1]) != float(sys.argv[2]))" "$v" "$own"; then
            continue
          fi
          cmd="$sim --scenario=$f --planner=framework,optimistic,conservative --trials=$trials --max_speed=$v --report=$out/speeds/$(name_of "$f").v$v.json --progress=false"
          if [ "${SWEEP_EGO:-0}" = 1 ]; then
            cmd="$cmd && $sim --scenario=$f --planner=framework,optimistic --initial_planner=ego --trials=$trials --max_speed=$v --report=$out/speeds/$(name_of "$f").v$v.ego.json --progress=false"
          fi
          if (( k % 2 )); then queue_a+=("$cmd"); else queue_b+=("$cmd"); fi
          k=$((k + 1))
        done
      done ;;
    *) echo "unknown part $part (main heldout measured known weights speeds)" >&2; exit 2 ;;
  esac
done

run_queue() {
  local cmd
  for cmd in "$@"; do
    log "$cmd"
    eval "$cmd" >/dev/null
  done
}
run_queue "${queue_a[@]}" &
a=$!
run_queue "${queue_b[@]}" &
b=$!
wait "$a"
wait "$b"

# The plots of the main run, replaced only when this build has that run.
for sub in guided ego; do
  if ls "$out/$sub"/*.svg >/dev/null 2>&1; then
    rm -rf "docs/results/$sub"
    mkdir -p "docs/results/$sub"
    cp "$out/$sub"/*.svg "docs/results/$sub/"
  fi
done
mkdir -p docs/results/sweep
/usr/bin/python3 scripts/results_table.py "$out" docs/results/sweep > docs/RESULTS.md
log "wrote docs/RESULTS.md"
