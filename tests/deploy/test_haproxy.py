"""deploy/haproxy/haproxy.cfg on loopback: three blindspot-server replicas
behind one HAProxy.

ctest (tests/deploy/deploy_tests.cmake) sets
  BLINDSPOT_SERVER       the blindspot-server binary
  BLINDSPOT_HAPROXY      the haproxy binary (HAProxy 2.6, Debian 12)
  BLINDSPOT_HAPROXY_CFG  deploy/haproxy/haproxy.cfg
and runs this file with Debian's /usr/bin/python3. Without them the tests
are skipped.

Everything listens on 127.0.0.1. Replicas listen on port 0 and report their
port on stdout; HAProxy's two listeners are sockets this process binds and
hands over as inherited file descriptors (BLINDSPOT_LISTEN=fd@N), so no port
is guessed. Every process is stopped by the fixture that started it, every
wait is bounded.

Which replica answered a call is read two ways:
  - ListVehicles sent directly to each replica after the calls (always);
  - the response's initial metadata x-blindspot-replica, when the server
    has the --replica_id flag (issue 7; it is passed as r1..r3). Until the
    server has it, the header assertions are not made and the test says so
    on stdout.
"""

import csv
import importlib.util
import io
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
import urllib.request
from concurrent import futures

import grpc
import pytest

from blindspot.v1 import planner_pb2, types_pb2
from blindspot_client import (ROUTING_HEADER, BlindspotError, PlannerClient,
                              make_point_cloud, make_state)

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_CFG = os.path.join(HERE, "..", "..", "deploy", "haproxy",
                           "haproxy.cfg")
REPLICA_HEADER = "x-blindspot-replica"
LISTENING = re.compile(r"blindspot-server listening on (\S+):(\d+)")
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 20.0
CHECKS_TIMEOUT_S = 20.0  # for HAProxy to mark replicas up or down
CALL_TIMEOUT_S = 20.0
VEHICLES = 60

START = (0.5, 0.0, 1.0)
GOAL = (5.5, 0.0, 1.0)
# A 1 m x 1 m patch of wall across the way, 121 points.
WALL = [(3.0, 0.1 * y, 1.0 + 0.1 * z)
        for y in range(-5, 6) for z in range(-5, 6)]


def _binary(env_name, fallback=None):
    path = os.environ.get(env_name) or fallback
    if not path:
        pytest.skip("%s is not set (ctest sets it)" % env_name)
    assert os.access(path, os.X_OK), path
    return path


def _listening_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", 0))
    s.listen(128)
    return s


def _no_proxy_opener():
    # A proxy from the environment must not see loopback requests.
    return urllib.request.build_opener(urllib.request.ProxyHandler({}))


