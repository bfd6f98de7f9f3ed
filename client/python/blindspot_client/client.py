"""PlannerClient: a small Python client of blindspot.v1.PlannerService.

Wraps the generated stub (blindspot/v1/planner_pb2_grpc.py, built by the
`blindspot_python_stubs` target into <build>/python) with:
  - the routing header ("x-blindspot-vehicle", vehicle_id) on every call
    that names a vehicle (planner.proto, "Routing");
  - a timeout on every call (timeout_s, or the per-call timeout_s=);
  - retries of the idempotent calls (CreateVehicle, GetVehicle,
    ListVehicles, DeleteVehicle, UpdateVehicleConfig, ExportMap and the
    health check) on UNAVAILABLE, with exponential backoff. Planning calls
    change the vehicle's state and are never retried;
  - BlindspotError(code, message) for every failed call, code a
    grpc.StatusCode.

Usage (PYTHONPATH=<build>/python:<source>/client/python, /usr/bin/python3):

    from blindspot_client import PlannerClient
    with PlannerClient("127.0.0.1:50051") as client:
        client.create_vehicle("uav1")
        client.update_map_cloud("uav1", [(3.0, 0.0, 1.0)], (0, 0, 1), 0.0)
        r = client.plan("uav1", (0, 0, 1), (6, 0, 1), stamp_s=0.0)
        sample = sample_trajectory(r.trajectory, 0.5)

Thread safety: one PlannerClient (one channel) may be used from several
threads.
"""

import struct
import time

import grpc

try:
    from blindspot.v1 import planner_pb2, planner_pb2_grpc, types_pb2
except ImportError as e:  # pragma: no cover - environment problem
    raise ImportError(
        "blindspot_client needs the generated stubs: build the "
        "`blindspot_python_stubs` target and put <build>/python on "
        "PYTHONPATH (%s)" % e) from e

try:
    from _health import health_pb2 as _health_pb2
except ImportError:  # grpc-proto's health.proto was not available
    _health_pb2 = None

__all__ = [
    "PlannerClient",
    "BlindspotError",
    "make_state",
    "make_point_cloud",
    "make_depth_image",
    "ROUTING_HEADER",
]

ROUTING_HEADER = "x-blindspot-vehicle"

_HEALTH_CHECK = "/grpc.health.v1.Health/Check"
# grpc.health.v1.HealthCheckResponse.ServingStatus
_SERVING_STATUS = {0: "UNKNOWN", 1: "SERVING", 2: "NOT_SERVING",
                   3: "SERVICE_UNKNOWN"}

_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


class BlindspotError(Exception):
    """A failed call: code is a grpc.StatusCode, message the server's text."""

    def __init__(self, code, message):
        super().__init__("%s: %s" % (code.name, message))
        self.code = code
        self.message = message

    @classmethod
    def from_rpc_error(cls, error):
        code = error.code() if hasattr(error, "code") else None
        details = error.details() if hasattr(error, "details") else str(error)
        return cls(code or grpc.StatusCode.UNKNOWN, details or "")


# ------------------------------------------------------------- builders

def _vec3(v, field="vector"):
    if isinstance(v, types_pb2.Vec3):
        return types_pb2.Vec3(x=v.x, y=v.y, z=v.z)
    try:
        x, y, z = v
    except (TypeError, ValueError):
        raise ValueError("%s must be (x, y, z), got %r" % (field, v)) from None
    return types_pb2.Vec3(x=float(x), y=float(y), z=float(z))


def _is_number(x):
    try:
        float(x)
    except (TypeError, ValueError):
        return False
    return not isinstance(x, (str, bytes))


def make_state(position, velocity=(0.0, 0.0, 0.0),
               acceleration=(0.0, 0.0, 0.0), stamp_s=0.0, yaw_rad=None):
    """A v1.VehicleState from (x, y, z) triples."""
    state = types_pb2.VehicleState(
        position_m=_vec3(position, "position"),
        velocity_mps=_vec3(velocity, "velocity"),
        acceleration_mps2=_vec3(acceleration, "acceleration"),
        stamp_s=float(stamp_s))
    if yaw_rad is not None:
        state.yaw_rad = float(yaw_rad)
    return state


