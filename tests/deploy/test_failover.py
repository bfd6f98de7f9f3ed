"""Failover and whole-set restart (issue 7): three blindspot-server replicas
sharing ONE data dir behind HAProxy (deploy/haproxy/haproxy.cfg).

- Failover: 12 vehicles, each planned once, then fed a deterministic
  sequence of point-cloud UpdateMaps through the balancer (one client
  thread per vehicle, one attempt per call). The replica holding the most
  vehicles is SIGKILLed after a number of acknowledged updates; the feeders
  go on (a failed update is skipped, not retried) until every vehicle has
  been sent its whole sequence. HAProxy marks the dead replica down, its
  vehicles hash to the others, which load them (snapshot + update log)
  from the shared dir under their leases. Then every vehicle's ExportMap
  equals, byte for byte, the ExportMap of a reference vehicle on a separate
  server fed exactly the acknowledged updates in order (or those plus the
  one update in flight at the kill, which may have been logged without its
  reply arriving).
- Whole-set restart: SIGTERM the live replicas, start three new ones on the
  same dir (and a new HAProxy), and every vehicle answers GetVehicle with
  its trajectory id and map revision as before.

ctest (tests/deploy/deploy_tests.cmake) sets BLINDSPOT_SERVER,
BLINDSPOT_HAPROXY and BLINDSPOT_HAPROXY_CFG (as for test_haproxy.py).
Loopback only; every process is stopped by the test that started it; every
wait is bounded.
"""

import os
import shutil
import threading
import time

import pytest

from blindspot_client import BlindspotError, PlannerClient

from test_haproxy import (DEFAULT_CFG, GOAL, START, HAProxyProcess,
                          ServerProcess, _binary, _wait)

VEHICLES = 12
UPDATES = 16               # per vehicle
KILL_AFTER_ACKS = 70       # of VEHICLES * UPDATES
CALL_TIMEOUT_S = 10.0
FEED_DEADLINE_S = 90.0


def cloud(vehicle, k):
    """The k-th update of a vehicle: a patch of wall beside the way, seen
    from a sensor that moves along it; different per vehicle."""
    x = 2.0 + 0.05 * k + 0.02 * vehicle
    points = [(x, 1.0 + 0.08 * y, 0.4 + 0.08 * z)
              for y in range(20) for z in range(15)]
    origin = (0.5 + 0.05 * k, 0.0, 1.0)
    return points, origin


def start_replicas(server, tmp, data_dir, tag):
    replicas = {}
    try:
        for i in (1, 2, 3):
            name = "r%d" % i
            replicas[name] = ServerProcess(
                server, name, str(data_dir),
                str(tmp / ("%s-%s.log" % (tag, name))),
                ["--require_routing_header", "--replica_id=%s-%s" % (tag, name),
                 "--save_interval_s=0.5", "--vehicle_idle_release_s=0",
                 "--durability=every_call"])
    except BaseException:
        for r in replicas.values():
            r.close()
        raise
    return replicas


def start_proxy(haproxy, cfg, tmp, replicas, tag):
    proxy = HAProxyProcess(haproxy, cfg,
                           [replicas[n].address for n in ("r1", "r2", "r3")],
                           str(tmp / ("%s-haproxy.log" % tag)))
    try:
        proxy.wait_servers({n: ("UP", "L7OK") for n in replicas},
                           "all replicas UP with a passed gRPC check")
    except BaseException:
        proxy.close()
        raise
    return proxy


def feed(address, vehicles, kill):
    """Feeds every vehicle its updates; calls kill() once KILL_AFTER_ACKS
    were acknowledged. Returns {vehicle: [(k, "ok" | "uncertain")]}: the
    acknowledged updates in order, and the one in flight at the kill."""
    lock = threading.Lock()
    acks = [0]
    kill_time = [None]
    outcome = {v: [] for v in vehicles}
    deadline = time.monotonic() + FEED_DEADLINE_S

    def run(index, vehicle):
        with PlannerClient(address, timeout_s=CALL_TIMEOUT_S,
                           max_attempts=1) as client:
            for k in range(UPDATES):
                assert time.monotonic() < deadline, "feeding took too long"
                points, origin = cloud(index, k)
                started = time.monotonic()
                try:
                    client.update_map_cloud(vehicle, points, origin,
                                            stamp_s=0.1 * (k + 1))
                except BlindspotError:
                    with lock:
                        if kill_time[0] is not None and \
                                started <= kill_time[0]:
                            outcome[vehicle].append((k, "uncertain"))
                    # Not yet routed to a live replica: let HAProxy see it.
                    time.sleep(0.2)
                    continue
                with lock:
                    outcome[vehicle].append((k, "ok"))
                    acks[0] += 1
                    if acks[0] == KILL_AFTER_ACKS:
                        kill_time[0] = time.monotonic()
                        kill()

    threads = [threading.Thread(target=run, args=(i, v), daemon=True)
               for i, v in enumerate(vehicles)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=FEED_DEADLINE_S + 10)
        assert not t.is_alive(), "a feeder did not finish"
    assert kill_time[0] is not None, "the run ended before the kill"
    return outcome


