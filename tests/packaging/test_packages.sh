#!/usr/bin/env bash
# The Debian packages (cmake/Packaging.cmake, issue 17): builds both with
# cpack from BUILD_DIR into a temporary directory, checks their names,
# contents, conffile and dependencies, verifies the systemd unit on the
# unpacked tree (systemd is not PID 1 here, so the unit is not started),
# then runs the unit's ExecStart line by hand with its EnvironmentFile
# from the unpacked tree and talks to that server with the unpacked CLI
# and the unpacked Python client. Bounded: every wait has a timeout, the
# server is stopped on exit.
#   tests/packaging/test_packages.sh BUILD_DIR
set -euo pipefail
build=$(cd "${1:?usage: test_packages.sh BUILD_DIR}" && pwd)
work=$(mktemp -d)
server_pid=
cleanup() {
  [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null && wait "$server_pid" 2>/dev/null
  rm -rf "$work"
}
trap cleanup EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }
check() { "$@" || fail "$*"; }

# ------------------------------------------------------------- build them
(cd "$build" && cpack -G DEB -B "$work/cpack" \
   -D CPACK_OUTPUT_FILE_PREFIX="$work/out" >"$work/cpack.log" 2>&1) ||
  { cat "$work/cpack.log" >&2; fail "cpack"; }
server_deb=$(ls "$work"/out/blindspot_*.deb 2>/dev/null | head -1 || true)
python_deb=$(ls "$work"/out/python3-blindspot-client_*_all.deb 2>/dev/null | head -1 || true)
[ -f "$server_deb" ] || fail "no blindspot_*.deb in $(ls "$work/out")"
[ -f "$python_deb" ] || fail "no python3-blindspot-client_*_all.deb"

# --------------------------------------------------------------- metadata
field() { dpkg-deb -f "$1" "$2"; }
[ "$(field "$server_deb" Package)" = blindspot ] || fail "server package name"
[ "$(field "$python_deb" Package)" = python3-blindspot-client ] || fail "python package name"
[ "$(field "$python_deb" Architecture)" = all ] || fail "python package architecture"
depends=$(field "$server_deb" Depends)
# Computed from the binaries by dpkg-shlibdeps: the libraries they link.
for lib in libgrpc++1.51 libprotobuf32 liboctomap1.9 libabsl20220623 libc6; do
  [[ ",$depends," == *"$lib"* ]] || fail "blindspot Depends lacks $lib: $depends"
done
pydeps=$(field "$python_deb" Depends)
for dep in python3 python3-grpcio python3-protobuf; do
  [[ ", $pydeps," == *", $dep"[,\ ]* ]] || fail "python Depends lacks $dep: $pydeps"
done

contents() { dpkg-deb -c "$1" | awk '{print $6}' | sed 's|^\./|/|'; }
contents "$server_deb" >"$work/server.files"
contents "$python_deb" >"$work/python.files"
for f in /usr/bin/blindspot-server /usr/bin/blindspot-cli /usr/bin/blindspot-sim \
         /lib/systemd/system/blindspot-server.service /etc/default/blindspot \
         /usr/share/doc/blindspot/DEPLOY.md; do
  grep -qx "$f" "$work/server.files" || fail "blindspot lacks $f"
done
for f in /usr/lib/python3/dist-packages/blindspot_client/client.py \
         /usr/lib/python3/dist-packages/blindspot/v1/planner_pb2.py \
         /usr/lib/python3/dist-packages/blindspot/v1/planner_pb2_grpc.py; do
  grep -qx "$f" "$work/python.files" || fail "python3-blindspot-client lacks $f"
done
# No binaries in the Python package, no Python module in the server's.
! grep -q "^/usr/bin/" "$work/python.files" || fail "python package ships binaries"
! grep -q "dist-packages" "$work/server.files" || fail "server package ships Python"
mkdir "$work/control"
dpkg-deb -e "$server_deb" "$work/control"
grep -qx /etc/default/blindspot "$work/control/conffiles" || fail "/etc/default/blindspot is not a conffile"

