"""Durability of acknowledged UpdateMaps (issue 7, update log): a
blindspot-server with --data_dir is killed with SIGKILL in the middle of a
load run; restarted on the same directory, every vehicle's map equals, byte
for byte of its ExportMap (.bt), a reference vehicle on a separate
in-memory server fed exactly the updates that were acknowledged (OK) before
the kill - or those plus the one update in flight at the kill, which may
have been logged without its reply arriving.

Run for both --durability policies (a process crash loses nothing with
either: batched write()s before replying, and the kernel keeps the page
cache). A short --save_interval_s makes compactions happen during the run,
so the restored maps come from a snapshot plus a log.

ctest (tests/deploy/deploy_tests.cmake) sets BLINDSPOT_SERVER; run with
Debian's /usr/bin/python3. Everything listens on 127.0.0.1:0; every process
is stopped by the fixture that started it; every wait is bounded.
"""

import os
import threading
import time

import pytest

from blindspot_client import BlindspotError, PlannerClient

from test_haproxy import ServerProcess, _binary

VEHICLES = 6
UPDATES = 40          # per vehicle, at most
KILL_AFTER_ACKS = 90  # SIGKILL once this many updates were acknowledged
CALL_TIMEOUT_S = 20.0


def cloud(vehicle, k):
    """The k-th update of a vehicle: a patch of wall seen from a sensor
    that moves; different per vehicle."""
    x = 2.0 + 0.05 * k + 0.1 * vehicle
    points = [(x, -1.0 + 0.08 * y + 0.01 * k, 0.4 + 0.08 * z)
              for y in range(25) for z in range(20)]
    origin = (0.1 * k, 0.02 * vehicle, 1.0)
    return points, origin


def run_until_killed(address, server, vehicles):
    """Feeds every vehicle its updates (one thread per vehicle, in order)
    and SIGKILLs `server` after KILL_AFTER_ACKS acknowledgements. Returns
    {vehicle: (acked count, whether one more was in flight, map revision
    of the last acknowledged update)} and the latencies of the
    acknowledged calls."""
    acked = {v: 0 for v in vehicles}
    revision = {v: 0 for v in vehicles}
    inflight = {v: False for v in vehicles}
    latencies = []
    lock = threading.Lock()
    total = [0]
    killed = threading.Event()

    def feed(index, vehicle):
        with PlannerClient(address, timeout_s=CALL_TIMEOUT_S,
                           max_attempts=1) as client:
            for k in range(UPDATES):
                if killed.is_set():
                    return
                points, origin = cloud(index, k)
                inflight[vehicle] = True
                start = time.monotonic()
                try:
                    reply = client.update_map_cloud(vehicle, points, origin,
                                                    stamp_s=0.1 * (k + 1))
                except BlindspotError:
                    return  # the kill: this one is unacknowledged
                elapsed = time.monotonic() - start
                with lock:
                    inflight[vehicle] = False
                    acked[vehicle] += 1
                    revision[vehicle] = reply.update.map_revision
                    latencies.append(elapsed)
                    total[0] += 1
                    if total[0] >= KILL_AFTER_ACKS and not killed.is_set():
                        killed.set()
                        server.kill()
            inflight[vehicle] = False

    threads = [threading.Thread(target=feed, args=(i, v))
               for i, v in enumerate(vehicles)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
        assert not t.is_alive(), "a feeder did not finish"
    assert killed.is_set(), "the run ended before the kill"
    return ({v: (acked[v], inflight[v], revision[v]) for v in vehicles},
            latencies)


@pytest.mark.parametrize("policy", ["every_call", "batched"])
def test_acknowledged_updates_survive_sigkill(tmp_path, policy):
    server_bin = _binary("BLINDSPOT_SERVER")
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    flags = ["--durability=%s" % policy, "--save_interval_s=0.3",
             "--durability_batch_ms=20"]
    vehicles = ["uav-%d" % i for i in range(VEHICLES)]
    processes = []
    try:
        live = ServerProcess(server_bin, "live", str(data_dir),
                             str(tmp_path / "live.log"), flags)
        processes.append(live)
        with PlannerClient(live.address, timeout_s=CALL_TIMEOUT_S) as c:
            c.wait_for_ready(timeout_s=CALL_TIMEOUT_S)
            for v in vehicles:
                c.create_vehicle(v)
        outcome, latencies = run_until_killed(live.address, live, vehicles)
        assert not live.alive()
        assert sum(o[0] for o in outcome.values()) >= KILL_AFTER_ACKS
        latencies.sort()
        print("\n%s: %d acknowledged UpdateMaps of %d points, p50 %.2f ms, "
              "p90 %.2f ms (6 concurrent clients, a save every 0.3 s)" %
              (policy, len(latencies), len(cloud(0, 0)[0]),
               1000 * latencies[len(latencies) // 2],
               1000 * latencies[int(len(latencies) * 0.9)]))

        # What the kill left: snapshots and non-empty update logs (so the
        # restart below replays records, not only snapshots).
        logged = [v for v in vehicles
                  if any(f.name.startswith("log.") and f.stat().st_size > 0
                         for f in (data_dir / "vehicles" / v).iterdir())]
        assert logged, "no vehicle had logged updates at the kill"

        # The reference: an in-memory server, two vehicles per vehicle:
        # the acknowledged updates, and those plus the one in flight.
        ref_dir = tmp_path / "ref-unused"
        ref_dir.mkdir()
        reference = ServerProcess(server_bin, "reference", str(ref_dir),
                                  str(tmp_path / "reference.log"))
        processes.append(reference)
        expected = {}
        with PlannerClient(reference.address,
                           timeout_s=CALL_TIMEOUT_S) as ref:
            for i, v in enumerate(vehicles):
                n, in_flight, _ = outcome[v]
                options = []
                for variant, count in (("acked", n), ("plus", n + 1)):
                    if variant == "plus" and not in_flight:
                        continue
                    rid = "%s-%s" % (v, variant)
                    ref.create_vehicle(rid)
                    for k in range(count):
                        points, origin = cloud(i, k)
                        ref.update_map_cloud(rid, points, origin,
                                             stamp_s=0.1 * (k + 1))
                    options.append((count, ref.export_map(rid)))
                expected[v] = options

        # The restart on the same directory.
        restarted = ServerProcess(server_bin, "restarted", str(data_dir),
                                  str(tmp_path / "restarted.log"), flags)
        processes.append(restarted)
        with PlannerClient(restarted.address,
                           timeout_s=CALL_TIMEOUT_S) as c:
            for v in vehicles:
                got = c.export_map(v)
                matches = [count for count, data in expected[v]
                           if data == got]
                assert matches, (
                    "%s: the restored map (%d bytes) equals no reference "
                    "(acknowledged %d, in flight %s)" %
                    (v, len(got), outcome[v][0], outcome[v][1]))
                # The revision continues: the last acknowledged one, or
                # one more when the update in flight was logged.
                revision = c.get_vehicle(v).status.map_revision
                last = outcome[v][2]
                # (.bt keeps states only: the in-flight update may leave
                # the bytes as they were, then both references match.)
                assert any(revision == last + (count - outcome[v][0])
                           for count in matches), (v, revision, last, matches)
    finally:
        for p in reversed(processes):
            p.close()