def test_failover_and_whole_set_restart(tmp_path):
    server = _binary("BLINDSPOT_SERVER")
    haproxy = _binary("BLINDSPOT_HAPROXY", shutil.which("haproxy"))
    cfg = os.environ.get("BLINDSPOT_HAPROXY_CFG") or DEFAULT_CFG
    data_dir = tmp_path / "shared"
    data_dir.mkdir()
    vehicles = ["uav-%02d" % i for i in range(VEHICLES)]
    stoppable = []
    try:
        replicas = start_replicas(server, tmp_path, data_dir, "a")
        stoppable.extend(replicas.values())
        proxy = start_proxy(haproxy, cfg, tmp_path, replicas, "a")
        stoppable.append(proxy)
        client = PlannerClient(proxy.address, timeout_s=CALL_TIMEOUT_S,
                               max_attempts=1)
        for v in vehicles:
            client.create_vehicle(v)
            client.plan(v, START, GOAL, stamp_s=0.0)
        homes = {}
        for name, r in replicas.items():
            with PlannerClient(r.address, timeout_s=CALL_TIMEOUT_S) as d:
                for held in d.list_vehicles():
                    homes.setdefault(name, []).append(held.vehicle_id)
        victim = max(homes, key=lambda n: len(homes[n]))
        assert len(homes[victim]) >= 2, homes
        print("\nhomes: %s; killing %s" % (
            {n: len(vs) for n, vs in homes.items()}, victim))

        outcome = feed(proxy.address, vehicles, replicas[victim].kill)
        assert not replicas[victim].alive()
        proxy.wait_servers({victim: ("DOWN", "")}, "the killed replica DOWN")

        # Every vehicle answers again (bounded), its map is the reference's.
        def answers(v):
            def ask():
                try:
                    return client.get_vehicle(v)
                except BlindspotError:
                    return None
            return _wait(ask, 30.0, "vehicle %s answering" % v)

        before = {v: answers(v).status for v in vehicles}
        ref_dir = tmp_path / "ref"
        ref_dir.mkdir()
        reference = ServerProcess(server, "reference", str(ref_dir),
                                  str(tmp_path / "reference.log"))
        stoppable.append(reference)
        moved = 0
        with PlannerClient(reference.address,
                           timeout_s=CALL_TIMEOUT_S) as ref:
            for i, v in enumerate(vehicles):
                acked = [k for k, what in outcome[v] if what == "ok"]
                uncertain = [k for k, what in outcome[v]
                             if what == "uncertain"]
                assert len(uncertain) <= 1, (v, outcome[v])
                variants = [acked]
                if uncertain:
                    variants.append(sorted(acked + uncertain))
                got = client.export_map(v)
                matched = False
                for n, sequence in enumerate(variants):
                    rid = "%s-%d" % (v, n)
                    ref.create_vehicle(rid)
                    for k in sequence:
                        points, origin = cloud(i, k)
                        ref.update_map_cloud(rid, points, origin,
                                             stamp_s=0.1 * (k + 1))
                    matched = matched or ref.export_map(rid) == got
                assert matched, (
                    "%s (held by %s before the kill): the map (%d bytes) "
                    "equals no reference of its %d acknowledged updates" %
                    (v, [n for n in homes if v in homes[n]], len(got),
                     len(acked)))
                if v in homes[victim]:
                    moved += 1
        assert moved == len(homes[victim])
        client.close()

        # Whole-set restart on the same dir.
        for name, r in replicas.items():
            r.close()
        proxy.close()
        replicas = start_replicas(server, tmp_path, data_dir, "b")
        stoppable.extend(replicas.values())
        proxy = start_proxy(haproxy, cfg, tmp_path, replicas, "b")
        stoppable.append(proxy)
        with PlannerClient(proxy.address, timeout_s=CALL_TIMEOUT_S,
                           max_attempts=1) as again:
            for v in vehicles:
                status = again.get_vehicle(v).status
                assert status.trajectory_id == before[v].trajectory_id, v
                assert status.trajectory_id > 0, v
                assert status.map_revision == before[v].map_revision, v
    finally:
        for p in reversed(stoppable):
            p.close()