def _to_state(state, stamp_s):
    """A VehicleState from a VehicleState (copied), a position triple or a
    (position, velocity[, acceleration]) tuple; stamp_s, when not None,
    replaces the stamp."""
    if isinstance(state, types_pb2.VehicleState):
        out = types_pb2.VehicleState()
        out.CopyFrom(state)
    elif isinstance(state, dict):
        out = make_state(**state)
    else:
        items = list(state)
        if len(items) == 3 and all(_is_number(c) for c in items):
            out = make_state(items)
        elif 1 <= len(items) <= 3:
            out = make_state(*items)
        else:
            raise ValueError("state must be a VehicleState, (x, y, z) or "
                             "(position, velocity[, acceleration])")
    if stamp_s is not None:
        out.stamp_s = float(stamp_s)
    return out


def _flatten_points(points):
    """A flat list of floats from (x, y, z) triples, a flat sequence or a
    numpy array of either shape (numpy is not required)."""
    if hasattr(points, "ravel") and hasattr(points, "tolist"):  # numpy
        return [float(v) for v in points.ravel().tolist()]
    items = list(points)
    if not items:
        return []
    if _is_number(items[0]):
        return [float(v) for v in items]
    flat = []
    for i, p in enumerate(items):
        p = list(p)
        if len(p) != 3:
            raise ValueError("points[%d] has %d coordinates, expected 3" %
                             (i, len(p)))
        flat.extend((float(p[0]), float(p[1]), float(p[2])))
    return flat


def make_point_cloud(points, sensor_origin):
    """A v1.PointCloud (world frame) from points and the sensor's origin.

    Values are sent as given (a NaN reaches the server, which rejects it
    with INVALID_ARGUMENT naming the index)."""
    cloud = types_pb2.PointCloud(sensor_origin_m=_vec3(sensor_origin,
                                                        "sensor_origin"))
    cloud.points_xyz_m.extend(_flatten_points(points))
    return cloud


_ENCODINGS = {
    "uint16_mm": types_pb2.DEPTH_ENCODING_UINT16_MM,
    "float32_m": types_pb2.DEPTH_ENCODING_FLOAT32_M,
}


def make_depth_image(data, width, height, fx, fy, cx, cy, camera_position,
                     camera_orientation=(1.0, 0.0, 0.0, 0.0),
                     encoding="uint16_mm"):
    """A v1.DepthImage. data: the raw little-endian bytes (row-major,
    width * height pixels), or a sequence of pixel values (ints in mm for
    "uint16_mm", floats in metres for "float32_m") packed here.
    camera_orientation: (w, x, y, z) of the optical frame (z forward, x
    right, y down) in the world frame."""
    if isinstance(encoding, str):
        if encoding not in _ENCODINGS:
            raise ValueError("encoding must be one of %s" % sorted(_ENCODINGS))
        enc = _ENCODINGS[encoding]
    else:
        enc = int(encoding)
    if isinstance(data, (bytes, bytearray, memoryview)):
        raw = bytes(data)
    else:
        values = list(data.ravel().tolist() if hasattr(data, "ravel")
                      else data)
        if enc == types_pb2.DEPTH_ENCODING_UINT16_MM:
            raw = struct.pack("<%dH" % len(values), *[int(v) for v in values])
        else:
            raw = struct.pack("<%df" % len(values),
                              *[float(v) for v in values])
    w, x, y, z = camera_orientation
    return types_pb2.DepthImage(
        intrinsics=types_pb2.PinholeIntrinsics(
            width=int(width), height=int(height), fx=float(fx), fy=float(fy),
            cx=float(cx), cy=float(cy)),
        encoding=enc,
        data=raw,
        camera_pose=types_pb2.Pose(
            position_m=_vec3(camera_position, "camera_position"),
            orientation=types_pb2.Quaternion(w=float(w), x=float(x),
                                             y=float(y), z=float(z))))


def _to_config(config):
    if config is None:
        return None
    if isinstance(config, types_pb2.VehicleConfig):
        return config
    if isinstance(config, dict):  # protobuf JSON names or field names
        from google.protobuf import json_format
        return json_format.ParseDict(config, types_pb2.VehicleConfig())
    raise TypeError("config must be a v1.VehicleConfig or a dict")


def _encode_health_request(service):
    # HealthCheckRequest { string service = 1; }
    data = service.encode("utf-8")
    if not data:
        return b""
    length = len(data)
    varint = bytearray()
    while True:
        b = length & 0x7F
        length >>= 7
        if length:
            varint.append(b | 0x80)
        else:
            varint.append(b)
            break
    return b"\x0a" + bytes(varint) + data


def _decode_health_status(data):
    # HealthCheckResponse { ServingStatus status = 1; } (a small varint)
    if len(data) >= 2 and data[0] == 0x08:
        return data[1] & 0x7F
    return 0


# --------------------------------------------------------------- client

