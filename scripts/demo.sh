#!/usr/bin/env bash
# Builds blindspot (Release) into build/ and runs the main job as an
# onboard client would: starts the planning server (blindspot-server on a
# free loopback port), flies the default scenario (a corridor turn with an
# obstacle hidden behind the corner) through it with the three planner
# modes side by side, prints the comparison table, writes an SVG plot of
# the flights, and stops the server (SIGTERM: it drains and exits).
#   scripts/demo.sh [--scenario=FILE] [--trials=N] [any blindspot-sim flag]
#   BLINDSPOT_IN_PROCESS=1 scripts/demo.sh   # the same flights without a server
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build -j"$(nproc)" --target blindspot-sim blindspot-server blindspot-cli

sim=(build/bin/blindspot-sim --scenario=scenarios/partial/route_1.json
  --planner=all --trials=3 --plot=build/demo.svg --report=build/demo.json)
if [ "${BLINDSPOT_IN_PROCESS:-0}" = "1" ]; then
  exec "${sim[@]}" "$@"
fi

log=build/demo-server.log
build/bin/blindspot-server --listen=127.0.0.1:0 >"$log" 2>&1 &
server_pid=$!
trap 'kill -TERM "$server_pid" 2>/dev/null || true; wait "$server_pid" 2>/dev/null || true' EXIT
address=""
for _ in $(seq 1 100); do  # up to 10 s for the server to listen
  address=$(sed -n 's/^blindspot-server listening on \(.*\)$/\1/p' "$log" | head -n 1)
  [ -n "$address" ] && break
  if ! kill -0 "$server_pid" 2>/dev/null; then
    echo "demo: blindspot-server exited:" >&2; cat "$log" >&2; exit 1
  fi
  sleep 0.1
done
if [ -z "$address" ]; then
  echo "demo: blindspot-server did not report its address within 10 s" >&2
  cat "$log" >&2; exit 1
fi
echo "demo: blindspot-server on $address (log: $log)" >&2
"${sim[@]}" --server="$address" "$@"
build/bin/blindspot-cli --target="$address" health
