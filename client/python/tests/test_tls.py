"""TLS of PlannerClient (root_certificates, private_key, certificate_chain,
server_name_override) against the real blindspot-server process with
--tls_cert, --tls_key and --tls_client_ca (mutual TLS).

BLINDSPOT_SERVER names the blindspot-server binary (ctest sets it); the
certificates are made at test time with /usr/bin/openssl (EC P-256) in a
temporary directory. Without either, these tests are skipped. The server
is started on 127.0.0.1:0 and stopped with SIGTERM by the fixture.
"""

import os
import queue
import re
import signal
import subprocess
import threading
import time

import grpc
import pytest

from blindspot_client import BlindspotError, PlannerClient

OPENSSL = "/usr/bin/openssl"
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 20.0
LISTENING = re.compile(r"blindspot-server listening on (\S+):(\d+)")

OPENSSL_CONFIG = """[req]
distinguished_name = dn
prompt = no
[dn]
CN = blindspot test
[ca_ext]
basicConstraints = critical,CA:TRUE
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
[server_ext]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = serverAuth
subjectAltName = IP:127.0.0.1,DNS:localhost
authorityKeyIdentifier = keyid
[client_ext]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = clientAuth
authorityKeyIdentifier = keyid
"""


def _openssl(*args):
    subprocess.run([OPENSSL, *args], check=True, stdin=subprocess.DEVNULL,
                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                   timeout=60)


def _key_args(path):
    return ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
            "-nodes", "-keyout", path]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """Paths of ca, server, client (signed by ca) and rogue_client (signed
    by another CA): {name: (pem, key)}."""
    if not os.access(OPENSSL, os.X_OK):
        pytest.skip("%s is not installed" % OPENSSL)
    d = tmp_path_factory.mktemp("pki")
    cnf = str(d / "openssl.cnf")
    with open(cnf, "w") as f:
        f.write(OPENSSL_CONFIG)
    paths = {}
    for ca in ("ca", "rogue_ca"):
        pem, key = str(d / (ca + ".pem")), str(d / (ca + ".key"))
        _openssl("req", "-config", cnf, "-x509", "-extensions", "ca_ext",
                 *_key_args(key), "-days", "1", "-subj",
                 "/CN=blindspot test " + ca, "-out", pem)
        paths[ca] = (pem, key)
    for serial, (name, ca, ext) in enumerate(
            [("server", "ca", "server_ext"), ("client", "ca", "client_ext"),
             ("rogue_client", "rogue_ca", "client_ext")], start=1000):
        pem, key = str(d / (name + ".pem")), str(d / (name + ".key"))
        csr = str(d / (name + ".csr"))
        _openssl("req", "-config", cnf, "-new", *_key_args(key), "-subj",
                 "/CN=" + name, "-out", csr)
        _openssl("x509", "-req", "-in", csr, "-CA", paths[ca][0], "-CAkey",
                 paths[ca][1], "-set_serial", str(serial), "-days", "1",
                 "-extfile", cnf, "-extensions", ext, "-out", pem)
        paths[name] = (pem, key)
    return paths


def _read(path):
    with open(path, "rb") as f:
        return f.read()


class TlsServerProcess:
    def __init__(self, binary, args, log_path):
        self.log = open(log_path, "w")
        self.proc = subprocess.Popen(
            [binary, "--listen=127.0.0.1:0", *args],
            stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL,
            text=True, bufsize=1)
        self.lines = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def wait_listening(self):
        """The address, or None if the process exited first."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=deadline - time.monotonic())
            except queue.Empty:
                break
            if line is None:
                return None
            m = LISTENING.search(line)
            if m:
                return "%s:%s" % (m.group(1), m.group(2))
        self.close()
        pytest.fail("no 'listening on' line within %.0f s" % READY_TIMEOUT_S)

    def close(self):
        """Stops the process (SIGTERM, then SIGKILL); its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=STOP_TIMEOUT_S)
        self._reader.join(timeout=5)
        self.log.close()
        return self.proc.returncode


def _binary():
    binary = os.environ.get("BLINDSPOT_SERVER")
    if not binary:
        pytest.skip("BLINDSPOT_SERVER is not set (ctest sets it)")
    assert os.access(binary, os.X_OK), binary
    return binary


@pytest.fixture(scope="module")
def mtls_server(pki, tmp_path_factory):
    log = str(tmp_path_factory.mktemp("tls_server") / "server.log")
    s = TlsServerProcess(_binary(), [
        "--tls_cert=" + pki["server"][0], "--tls_key=" + pki["server"][1],
        "--tls_client_ca=" + pki["ca"][0]], log)
    address = s.wait_listening()
    if address is None:
        code = s.close()
        pytest.fail("server exited with %s before listening; see %s"
                    % (code, log))
    yield address
    assert s.close() == 0


def _client(address, pki, client=None, **kwargs):
    tls = {"root_certificates": _read(pki["ca"][0])}
    if client is not None:
        tls["certificate_chain"] = _read(pki[client][0])
        tls["private_key"] = _read(pki[client][1])
    tls.update(kwargs)
    return PlannerClient(address, timeout_s=10.0, max_attempts=1, **tls)


def test_client_with_certificate_is_served(mtls_server, pki):
    with _client(mtls_server, pki, "client") as c:
        c.health()
        c.create_vehicle("uav1")
        names = [v.vehicle_id for v in c.list_vehicles()]
        assert "uav1" in names


def test_server_name_override(mtls_server, pki):
    with _client(mtls_server, pki, "client",
                 server_name_override="localhost") as c:
        c.health()
    with _client(mtls_server, pki, "client",
                 server_name_override="planner.example") as c:
        with pytest.raises(BlindspotError) as e:
            c.health()
        assert e.value.code == grpc.StatusCode.UNAVAILABLE


@pytest.mark.parametrize("client", [None, "rogue_client"])
def test_client_without_valid_certificate_is_refused(mtls_server, pki,
                                                     client):
    with _client(mtls_server, pki, client) as c:
        with pytest.raises(BlindspotError) as e:
            c.create_vehicle("intruder")
        assert e.value.code == grpc.StatusCode.UNAVAILABLE


def test_plaintext_client_is_refused(mtls_server):
    with PlannerClient(mtls_server, timeout_s=10.0, max_attempts=1) as c:
        with pytest.raises(BlindspotError) as e:
            c.health()
        assert e.value.code == grpc.StatusCode.UNAVAILABLE


def test_tls_arguments_are_checked():
    with pytest.raises(ValueError):
        PlannerClient("127.0.0.1:1", private_key=b"key")
    with pytest.raises(ValueError):
        PlannerClient("127.0.0.1:1", server_name_override="localhost")


def test_server_refuses_half_a_key_pair(pki, tmp_path):
    s = TlsServerProcess(_binary(), ["--tls_cert=" + pki["server"][0]],
                         str(tmp_path / "server.log"))
    assert s.wait_listening() is None
    assert s.close() == 1
    with open(str(tmp_path / "server.log")) as f:
        assert "tls_key_file" in f.read()
