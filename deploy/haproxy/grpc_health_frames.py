#!/usr/bin/python3
"""The bytes of haproxy.cfg's gRPC health check, made from first principles.

HAProxy 2.6 cannot send a gRPC request from `http-check` (the body is the
5-byte frame 00 00000000 and `http-check send body` stops at the first NUL),
so haproxy.cfg speaks HTTP/2 itself in a `tcp-check`: raw frames (RFC 9113)
with headers in HPACK (RFC 7541) coded as literals without indexing and
without Huffman coding, so that they are readable in hex. This script prints
the `tcp-check` lines; tests/deploy/test_haproxy.py checks that haproxy.cfg
holds exactly these bytes.

    /usr/bin/python3 deploy/haproxy/grpc_health_frames.py [--service=NAME]

--service: the grpc.health.v1 service to ask about ("" is the whole server,
what blindspot-server sets SERVING while it accepts calls and NOT_SERVING
while it drains).
"""

import argparse
import struct

HEALTH_PATH = b"/grpc.health.v1.Health/Check"
AUTHORITY = b"blindspot"

# HTTP/2 frame types and flags.
DATA, HEADERS, SETTINGS = 0x0, 0x1, 0x4
END_STREAM, END_HEADERS = 0x1, 0x4
STREAM = 1

PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"


def frame(kind, flags, stream, payload):
    return (struct.pack(">I", len(payload))[1:] + bytes([kind, flags]) +
            struct.pack(">I", stream) + payload)


def hpack_int(value, prefix_bits, first_byte=0):
    """An HPACK integer with an N-bit prefix (RFC 7541 5.1)."""
    limit = (1 << prefix_bits) - 1
    if value < limit:
        return bytes([first_byte | value])
    out = bytearray([first_byte | limit])
    value -= limit
    while value >= 128:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def hpack_string(data):
    return hpack_int(len(data), 7) + data  # H = 0: no Huffman coding


def literal(name_index, value):
    """Literal header field without indexing, name from the static table."""
    return hpack_int(name_index, 4) + hpack_string(value)


def literal_new_name(name, value):
    return b"\x00" + hpack_string(name) + hpack_string(value)


def grpc_message(payload):
    """A gRPC length-prefixed message, not compressed."""
    return b"\x00" + struct.pack(">I", len(payload)) + payload


def varint(value):
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def health_request(service):
    # HealthCheckRequest { string service = 1; }: empty when service is "".
    data = service.encode("utf-8")
    return (b"\x0a" + varint(len(data)) + data) if data else b""


def request_frames(service=""):
    """[(comment, bytes)] to send: the whole Check call on stream 1."""
    block = (b"\x83"                   # :method POST (static 3)
             b"\x86"                   # :scheme http (static 6)
             + literal(4, HEALTH_PATH)  # :path (static 4)
             + literal(1, AUTHORITY)    # :authority (static 1)
             + literal(31, b"application/grpc")  # content-type (static 31)
             + literal_new_name(b"te", b"trailers"))
    return [
        ("h2-preface", PREFACE),
        ("h2-settings", frame(SETTINGS, 0, 0, b"")),
        ("grpc-health-headers",
         frame(HEADERS, END_HEADERS, STREAM, block)),
        ("grpc-health-request",
         frame(DATA, END_STREAM, STREAM,
               grpc_message(health_request(service)))),
    ]


def expected_serving():
    """The server's DATA frame on stream 1 carrying
    HealthCheckResponse{status: SERVING} (field 1, varint 1)."""
    return frame(DATA, 0, STREAM, grpc_message(b"\x08\x01"))


def tcp_check_lines(service=""):
    lines = ["tcp-check send-binary %s comment %s" % (data.hex(), comment)
             for comment, data in request_frames(service)]
    lines.append("tcp-check expect binary %s comment grpc-health-SERVING" %
                 expected_serving().hex())
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--service", default="",
                        help='grpc.health.v1 service ("" the whole server)')
    args = parser.parse_args()
    for line in tcp_check_lines(args.service):
        print("    " + line)


if __name__ == "__main__":
    main()