class PlannerClient:
    """Typed calls of blindspot.v1.PlannerService on one channel."""

    def __init__(self, target="127.0.0.1:50051", timeout_s=10.0,
                 max_attempts=4, initial_backoff_s=0.05,
                 max_message_bytes=16 << 20, channel=None,
                 root_certificates=None, private_key=None,
                 certificate_chain=None, server_name_override=None):
        """target: host:port. timeout_s: deadline of each call (each
        attempt) unless the call passes its own. max_attempts and
        initial_backoff_s: retries of idempotent calls on UNAVAILABLE (the
        backoff doubles after each attempt). channel: an existing
        grpc.Channel to use instead of an insecure one to target.

        TLS (as grpc.ssl_channel_credentials, PEM bytes, not file names):
        root_certificates verify the server (None: gRPC's default roots);
        private_key and certificate_chain, both or neither, are the client
        certificate a server with mutual TLS asks for. Any of the three
        makes the channel TLS; server_name_override is the name the
        server's certificate must carry instead of the host of target."""
        self.target = target
        self.timeout_s = float(timeout_s)
        self.max_attempts = max(1, int(max_attempts))
        self.initial_backoff_s = float(initial_backoff_s)
        self._owns_channel = channel is None
        tls = (root_certificates, private_key, certificate_chain)
        if channel is not None and (any(x is not None for x in tls) or
                                    server_name_override is not None):
            raise ValueError("channel and TLS arguments exclude each other")
        if (private_key is None) != (certificate_chain is None):
            raise ValueError("private_key and certificate_chain go together")
        if server_name_override is not None and all(x is None for x in tls):
            raise ValueError("server_name_override needs TLS arguments")
        if channel is None:
            options = [
                ("grpc.max_send_message_length", int(max_message_bytes)),
                ("grpc.max_receive_message_length", int(max_message_bytes)),
            ]
            host = target.rsplit(":", 1)[0] if ":" in target else target
            if host in _LOOPBACK_HOSTS:
                # A proxy from the environment must not see loopback calls.
                options.append(("grpc.enable_http_proxy", 0))
            if any(x is not None for x in tls):
                if server_name_override is not None:
                    options.append(("grpc.ssl_target_name_override",
                                    server_name_override))
                credentials = grpc.ssl_channel_credentials(
                    root_certificates=root_certificates,
                    private_key=private_key,
                    certificate_chain=certificate_chain)
                channel = grpc.secure_channel(target, credentials,
                                              options=options)
            else:
                channel = grpc.insecure_channel(target, options=options)
        self.channel = channel
        self.stub = planner_pb2_grpc.PlannerServiceStub(channel)
        if _health_pb2 is not None:
            self._health = channel.unary_unary(
                _HEALTH_CHECK,
                request_serializer=_health_pb2.HealthCheckRequest.
                SerializeToString,
                response_deserializer=_health_pb2.HealthCheckResponse.
                FromString)
        else:
            self._health = channel.unary_unary(_HEALTH_CHECK)

    # ---- plumbing

    def close(self):
        if self._owns_channel:
            self.channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def wait_for_ready(self, timeout_s=None):
        """Blocks until the channel connects; BlindspotError(UNAVAILABLE)
        after timeout_s."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        try:
            grpc.channel_ready_future(self.channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise BlindspotError(
                grpc.StatusCode.UNAVAILABLE,
                "no connection to %s within %.1f s" % (self.target, timeout)
            ) from None

    @staticmethod
    def metadata(vehicle_id):
        """The routing header of a call on vehicle_id."""
        return ((ROUTING_HEADER, vehicle_id),)

    def _timeout(self, timeout_s):
        return self.timeout_s if timeout_s is None else float(timeout_s)

    def _call(self, method, request, vehicle_id=None, timeout_s=None,
              retry=False):
        metadata = self.metadata(vehicle_id) if vehicle_id is not None else None
        attempts = self.max_attempts if retry else 1
        backoff = self.initial_backoff_s
        for attempt in range(attempts):
            try:
                return method(request, timeout=self._timeout(timeout_s),
                              metadata=metadata)
            except grpc.RpcError as e:
                if (retry and e.code() == grpc.StatusCode.UNAVAILABLE
                        and attempt + 1 < attempts):
                    time.sleep(backoff)
                    backoff *= 2.0
                    continue
                raise BlindspotError.from_rpc_error(e) from None
        raise AssertionError("unreachable")  # pragma: no cover

    # ---- lifecycle (retried on UNAVAILABLE)

    def create_vehicle(self, vehicle_id, config=None, timeout_s=None):
        """CreateVehicleResponse (.vehicle, .created; created is False when
        the vehicle existed with the same effective config). config: a
        v1.VehicleConfig, a dict in protobuf JSON form, or None (the
        server's defaults)."""
        request = planner_pb2.CreateVehicleRequest(vehicle_id=vehicle_id)
        config = _to_config(config)
        if config is not None:
            request.config.CopyFrom(config)
        return self._call(self.stub.CreateVehicle, request, vehicle_id,
                          timeout_s, retry=True)

    def get_vehicle(self, vehicle_id, history_limit=0, timeout_s=None):
        """v1.Vehicle (with up to history_limit recent decisions)."""
        request = planner_pb2.GetVehicleRequest(
            vehicle_id=vehicle_id, history_limit=int(history_limit))
        return self._call(self.stub.GetVehicle, request, vehicle_id,
                          timeout_s, retry=True)

    def update_vehicle_config(self, vehicle_id, config, timeout_s=None):
        """v1.Vehicle after changing the set fields of config."""
        request = planner_pb2.UpdateVehicleConfigRequest(
            vehicle_id=vehicle_id, config=_to_config(config))
        return self._call(self.stub.UpdateVehicleConfig, request, vehicle_id,
                          timeout_s, retry=True)

    def delete_vehicle(self, vehicle_id, timeout_s=None):
        request = planner_pb2.DeleteVehicleRequest(vehicle_id=vehicle_id)
        self._call(self.stub.DeleteVehicle, request, vehicle_id, timeout_s,
                   retry=True)

    def list_vehicles(self, timeout_s=None):
        """The vehicles, sorted by vehicle_id (a list of v1.Vehicle)."""
        response = self._call(self.stub.ListVehicles,
                              planner_pb2.ListVehiclesRequest(), None,
                              timeout_s, retry=True)
        return list(response.vehicles)

    # ---- planning (never retried)

    def update_map(self, request, timeout_s=None):
        """UpdateMap with a ready UpdateMapRequest."""
        return self._call(self.stub.UpdateMap, request, request.vehicle_id,
                          timeout_s)

    def update_map_cloud(self, vehicle_id, points, sensor_origin, stamp_s,
                         timeout_s=None):
        """UpdateMapResponse after fusing a world-frame point cloud.
        points: (x, y, z) triples, a flat x0, y0, z0, x1, ... sequence or a
        numpy array."""
        request = planner_pb2.UpdateMapRequest(
            vehicle_id=vehicle_id, stamp_s=float(stamp_s),
            point_cloud=make_point_cloud(points, sensor_origin))
        return self.update_map(request, timeout_s)

    def update_map_depth(self, vehicle_id, data, width, height, fx, fy, cx,
                         cy, camera_position,
                         camera_orientation=(1.0, 0.0, 0.0, 0.0), stamp_s=0.0,
                         encoding="uint16_mm", timeout_s=None):
        """UpdateMapResponse after fusing a depth image: data are the
        little-endian uint16 millimetre bytes (or pixel values; see
        make_depth_image)."""
        request = planner_pb2.UpdateMapRequest(
            vehicle_id=vehicle_id, stamp_s=float(stamp_s),
            depth_image=make_depth_image(data, width, height, fx, fy, cx, cy,
                                         camera_position, camera_orientation,
                                         encoding))
        return self.update_map(request, timeout_s)

    def plan(self, vehicle_id, start, goal, stamp_s, sample_interval_s=0.05,
             timeout_s=None):
        """PlanInitialResponse (.trajectory, .plan, .timing). start: a
        VehicleState, a position (x, y, z) (at rest) or (position,
        velocity[, acceleration]); stamp_s replaces its stamp (None keeps
        the VehicleState's)."""
        request = planner_pb2.PlanInitialRequest(
            vehicle_id=vehicle_id, state=_to_state(start, stamp_s),
            goal_m=_vec3(goal, "goal"),
            sample_interval_s=float(sample_interval_s))
        return self._call(self.stub.PlanInitial, request, vehicle_id,
                          timeout_s)

    def classify(self, vehicle_id, state, stamp_s=None, timeout_s=None):
        """ClassifyOcclusionResponse; .occlusion.occlusion_class is a
        v1.OcclusionClass value (types_pb2.OcclusionClass.Name(...))."""
        request = planner_pb2.ClassifyOcclusionRequest(
            vehicle_id=vehicle_id, state=_to_state(state, stamp_s))
        return self._call(self.stub.ClassifyOcclusion, request, vehicle_id,
                          timeout_s)

    def best_candidate(self, vehicle_id, state, stamp_s=None,
                       sample_interval_s=0.0, timeout_s=None):
        """GetBestCandidateResponse (.candidates, .decision, .trajectory)."""
        request = planner_pb2.GetBestCandidateRequest(
            vehicle_id=vehicle_id, state=_to_state(state, stamp_s),
            sample_interval_s=float(sample_interval_s))
        return self._call(self.stub.GetBestCandidate, request, vehicle_id,
                          timeout_s)

    def step(self, vehicle_id, state, stamp_s=None, points=None,
             sensor_origin=None, depth_image=None, sample_interval_s=0.0,
             timeout_s=None):
        """StepResponse: one planning cycle, optionally fusing a point cloud
        (points + sensor_origin) or a v1.DepthImage (make_depth_image)
        captured at the state's stamp first."""
        request = planner_pb2.StepRequest(
            vehicle_id=vehicle_id, state=_to_state(state, stamp_s),
            sample_interval_s=float(sample_interval_s))
        if points is not None and depth_image is not None:
            raise ValueError("step takes points or depth_image, not both")
        if points is not None:
            if sensor_origin is None:
                raise ValueError("points need sensor_origin")
            request.point_cloud.CopyFrom(make_point_cloud(points,
                                                          sensor_origin))
        elif depth_image is not None:
            request.depth_image.CopyFrom(depth_image)
        return self._call(self.stub.Step, request, vehicle_id, timeout_s)

    # ---- maps

    def export_map(self, vehicle_id, chunk_bytes=0, timeout_s=None):
        """The vehicle's map as OctoMap .bt bytes (retried whole on
        UNAVAILABLE). DATA_LOSS when the chunks do not add up to
        total_bytes or come from different map revisions."""
        request = planner_pb2.ExportMapRequest(vehicle_id=vehicle_id,
                                               chunk_bytes=int(chunk_bytes))
        backoff = self.initial_backoff_s
        for attempt in range(self.max_attempts):
            try:
                parts = []
                total = None
                revision = None
                for chunk in self.stub.ExportMap(
                        request, timeout=self._timeout(timeout_s),
                        metadata=self.metadata(vehicle_id)):
                    parts.append(chunk.data)
                    if total is None:
                        total, revision = chunk.total_bytes, chunk.map_revision
                    elif chunk.map_revision != revision:
                        raise BlindspotError(
                            grpc.StatusCode.DATA_LOSS,
                            "ExportMap chunks of map revisions %d and %d" %
                            (revision, chunk.map_revision))
                data = b"".join(parts)
                if total is not None and len(data) != total:
                    raise BlindspotError(
                        grpc.StatusCode.DATA_LOSS,
                        "ExportMap sent %d bytes of %d" % (len(data), total))
                return data
            except grpc.RpcError as e:
                if (e.code() == grpc.StatusCode.UNAVAILABLE
                        and attempt + 1 < self.max_attempts):
                    time.sleep(backoff)
                    backoff *= 2.0
                    continue
                raise BlindspotError.from_rpc_error(e) from None
        raise AssertionError("unreachable")  # pragma: no cover

    def import_map(self, vehicle_id, data, chunk_bytes=1 << 20,
                   timeout_s=None):
        """ImportMapResponse after replacing the map with .bt bytes (sent in
        chunks of chunk_bytes; never retried)."""
        data = bytes(data)
        chunk_bytes = max(1, int(chunk_bytes))

        def requests():
            yield planner_pb2.ImportMapRequest(vehicle_id=vehicle_id,
                                               data=data[:chunk_bytes])
            for offset in range(chunk_bytes, len(data), chunk_bytes):
                yield planner_pb2.ImportMapRequest(
                    data=data[offset:offset + chunk_bytes])

        try:
            return self.stub.ImportMap(requests(),
                                       timeout=self._timeout(timeout_s),
                                       metadata=self.metadata(vehicle_id))
        except grpc.RpcError as e:
            raise BlindspotError.from_rpc_error(e) from None

    # ---- health

    def health(self, service="", timeout_s=None):
        """grpc.health.v1 status of service ("" is the whole server):
        "SERVING", "NOT_SERVING" or "UNKNOWN" (retried on UNAVAILABLE). A
        service the server does not know is BlindspotError(NOT_FOUND)."""
        if _health_pb2 is not None:
            request = _health_pb2.HealthCheckRequest(service=service)
            response = self._call(self._health, request, None, timeout_s,
                                  retry=True)
            status = int(response.status)
        else:
            response = self._call(self._health,
                                  _encode_health_request(service), None,
                                  timeout_s, retry=True)
            status = _decode_health_status(response)
        return _SERVING_STATUS.get(status, str(status))