# ------------------------------------------------------------ unpack, unit
root=$work/root
dpkg-deb -x "$server_deb" "$root"
dpkg-deb -x "$python_deb" "$root"
unit=$root/lib/systemd/system/blindspot-server.service
if command -v systemd-analyze >/dev/null; then
  # The tree is what the packages install; systemd's own units (the
  # targets the unit orders itself against) come from this machine's
  # systemd, as on a machine that has it. --root resolves the unit's paths
  # (ExecStart, EnvironmentFile) in the tree.
  for t in /lib/systemd/system/*.target; do
    [ -e "$root/lib/systemd/system/$(basename "$t")" ] || cp "$t" "$root/lib/systemd/system/"
  done
  systemd-analyze verify --root="$root" --man=no \
    /lib/systemd/system/blindspot-server.service >"$work/verify.log" 2>&1 ||
    { cat "$work/verify.log" >&2; fail "systemd-analyze verify"; }
  if grep -i "blindspot-server.service" "$work/verify.log" >&2; then
    fail "systemd-analyze verify reported the unit"
  fi
else
  fail "systemd-analyze is not installed (scripts/install-deps.sh installs systemd)"
fi
for key in DynamicUser=yes StateDirectory=blindspot Restart=on-failure \
           EnvironmentFile=/etc/default/blindspot NoNewPrivileges=yes \
           ProtectSystem=strict; do
  grep -qx "$key" "$unit" || fail "unit lacks $key"
done

# ------------------------------------- ExecStart by hand, CLI, Python client
exec_start=$(sed -n 's/^ExecStart=//p' "$unit")
[ -n "$exec_start" ] || fail "unit has no ExecStart"
# The EnvironmentFile as systemd reads it (KEY="value" lines), with the
# ports made free ones so the test never collides with a running server.
env_file=$work/default
sed -e 's/--listen=[^ "]*/--listen=127.0.0.1:0/' \
    -e 's/--metrics_listen=[^ "]*/--metrics_listen=127.0.0.1:0/' \
    "$root/etc/default/blindspot" >"$env_file"
grep -q 'listen=127.0.0.1:0' "$env_file" || fail "EnvironmentFile has no --listen"
set -a
# shellcheck disable=SC1090
. "$env_file"
set +a
export STATE_DIRECTORY=$work/state
mkdir -m 0700 "$STATE_DIRECTORY"
# systemd's expansion: ${VAR} as one word, $VAR split at whitespace.
line=${exec_start//\$\{STATE_DIRECTORY\}/$STATE_DIRECTORY}
line=${line//\$BLINDSPOT_SERVER_FLAGS/$BLINDSPOT_SERVER_FLAGS}
line=${line//\/usr\/bin\//$root\/usr\/bin\/}
read -r -a argv <<<"$line"
[ "${argv[0]}" = "$root/usr/bin/blindspot-server" ] || fail "ExecStart runs ${argv[0]}"
"${argv[@]}" >"$work/server.out" 2>"$work/server.err" &
server_pid=$!
port=
for _ in $(seq 100); do
  port=$(sed -n 's/^blindspot-server listening on 127\.0\.0\.1:\([0-9]*\)$/\1/p' "$work/server.out")
  [ -n "$port" ] && break
  kill -0 "$server_pid" 2>/dev/null || { cat "$work/server.err" >&2; fail "server exited"; }
  sleep 0.1
done
[ -n "$port" ] || { cat "$work/server.err" >&2; fail "server did not say where it listens"; }

cli=$root/usr/bin/blindspot-cli
health=$("$cli" --target=127.0.0.1:"$port" --deadline_s=5 health)
[[ "$health" == *SERVING* ]] || fail "CLI health: $health"
"$cli" --target=127.0.0.1:"$port" --deadline_s=5 create uav1 >/dev/null || fail "CLI create"

PYTHONPATH=$root/usr/lib/python3/dist-packages /usr/bin/python3 - "$port" <<'PY' || fail "Python client"
import sys
import blindspot_client
c = blindspot_client.PlannerClient(f"127.0.0.1:{sys.argv[1]}", timeout_s=5)
assert c.health() == "SERVING", c.health()
ids = [v.vehicle_id for v in c.list_vehicles()]
assert ids == ["uav1"], ids
PY

# SIGTERM as systemd stops it: a clean exit, the vehicle saved in the
# state directory the unit gives.
kill -TERM "$server_pid"
status=0
for _ in $(seq 100); do kill -0 "$server_pid" 2>/dev/null || break; sleep 0.1; done
wait "$server_pid" || status=$?
server_pid=
[ "$status" = 0 ] || { cat "$work/server.err" >&2; fail "server exit status $status"; }
[ -n "$(ls -A "$STATE_DIRECTORY")" ] || fail "nothing saved in STATE_DIRECTORY"
echo "packages OK: $(basename "$server_deb") $(basename "$python_deb")"