def _wait(predicate, timeout_s, what, interval_s=0.2):
    """Polls predicate() until it returns a true value (returned); fails
    the test after timeout_s with what and the last value."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(interval_s)
    pytest.fail("%s not within %.0f s (last: %r)" % (what, timeout_s, last))


# ------------------------------------------------------------ processes

def server_knows_replica_id(binary):
    out = subprocess.run([binary, "--helpfull"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True,
                         timeout=STOP_TIMEOUT_S).stdout
    return "--replica_id" in out


class ServerProcess:
    """One blindspot-server on 127.0.0.1:0."""

    def __init__(self, binary, name, data_dir, log_path, extra_args=()):
        self.name = name
        self.log = open(log_path, "w")
        self.proc = subprocess.Popen(
            [binary, "--listen=127.0.0.1:0", "--data_dir=%s" % data_dir,
             "--workers=2"] + list(extra_args),
            stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL,
            text=True, bufsize=1)
        self.lines = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.address = self._wait_listening()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def _wait_listening(self):
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.01, deadline -
                                                  time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                self.close()
                pytest.fail("replica %s exited before listening; see %s" %
                            (self.name, self.log.name))
            m = LISTENING.search(line)
            if m:
                return "%s:%s" % (m.group(1), m.group(2))
        self.close()
        pytest.fail("replica %s: no 'listening on' line within %.0f s" %
                    (self.name, READY_TIMEOUT_S))

    def alive(self):
        return self.proc.poll() is None

    def kill(self):
        """SIGKILL: no drain, no save."""
        if self.alive():
            self.proc.kill()
        self.proc.wait(timeout=STOP_TIMEOUT_S)

    def close(self):
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=STOP_TIMEOUT_S)
        self._reader.join(timeout=5)
        self.log.close()


class HAProxyProcess:
    """haproxy -db -f haproxy.cfg with the template's variables set: the
    gRPC and stats listeners are inherited sockets (fd@N)."""

    def __init__(self, binary, cfg, backends, log_path):
        assert len(backends) == 3
        self._front = _listening_socket()
        self._stats = _listening_socket()
        self.address = "127.0.0.1:%d" % self._front.getsockname()[1]
        self.stats_url = "http://127.0.0.1:%d" % self._stats.getsockname()[1]
        env = dict(os.environ)
        env.update({
            "BLINDSPOT_LISTEN": "fd@%d" % self._front.fileno(),
            "BLINDSPOT_HAPROXY_STATS": "fd@%d" % self._stats.fileno(),
            "BLINDSPOT_BACKEND_1": backends[0],
            "BLINDSPOT_BACKEND_2": backends[1],
            "BLINDSPOT_BACKEND_3": backends[2],
        })
        fds = (self._front.fileno(), self._stats.fileno())
        self.proc = None
        self.log = None
        try:
            check = subprocess.run([binary, "-c", "-f", cfg], env=env,
                                   pass_fds=fds, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True,
                                   timeout=STOP_TIMEOUT_S)
            assert check.returncode == 0, "haproxy -c: %s" % check.stdout
            # The check must not warn: a warning is a mistake in the cfg.
            assert "WARNING" not in check.stdout, check.stdout
            self.log = open(log_path, "w")
            self.proc = subprocess.Popen([binary, "-db", "-f", cfg], env=env,
                                         pass_fds=fds, stdout=self.log,
                                         stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)
            self._opener = _no_proxy_opener()
            _wait(self._stats_up, READY_TIMEOUT_S, "HAProxy stats page")
        except BaseException:
            self.close()
            raise
        finally:
            # HAProxy holds its own copies of the listening sockets.
            self._front.close()
            self._stats.close()

    def _stats_up(self):
        if self.proc.poll() is not None:
            pytest.fail("haproxy exited with %s; see %s" %
                        (self.proc.returncode, self.log.name))
        try:
            return self.servers()
        except OSError:
            return None

    def servers(self):
        """{server name: (status, check_status)} of backend blindspot, from
        the stats page's CSV (status: UP, DOWN, "UP 1/2", ...)."""
        with self._opener.open(self.stats_url + "/stats;csv", timeout=5) as r:
            text = r.read().decode("utf-8")
        rows = csv.DictReader(io.StringIO(text.lstrip("# ")))
        return {row["svname"]: (row["status"], row["check_status"])
                for row in rows
                if row["pxname"] == "blindspot"
                and row["svname"] not in ("FRONTEND", "BACKEND")}

    def wait_servers(self, expected, what):
        """Waits until servers() maps every name of expected to a status
        (exact) and check_status (prefix) pair, e.g. ("UP", "L7OK")."""
        def matches():
            servers = self.servers()
            for name, (status, check) in expected.items():
                got = servers.get(name)
                if got is None or got[0] != status or \
                        not got[1].startswith(check):
                    return None
            return servers
        return _wait(matches, CHECKS_TIMEOUT_S, what)

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # hard stop
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=STOP_TIMEOUT_S)
        if self.log is not None:
            self.log.close()


# ------------------------------------------------------------- fixtures

