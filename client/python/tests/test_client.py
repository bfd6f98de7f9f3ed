"""PlannerClient against the real server process.

BLINDSPOT_SERVER names the blindspot-server binary (ctest sets it); the
server is started on 127.0.0.1:0 with a temporary --data_dir, its port read
from the "blindspot-server listening on HOST:PORT" line, and it is stopped
with SIGTERM by the last test (exit code 0 expected) or by the fixture.
Without BLINDSPOT_SERVER these tests are skipped.
"""

import importlib.util
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import grpc
import pytest

from blindspot.v1 import planner_pb2, types_pb2
from blindspot_client import (ROUTING_HEADER, BlindspotError, PlannerClient,
                              sample_trajectory)

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLE = os.path.join(os.path.dirname(HERE), "examples", "plan_corridor.py")
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 20.0
LISTENING = re.compile(r"blindspot-server listening on (\S+):(\d+)")
BT_HEADER = b"# Octomap OcTree binary file"


def _load_example():
    spec = importlib.util.spec_from_file_location("plan_corridor", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class ServerProcess:
    def __init__(self, binary, data_dir, log_path):
        self.log = open(log_path, "w")
        self.proc = subprocess.Popen(
            [binary, "--listen=127.0.0.1:0", "--data_dir=%s" % data_dir],
            stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL,
            text=True, bufsize=1)
        self.lines = queue.Queue()
        self.stdout = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.address = self._wait_listening()

    def _read(self):
        for line in self.proc.stdout:
            self.stdout.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def _wait_listening(self):
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.kill()
                pytest.fail("no 'listening on' line within %.0f s; stdout: %r"
                            % (READY_TIMEOUT_S, "".join(self.stdout)))
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                code = self.proc.wait(timeout=STOP_TIMEOUT_S)
                pytest.fail("server exited with %s before listening; see %s"
                            % (code, self.log.name))
            m = LISTENING.search(line)
            if m:
                assert m.group(1) == "127.0.0.1"
                assert int(m.group(2)) > 0
                return "%s:%s" % (m.group(1), m.group(2))

    def terminate(self):
        """SIGTERM; the exit code, or None if it did not stop in time."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            return None

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=STOP_TIMEOUT_S)

    def close(self):
        if self.proc.poll() is None and self.terminate() is None:
            self.kill()
        self._reader.join(timeout=5)
        self.log.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    binary = os.environ.get("BLINDSPOT_SERVER")
    if not binary:
        pytest.skip("BLINDSPOT_SERVER is not set (ctest sets it)")
    assert os.access(binary, os.X_OK), binary
    tmp = tmp_path_factory.mktemp("server")
    data_dir = tmp / "data"
    data_dir.mkdir()
    s = ServerProcess(binary, str(data_dir), str(tmp / "server.log"))
    yield s
    s.close()


@pytest.fixture(scope="module")
def client(server):
    c = PlannerClient(server.address, timeout_s=20.0)
    c.wait_for_ready(timeout_s=10.0)
    yield c
    c.close()


@pytest.fixture(scope="module")
def corridor():
    return _load_example().corridor_cloud()


START = (0.5, 0.0, 1.0)
GOAL = (5.5, 0.0, 1.0)


def assert_close(actual_vec3, expected, tol):
    a = (actual_vec3.x, actual_vec3.y, actual_vec3.z)
    for x, y in zip(a, expected):
        assert abs(x - y) <= tol, (a, expected)


# --------------------------------------------------------------- tests

def test_health_serving(client):
    assert client.health() == "SERVING"


def test_health_without_generated_health_stubs(server, monkeypatch):
    # The fallback used when grpc-proto's health.proto was not available at
    # build time: the request and response are encoded by hand.
    import blindspot_client.client as client_module
    monkeypatch.setattr(client_module, "_health_pb2", None)
    with PlannerClient(server.address, timeout_s=10.0) as c:
        assert c.health() == "SERVING"
        with pytest.raises(BlindspotError) as info:
            c.health("no.such.Service")
        assert info.value.code == grpc.StatusCode.NOT_FOUND


def test_create_is_idempotent(client):
    first = client.create_vehicle("py-create")
    assert first.created is True
    assert first.vehicle.vehicle_id == "py-create"
    # Effective config, every field set: the paper's resolution.
    assert first.vehicle.config.map.resolution_m == pytest.approx(0.1)
    second = client.create_vehicle("py-create")
    assert second.created is False
    assert second.vehicle.config == first.vehicle.config
    ids = [v.vehicle_id for v in client.list_vehicles()]
    assert "py-create" in ids
    assert client.get_vehicle("py-create").vehicle_id == "py-create"


def test_cloud_update_stats(client, corridor):
    client.create_vehicle("py-cloud")
    r = client.update_map_cloud("py-cloud", corridor, sensor_origin=START,
                                stamp_s=1.0)
    assert r.update.stats.points_in == len(corridor)
    assert r.update.stats.occupied_updates > 0
    assert r.update.stats.free_updates > 0
    assert r.update.map_revision > 0
    assert client.get_vehicle("py-cloud").status.map_revision == \
        r.update.map_revision


def test_depth_update_stats(client):
    client.create_vehicle("py-depth")
    width, height = 16, 12
    # A wall 2 m ahead along +x: optical z = world x, x right = -y, y down = -z
    # (w, x, y, z) = (0.5, -0.5, 0.5, -0.5).
    r = client.update_map_depth(
        "py-depth", [2000] * (width * height), width, height,
        fx=8.0, fy=8.0, cx=7.5, cy=5.5, camera_position=START,
        camera_orientation=(0.5, -0.5, 0.5, -0.5), stamp_s=0.5)
    assert r.update.stats.points_in == width * height
    assert r.update.stats.no_return == 0
    assert r.update.stats.occupied_updates > 0


def test_plan_matches_sampler_and_starts_at_start(client, corridor):
    vid = "py-plan"
    client.create_vehicle(vid)
    client.update_map_cloud(vid, corridor, sensor_origin=START, stamp_s=2.0)
    r = client.plan(vid, START, GOAL, stamp_s=2.0, sample_interval_s=0.05)
    traj = r.trajectory
    assert traj.start_stamp_s == 2.0
    assert traj.duration_s > 0
    assert len(traj.segments) >= 1
    assert traj.segments[0].start_s == 0.0
    assert len(traj.samples) >= 2
    assert traj.samples[0].t_s == 0.0
    assert traj.samples[-1].t_s == pytest.approx(traj.duration_s, abs=1e-12)
    for a, b in zip(traj.samples, traj.samples[1:]):
        assert b.t_s > a.t_s
        assert b.t_s - a.t_s <= 0.05 + 1e-9

    for sample in traj.samples:
        mine = sample_trajectory(traj, sample.t_s)
        assert_close(sample.position_m, mine.position, 1e-9)
        assert_close(sample.velocity_mps, mine.velocity, 1e-9)
        assert_close(sample.acceleration_mps2, mine.acceleration, 1e-9)

    # It starts at the start state (at rest) ...
    s0 = sample_trajectory(traj, 0.0)
    assert max(abs(a - b) for a, b in zip(s0.position, START)) < 1e-6
    assert max(abs(v) for v in s0.velocity) < 1e-6
    assert max(abs(v) for v in s0.acceleration) < 1e-6
    # ... and moves toward the goal.
    end = sample_trajectory(traj, traj.duration_s).position
    assert math.dist(end, GOAL) < math.dist(START, GOAL)

    status = client.get_vehicle(vid).status
    assert status.has_trajectory
    assert status.trajectory_id == traj.trajectory_id


def test_switched_trajectory_matches_sampler(client, corridor):
    """An obstacle on the path ahead after candidates were created: the
    switch yields B-spline + polynomial (candidate) + B-spline (connector)
    segments, which the sampler evaluates as the server does."""
    vid = "py-switch"
    # Candidates beyond the limits are dropped at generation; from near rest
    # the default 4 m/s^2 leaves none that avoids the block, twice that does.
    client.create_vehicle(vid, {"limits": {"maxAccelMps2": 8.0}})
    client.update_map_cloud(vid, corridor, sensor_origin=START, stamp_s=0.0)
    initial = client.plan(vid, START, GOAL, stamp_s=0.0,
                          sample_interval_s=0.0).trajectory
    cl = client.classify(vid, START, stamp_s=0.0)
    assert cl.candidates_created
    assert len(cl.candidates.candidates) > 0
    # A small block on the path 0.9-1.15 s ahead (beyond t_e).
    block = []
    for k in range(6):
        x, y, z = sample_trajectory(initial, 0.9 + 0.05 * k).position
        for dy in (-0.1, 0.0, 0.1):
            for dz in (-0.1, 0.0, 0.1):
                block.append((x, y + dy, z + dz))
    up = client.update_map_cloud(vid, block, sensor_origin=START,
                                 stamp_s=0.05)
    assert up.update.HasField("active_collision_stamp_s")
    s = sample_trajectory(initial, 0.1)
    r = client.best_candidate(vid, (s.position, s.velocity, s.acceleration),
                              stamp_s=0.1, sample_interval_s=0.05)
    assert r.decision.kind == types_pb2.SWITCH_KIND_SWITCH
    traj = r.trajectory
    kinds = [seg.WhichOneof("kind") for seg in traj.segments]
    assert "polynomial" in kinds and "bspline" in kinds
    assert len(traj.samples) >= 2
    for sample in traj.samples:
        mine = sample_trajectory(traj, sample.t_s)
        assert_close(sample.position_m, mine.position, 1e-9)
        assert_close(sample.velocity_mps, mine.velocity, 1e-9)
        assert_close(sample.acceleration_mps2, mine.acceleration, 1e-9)
    # Continuous at the joins (the server checks them at 1e-6).
    for seg in traj.segments[1:]:
        before = sample_trajectory(traj, seg.start_s - 1e-9)
        after = sample_trajectory(traj, seg.start_s)
        for a, b in ((before.position, after.position),
                     (before.velocity, after.velocity)):
            assert max(abs(x - y) for x, y in zip(a, b)) < 1e-5


def test_classify_returns_a_class(client, corridor):
    vid = "py-classify"
    client.create_vehicle(vid)
    client.update_map_cloud(vid, corridor, sensor_origin=START, stamp_s=0.0)
    client.plan(vid, START, GOAL, stamp_s=0.0, sample_interval_s=0.0)
    r = client.classify(vid, START, stamp_s=0.0)
    assert r.occlusion.occlusion_class in (
        types_pb2.OCCLUSION_CLASS_FREE, types_pb2.OCCLUSION_CLASS_PARTIAL,
        types_pb2.OCCLUSION_CLASS_FULL)
    assert r.occlusion.reason != types_pb2.DETECTION_REASON_UNSPECIFIED
    assert r.trajectory_start_stamp_s == 0.0


def test_step_flies_the_active_trajectory(client, corridor):
    vid = "py-step"
    client.create_vehicle(vid)
    client.update_map_cloud(vid, corridor, sensor_origin=START, stamp_s=0.0)
    plan = client.plan(vid, START, GOAL, stamp_s=0.0, sample_interval_s=0.0)
    s = sample_trajectory(plan.trajectory, 0.1)
    r = client.step(vid, (s.position, s.velocity, s.acceleration),
                    stamp_s=0.1, sample_interval_s=0.1)
    assert len(r.trajectory.segments) >= 1
    assert r.counters.plans >= 1


def test_export_and_import_map(client, corridor):
    vid = "py-map"
    client.create_vehicle(vid)
    up = client.update_map_cloud(vid, corridor, sensor_origin=START,
                                 stamp_s=0.0)
    data = client.export_map(vid, chunk_bytes=512)
    assert isinstance(data, bytes)
    assert data.startswith(BT_HEADER)
    assert client.export_map(vid) == data  # the 1 MiB default
    # The raw stream: chunks of at most 512 bytes adding up to total_bytes.
    chunks = list(client.stub.ExportMap(
        planner_pb2.ExportMapRequest(vehicle_id=vid, chunk_bytes=512),
        timeout=10.0, metadata=client.metadata(vid)))
    assert len(chunks) == (len(data) + 511) // 512
    assert len(chunks) >= 2
    assert all(len(c.data) <= 512 for c in chunks)
    assert all(c.total_bytes == len(data) for c in chunks)
    assert b"".join(c.data for c in chunks) == data

    client.create_vehicle("py-map-copy")
    r = client.import_map("py-map-copy", data, chunk_bytes=10000)
    assert r.bytes_received == len(data)
    assert r.occupied_cells > 0
    assert r.map_revision > 0
    assert up.update.map_revision > 0


def test_unknown_vehicle_is_not_found(client):
    for call in (lambda: client.get_vehicle("py-nobody"),
                 lambda: client.plan("py-nobody", START, GOAL, stamp_s=0.0),
                 lambda: client.export_map("py-nobody"),
                 lambda: client.delete_vehicle("py-nobody")):
        with pytest.raises(BlindspotError) as info:
            call()
        assert info.value.code == grpc.StatusCode.NOT_FOUND


def test_nan_in_cloud_is_invalid_argument_and_changes_nothing(client):
    vid = "py-nan"
    client.create_vehicle(vid)
    before = client.get_vehicle(vid).status.map_revision
    points = [(2.0, 0.0, 1.0), (2.0, 0.5, float("nan")), (2.0, -0.5, 1.0)]
    with pytest.raises(BlindspotError) as info:
        client.update_map_cloud(vid, points, sensor_origin=START, stamp_s=0.0)
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert "points_xyz_m" in info.value.message
    assert client.get_vehicle(vid).status.map_revision == before


def test_mismatching_routing_header_is_failed_precondition(client):
    client.create_vehicle("py-route")
    request = planner_pb2.GetVehicleRequest(vehicle_id="py-route")
    with pytest.raises(grpc.RpcError) as info:
        client.stub.GetVehicle(request, timeout=10.0,
                               metadata=((ROUTING_HEADER, "py-other"),))
    assert info.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    # The matching header and no header at all are both accepted.
    assert client.stub.GetVehicle(
        request, timeout=10.0,
        metadata=((ROUTING_HEADER, "py-route"),)).vehicle_id == "py-route"
    assert client.stub.GetVehicle(request, timeout=10.0).vehicle_id == \
        "py-route"


def test_delete_vehicle(client):
    client.create_vehicle("py-delete")
    client.delete_vehicle("py-delete")
    assert "py-delete" not in [v.vehicle_id for v in client.list_vehicles()]
    with pytest.raises(BlindspotError) as info:
        client.get_vehicle("py-delete")
    assert info.value.code == grpc.StatusCode.NOT_FOUND


def test_example_script_runs(server):
    result = subprocess.run(
        [sys.executable, EXAMPLE, "--target=%s" % server.address,
         "--vehicle=py-example"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        timeout=60)
    assert result.returncode == 0, result.stderr
    assert "trajectory" in result.stdout
    assert "occlusion at the start: OCCLUSION_CLASS_" in result.stdout


# Keep last: stops the module's server.
def test_sigterm_stops_cleanly(server, client):
    assert client.health() == "SERVING"
    t0 = time.monotonic()
    code = server.terminate()
    assert code == 0, "exit code %r after SIGTERM" % code
    assert time.monotonic() - t0 < STOP_TIMEOUT_S
