"""PlannerClient without a server: the routing header, the timeout, retries
of idempotent calls only, BlindspotError, the message builders."""

import math
import struct
import time

import grpc
import pytest

from blindspot.v1 import planner_pb2, types_pb2
from blindspot_client import (ROUTING_HEADER, BlindspotError, PlannerClient,
                              make_depth_image, make_point_cloud, make_state)


class FakeRpcError(grpc.RpcError, grpc.Call):
    def __init__(self, code, details):
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details

    # grpc.Call / grpc.RpcContext abstract methods, unused here.
    def initial_metadata(self):
        return None

    def trailing_metadata(self):
        return None

    def is_active(self):
        return False

    def time_remaining(self):
        return None

    def cancel(self):
        return False

    def add_callback(self, callback):
        return False


class FakeMethod:
    """Fails with the given codes first, then returns `response`."""

    def __init__(self, failures, response):
        self.failures = list(failures)
        self.response = response
        self.calls = []

    def __call__(self, request, timeout=None, metadata=None):
        self.calls.append((request, timeout, metadata, time.monotonic()))
        if self.failures:
            code = self.failures.pop(0)
            raise FakeRpcError(code, "fake %s" % code.name)
        return self.response


@pytest.fixture
def client():
    # Nothing listens on port 1; no call reaches the channel in these tests.
    c = PlannerClient("127.0.0.1:1", timeout_s=2.5, max_attempts=4,
                      initial_backoff_s=0.02)
    yield c
    c.close()


def test_idempotent_call_retried_on_unavailable_with_backoff(client):
    response = planner_pb2.CreateVehicleResponse(created=True)
    fake = FakeMethod([grpc.StatusCode.UNAVAILABLE] * 2, response)
    client.stub.CreateVehicle = fake
    r = client.create_vehicle("uav-1")
    assert r.created is True
    assert len(fake.calls) == 3
    for request, timeout, metadata, _ in fake.calls:
        assert request.vehicle_id == "uav-1"
        assert timeout == 2.5
        assert metadata == ((ROUTING_HEADER, "uav-1"),)
    # Backoff 0.02 then 0.04 s between the attempts.
    gaps = [b[3] - a[3] for a, b in zip(fake.calls, fake.calls[1:])]
    assert gaps[0] >= 0.02 * 0.9
    assert gaps[1] >= 0.04 * 0.9


def test_retries_give_up_after_max_attempts(client):
    fake = FakeMethod([grpc.StatusCode.UNAVAILABLE] * 10, None)
    client.stub.GetVehicle = fake
    with pytest.raises(BlindspotError) as info:
        client.get_vehicle("uav-1")
    assert info.value.code == grpc.StatusCode.UNAVAILABLE
    assert info.value.message == "fake UNAVAILABLE"
    assert len(fake.calls) == 4


def test_other_codes_not_retried(client):
    fake = FakeMethod([grpc.StatusCode.NOT_FOUND], None)
    client.stub.DeleteVehicle = fake
    with pytest.raises(BlindspotError) as info:
        client.delete_vehicle("ghost")
    assert info.value.code == grpc.StatusCode.NOT_FOUND
    assert str(info.value) == "NOT_FOUND: fake NOT_FOUND"
    assert len(fake.calls) == 1


def test_planning_calls_never_retried(client):
    fake = FakeMethod([grpc.StatusCode.UNAVAILABLE],
                      planner_pb2.PlanInitialResponse())
    client.stub.PlanInitial = fake
    with pytest.raises(BlindspotError) as info:
        client.plan("uav-2", (0, 0, 1), (5, 0, 1), stamp_s=3.0,
                    sample_interval_s=0.1, timeout_s=0.7)
    assert info.value.code == grpc.StatusCode.UNAVAILABLE
    assert len(fake.calls) == 1
    request, timeout, metadata, _ = fake.calls[0]
    assert timeout == 0.7
    assert metadata == ((ROUTING_HEADER, "uav-2"),)
    assert request.state.stamp_s == 3.0
    assert request.state.position_m.x == 0 and request.state.position_m.z == 1
    assert request.goal_m.x == 5.0
    assert request.sample_interval_s == pytest.approx(0.1)

    step = FakeMethod([grpc.StatusCode.UNAVAILABLE], None)
    client.stub.Step = step
    with pytest.raises(BlindspotError):
        client.step("uav-2", (0, 0, 1), stamp_s=3.1)
    assert len(step.calls) == 1


def test_list_vehicles_has_no_routing_header(client):
    fake = FakeMethod([], planner_pb2.ListVehiclesResponse(
        vehicles=[types_pb2.Vehicle(vehicle_id="a"),
                  types_pb2.Vehicle(vehicle_id="b")]))
    client.stub.ListVehicles = fake
    assert [v.vehicle_id for v in client.list_vehicles()] == ["a", "b"]
    assert fake.calls[0][2] is None


def test_unreachable_server_is_unavailable():
    with PlannerClient("127.0.0.1:1", timeout_s=1.0, max_attempts=2,
                       initial_backoff_s=0.01) as c:
        t0 = time.monotonic()
        with pytest.raises(BlindspotError) as info:
            c.list_vehicles()
        assert info.value.code in (grpc.StatusCode.UNAVAILABLE,
                                   grpc.StatusCode.DEADLINE_EXCEEDED)
        assert time.monotonic() - t0 < 10.0


def test_point_cloud_forms():
    triples = [(1, 2, 3), (4.5, 5, 6)]
    flat = [1, 2, 3, 4.5, 5, 6]
    for points in (triples, flat, tuple(flat)):
        cloud = make_point_cloud(points, (0.5, 0, 1))
        assert list(cloud.points_xyz_m) == [1, 2, 3, 4.5, 5, 6]
        assert cloud.sensor_origin_m.x == 0.5
    # NaN passes through (the server rejects it).
    cloud = make_point_cloud([(0, 0, math.nan)], (0, 0, 0))
    assert math.isnan(cloud.points_xyz_m[2])
    with pytest.raises(ValueError):
        make_point_cloud([(1, 2)], (0, 0, 0))


def test_depth_image_packing():
    img = make_depth_image([1000, 2000, 0, 65535], 2, 2, 1.0, 1.0, 0.5, 0.5,
                           (1, 2, 3), (0.5, 0.5, -0.5, 0.5))
    assert img.encoding == types_pb2.DEPTH_ENCODING_UINT16_MM
    assert img.data == struct.pack("<4H", 1000, 2000, 0, 65535)
    assert img.intrinsics.width == 2 and img.intrinsics.cx == 0.5
    assert img.camera_pose.orientation.w == 0.5
    assert img.camera_pose.orientation.z == 0.5
    raw = bytes(range(8))
    assert make_depth_image(raw, 2, 2, 1, 1, 0.5, 0.5, (0, 0, 0)).data == raw
    img = make_depth_image([1.5, 0.0], 2, 1, 1, 1, 0.5, 0.5, (0, 0, 0),
                           encoding="float32_m")
    assert img.encoding == types_pb2.DEPTH_ENCODING_FLOAT32_M
    assert img.data == struct.pack("<2f", 1.5, 0.0)


def test_state_forms():
    s = make_state((1, 2, 3), velocity=(0.5, 0, 0), stamp_s=4.0, yaw_rad=0.3)
    assert s.position_m.y == 2 and s.velocity_mps.x == 0.5
    assert s.stamp_s == 4.0 and s.HasField("yaw_rad")
    assert not make_state((0, 0, 0)).HasField("yaw_rad")
    with pytest.raises(ValueError):
        make_state((1, 2))