class Cluster:
    def __init__(self, replicas, haproxy, has_replica_header):
        self.replicas = replicas  # {"r1": ServerProcess, ...}
        self.haproxy = haproxy
        self.has_replica_header = has_replica_header
        # Strict clients: one attempt, so that a retry never hides an
        # UNAVAILABLE.
        self.client = PlannerClient(haproxy.address, timeout_s=CALL_TIMEOUT_S,
                                    max_attempts=1)
        self.direct = {name: PlannerClient(r.address,
                                           timeout_s=CALL_TIMEOUT_S,
                                           max_attempts=1)
                       for name, r in replicas.items()}

    def call(self, method, request, vehicle_id):
        """(response, replica header or None) of a call through HAProxy
        with the client's routing header."""
        response, call = method.with_call(
            request, timeout=CALL_TIMEOUT_S,
            metadata=PlannerClient.metadata(vehicle_id))
        return response, dict(call.initial_metadata()).get(REPLICA_HEADER)

    def homes(self, names=None):
        """{vehicle_id: [replica names whose ListVehicles has it]}, asked
        of each replica directly."""
        homes = {}
        for name in names or sorted(self.direct):
            for v in self.direct[name].list_vehicles():
                homes.setdefault(v.vehicle_id, []).append(name)
        return homes

    def close(self):
        self.client.close()
        for c in self.direct.values():
            c.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    server = _binary("BLINDSPOT_SERVER")
    haproxy = _binary("BLINDSPOT_HAPROXY", shutil.which("haproxy"))
    cfg = os.environ.get("BLINDSPOT_HAPROXY_CFG") or DEFAULT_CFG
    assert os.path.isfile(cfg), cfg
    tmp = tmp_path_factory.mktemp("cluster")
    has_replica_header = server_knows_replica_id(server)
    if not has_replica_header:
        print("\nblindspot-server has no --replica_id yet: replicas are "
              "identified by ListVehicles only, x-blindspot-replica is not "
              "checked")
    replicas = {}
    proxy = None
    c = None
    try:
        for i in (1, 2, 3):
            name = "r%d" % i
            data_dir = tmp / name
            data_dir.mkdir()
            extra = ["--require_routing_header"]
            if has_replica_header:
                extra.append("--replica_id=%s" % name)
            replicas[name] = ServerProcess(server, name, str(data_dir),
                                           str(tmp / (name + ".log")), extra)
        proxy = HAProxyProcess(haproxy, cfg,
                               [replicas[n].address for n in ("r1", "r2",
                                                              "r3")],
                               str(tmp / "haproxy.log"))
        # Routed: every replica passed its gRPC health check, and a call
        # through HAProxy gets an answer.
        proxy.wait_servers({n: ("UP", "L7OK") for n in replicas},
                           "all replicas UP with a passed gRPC check")
        c = Cluster(replicas, proxy, has_replica_header)

        def routed():
            try:
                return c.client.health(timeout_s=2.0) == "SERVING"
            except BlindspotError:
                return False
        _wait(routed, READY_TIMEOUT_S, "a health call through HAProxy")
        yield c
    finally:
        if c is not None:
            c.close()
        if proxy is not None:
            proxy.close()
        for r in replicas.values():
            r.close()


# ---------------------------------------------------------------- calls

def update_request(vehicle_id, stamp_s):
    return planner_pb2.UpdateMapRequest(
        vehicle_id=vehicle_id, stamp_s=stamp_s,
        point_cloud=make_point_cloud(WALL, START))


def plan_request(vehicle_id, stamp_s):
    return planner_pb2.PlanInitialRequest(
        vehicle_id=vehicle_id, state=make_state(START, stamp_s=stamp_s),
        goal_m=types_pb2.Vec3(x=GOAL[0], y=GOAL[1], z=GOAL[2]))


def fly_vehicle(cluster, vehicle_id):
    """CreateVehicle (with PlannerClient), then UpdateMap, PlanInitial and
    GetVehicle through HAProxy; the replica headers of the three calls."""
    created = cluster.client.create_vehicle(vehicle_id)
    assert created.created, vehicle_id
    stub = cluster.client.stub
    seen = []
    update, replica = cluster.call(stub.UpdateMap,
                                   update_request(vehicle_id, 0.0),
                                   vehicle_id)
    assert update.update.map_revision >= 1
    seen.append(replica)
    plan, replica = cluster.call(stub.PlanInitial,
                                 plan_request(vehicle_id, 0.1), vehicle_id)
    assert len(plan.trajectory.segments) > 0, vehicle_id
    assert plan.trajectory.duration_s > 0.0, vehicle_id
    seen.append(replica)
    vehicle, replica = cluster.call(
        stub.GetVehicle, planner_pb2.GetVehicleRequest(vehicle_id=vehicle_id),
        vehicle_id)
    # The state of this vehicle's replica: the map update and the plan
    # both landed where GetVehicle was answered.
    assert vehicle.status.has_trajectory, vehicle_id
    assert vehicle.status.map_revision == update.update.map_revision
    seen.append(replica)
    return seen


def check_homes(cluster, vehicle_ids, seen_by_vehicle, live):
    """Each vehicle exists on exactly one replica of live; with the
    replica header, every call of it was answered by that replica. Returns
    {replica: count}."""
    homes = cluster.homes(live)
    counts = {name: 0 for name in live}
    for vid in vehicle_ids:
        where = homes.get(vid, [])
        assert len(where) == 1, "%s is on replicas %r" % (vid, where)
        counts[where[0]] += 1
        if cluster.has_replica_header:
            seen = seen_by_vehicle[vid]
            assert seen == [where[0]] * len(seen), (
                "%s lives on %s, its calls were answered by %r" %
                (vid, where[0], seen))
    return counts


# ---------------------------------------------------------------- tests

def test_each_vehicle_sticks_to_one_replica(cluster):
    ids = ["fleet-%03d" % i for i in range(VEHICLES)]
    seen = {vid: fly_vehicle(cluster, vid) for vid in ids}
    counts = check_homes(cluster, ids, seen, sorted(cluster.replicas))
    print("\n%d vehicles through HAProxy, per replica: %s (%s)" %
          (len(ids), ", ".join("%s=%d" % kv for kv in sorted(counts.items())),
           "every call's x-blindspot-replica checked"
           if cluster.has_replica_header else "no replica header"))
    assert sum(counts.values()) == VEHICLES
    for name, n in counts.items():
        assert n > 0, "replica %s got no vehicle: %r" % (name, counts)


def test_planning_call_without_header_is_refused(cluster):
    vid = "no-header"
    cluster.client.create_vehicle(vid)
    stub = cluster.client.stub
    # Round robin spreads header-less calls over the replicas: send one per
    # replica and more; every one is refused by whichever replica gets it.
    for i in range(len(cluster.replicas) + 1):
        for request, method in ((plan_request(vid, 0.1 * (i + 1)),
                                 stub.PlanInitial),
                                (update_request(vid, 0.1 * (i + 1)),
                                 stub.UpdateMap)):
            with pytest.raises(grpc.RpcError) as info:
                method(request, timeout=CALL_TIMEOUT_S)
            assert info.value.code() == grpc.StatusCode.FAILED_PRECONDITION, \
                info.value
            assert ROUTING_HEADER in info.value.details()
    # With the header the same call goes through, and nothing before it
    # was half-applied: the first map update is revision 1.
    update, _ = cluster.call(stub.UpdateMap, update_request(vid, 0.0), vid)
    assert update.update.map_revision == 1


def test_cfg_health_check_is_what_the_generator_makes():
    """haproxy.cfg's tcp-check lines are exactly the frames that
    deploy/haproxy/grpc_health_frames.py builds from the RFCs."""
    cfg = os.environ.get("BLINDSPOT_HAPROXY_CFG") or DEFAULT_CFG
    generator = os.path.join(os.path.dirname(cfg), "grpc_health_frames.py")
    spec = importlib.util.spec_from_file_location("grpc_health_frames",
                                                  generator)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with open(cfg) as f:
        lines = [line.strip() for line in f
                 if line.strip().startswith(("tcp-check send",
                                             "tcp-check expect"))]
    assert lines == module.tcp_check_lines("")


def test_health_check_needs_grpc_serving(tmp_path):
    """The check is grpc.health.v1, not TCP: a replica answering
    NOT_SERVING and a listener that accepts but never speaks gRPC are both
    marked DOWN; one answering SERVING is UP."""
    haproxy = _binary("BLINDSPOT_HAPROXY", shutil.which("haproxy"))
    cfg = os.environ.get("BLINDSPOT_HAPROXY_CFG") or DEFAULT_CFG

    def fake_health(serving_status):
        # HealthCheckResponse{status}: field 1, varint.
        reply = bytes([0x08, serving_status])
        handler = grpc.method_handlers_generic_handler(
            "grpc.health.v1.Health",
            {"Check": grpc.unary_unary_rpc_method_handler(
                lambda request, context: reply)})
        s = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
        s.add_generic_rpc_handlers((handler,))
        port = s.add_insecure_port("127.0.0.1:0")
        s.start()
        return s, "127.0.0.1:%d" % port

    serving, serving_address = fake_health(1)
    not_serving, not_serving_address = fake_health(2)
    silent = _listening_socket()  # the kernel accepts; nobody answers
    proxy = None
    try:
        proxy = HAProxyProcess(
            haproxy, cfg,
            [serving_address, not_serving_address,
             "127.0.0.1:%d" % silent.getsockname()[1]],
            str(tmp_path / "haproxy.log"))
        servers = proxy.wait_servers(
            {"r1": ("UP", "L7OK"), "r2": ("DOWN", ""), "r3": ("DOWN", "")},
            "SERVING up, NOT_SERVING and silent down")
        print("\nhealth checks: %r" % servers)
        # Not a refused connection: the NOT_SERVING replica answered and
        # the silent one accepted (layer 4 passed, layer 7 failed).
        assert not servers["r2"][1].startswith("L4"), servers
        assert not servers["r3"][1].startswith("L4"), servers
    finally:
        if proxy is not None:
            proxy.close()
        silent.close()
        serving.stop(grace=None)
        not_serving.stop(grace=None)


# Keep last: kills a replica of the module's cluster.
def test_killed_replica_is_marked_down_and_new_vehicles_work(cluster):
    before = cluster.homes()
    victim = "r2"
    survivors = sorted(n for n in cluster.replicas if n != victim)
    lost = sorted(v for v, where in before.items() if victim in where)
    kept = sorted(v for v, where in before.items() if victim not in where)
    assert lost and kept, before

    cluster.replicas[victim].kill()
    cluster.haproxy.wait_servers(
        {victim: ("DOWN", ""), survivors[0]: ("UP", "L7OK"),
         survivors[1]: ("UP", "L7OK")},
        "%s marked DOWN by its health check" % victim)

    stub = cluster.client.stub
    # Vehicles of the live replicas do not move (consistent hashing).
    for vid in kept:
        vehicle, replica = cluster.call(
            stub.GetVehicle, planner_pb2.GetVehicleRequest(vehicle_id=vid),
            vid)
        assert vehicle.status.has_trajectory, vid
        if cluster.has_replica_header:
            assert [replica] == before[vid], (vid, replica, before[vid])

    # Vehicles of the dead replica now reach a live one, which does not
    # hold them: NOT_FOUND today, never UNAVAILABLE. Once durability lands
    # (an UpdateMap log in a shared data dir), the new replica may load
    # them and answer OK: both are accepted here.
    found = 0
    for vid in lost:
        try:
            cluster.client.get_vehicle(vid)
            found += 1
        except BlindspotError as e:
            assert e.code == grpc.StatusCode.NOT_FOUND, (vid, e)

    # New vehicles are created on, and flown by, the live replicas only.
    new_ids = ["after-%03d" % i for i in range(VEHICLES // 2)]
    seen = {vid: fly_vehicle(cluster, vid) for vid in new_ids}
    counts = check_homes(cluster, new_ids, seen, survivors)
    print("\n%s killed: %d of its %d vehicles still found; %d new vehicles, "
          "per live replica: %s" %
          (victim, found, len(lost), len(new_ids),
           ", ".join("%s=%d" % kv for kv in sorted(counts.items()))))
    assert sum(counts.values()) == len(new_ids)
