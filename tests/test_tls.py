"""TLS on both servers, and client certificates (mTLS) when a client CA is set.

The tests make a throwaway CA, a server certificate for 127.0.0.1, a client certificate from the
same CA and one from a stranger's CA, and connect with and without the right ones.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import ssl
import time
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import grpc
import httpx
import pytest

cryptography = pytest.importorskip("cryptography")
from cryptography import x509  # noqa: E402
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402
from grpc_health.v1 import health_pb2, health_pb2_grpc  # noqa: E402

from server.config import Settings  # noqa: E402
from server.tls import load  # noqa: E402
from tests.conftest import REPO, run_server  # noqa: E402


@dataclass
class Pki:
    ca: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path
    stranger_cert: Path
    stranger_key: Path


def _name(common: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common)])


def _cert(subject: str, key, issuer_name, issuer_key, *, ca=False, server=False, client=False):
    now = dt.datetime.now(dt.timezone.utc)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(subject))
        .issuer_name(issuer_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if server:
        builder = builder.add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost")]),
            critical=False,
        ).add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
    if client:
        builder = builder.add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
    return builder.sign(issuer_key, hashes.SHA256())


def _write(path: Path, cert=None, key=None) -> Path:
    if cert is not None:
        path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    else:
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return path


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Pki:
    d = tmp_path_factory.mktemp("pki")
    ca_key, stranger_ca_key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = _cert("interact test CA", ca_key, _name("interact test CA"), ca_key, ca=True)
    stranger_ca = _cert("stranger CA", stranger_ca_key, _name("stranger CA"), stranger_ca_key, ca=True)
    server_key, client_key, stranger_key = (ec.generate_private_key(ec.SECP256R1()) for _ in range(3))
    return Pki(
        ca=_write(d / "ca.pem", ca),
        server_cert=_write(d / "server.pem", _cert("127.0.0.1", server_key, ca.subject, ca_key, server=True)),
        server_key=_write(d / "server.key", key=server_key),
        client_cert=_write(d / "client.pem", _cert("planner", client_key, ca.subject, ca_key, client=True)),
        client_key=_write(d / "client.key", key=client_key),
        stranger_cert=_write(d / "stranger.pem", _cert("planner", stranger_key, stranger_ca.subject,
                                                       stranger_ca_key, client=True)),
        stranger_key=_write(d / "stranger.key", key=stranger_key),
    )


def _tls_env(pki: Pki, mutual: bool) -> dict:
    env = {"INTERACT_TLS_CERT_FILE": str(pki.server_cert), "INTERACT_TLS_KEY_FILE": str(pki.server_key)}
    if mutual:
        env["INTERACT_TLS_CLIENT_CA"] = str(pki.ca)
    return env


def _client_context(pki: Pki, cert: Path | None = None, key: Path | None = None) -> ssl.SSLContext:
    context = ssl.create_default_context(cafile=str(pki.ca))
    if cert is not None:
        context.load_cert_chain(str(cert), str(key))
    return context


def _grpc_health(port: int, credentials: grpc.ChannelCredentials | None, settle_s: float = 10.0) -> int:
    """The gRPC health status, waiting up to ``settle_s`` for SERVING (warm-up may still be running)."""
    target = f"127.0.0.1:{port}"
    channel = grpc.secure_channel(target, credentials) if credentials else grpc.insecure_channel(target)
    with channel:
        stub = health_pb2_grpc.HealthStub(channel)
        end = time.monotonic() + settle_s
        while True:
            status = stub.Check(health_pb2.HealthCheckRequest(), timeout=5).status
            if status == health_pb2.HealthCheckResponse.SERVING or time.monotonic() > end:
                return status
            time.sleep(0.05)


def _grpc_refused(port: int, credentials) -> grpc.StatusCode:
    with pytest.raises(grpc.RpcError) as error:
        _grpc_health(port, credentials)
    return error.value.code()


def test_tls_serves_both_protocols_and_refuses_plaintext(pki):
    context = _client_context(pki)
    with run_server(env=_tls_env(pki, mutual=False), scheme="https", verify=context) as server:
        assert httpx.get(server.url + "/v2/health/ready", verify=context, timeout=10).status_code == 200
        with pytest.raises(httpx.TransportError):
            httpx.get(f"http://127.0.0.1:{server.port}/v2/health/ready", timeout=5)
        with pytest.raises(httpx.ConnectError):  # a client that does not trust the CA
            httpx.get(server.url + "/v2/health/ready", timeout=5)
        root = pki.ca.read_bytes()
        assert _grpc_health(server.grpc_port, grpc.ssl_channel_credentials(root)) == health_pb2.HealthCheckResponse.SERVING
        assert _grpc_refused(server.grpc_port, None) == grpc.StatusCode.UNAVAILABLE
        assert "(TLS)" in server.logs()


def test_mutual_tls_needs_a_client_certificate_from_the_ca(pki):
    good = _client_context(pki, pki.client_cert, pki.client_key)
    with run_server(env=_tls_env(pki, mutual=True), scheme="https", verify=good) as server:
        url = server.url + "/v2/health/ready"
        assert httpx.get(url, verify=good, timeout=10).status_code == 200
        for context in (_client_context(pki), _client_context(pki, pki.stranger_cert, pki.stranger_key)):
            with pytest.raises((httpx.TransportError, ssl.SSLError)):
                httpx.get(url, verify=context, timeout=5)
        root = pki.ca.read_bytes()
        ok = grpc.ssl_channel_credentials(root, pki.client_key.read_bytes(), pki.client_cert.read_bytes())
        assert _grpc_health(server.grpc_port, ok) == health_pb2.HealthCheckResponse.SERVING
        assert _grpc_refused(server.grpc_port, grpc.ssl_channel_credentials(root)) == grpc.StatusCode.UNAVAILABLE
        stranger = grpc.ssl_channel_credentials(root, pki.stranger_key.read_bytes(), pki.stranger_cert.read_bytes())
        assert _grpc_refused(server.grpc_port, stranger) == grpc.StatusCode.UNAVAILABLE
        assert "client certificates required" in server.logs()


def test_bad_tls_files_stop_the_start_with_a_clear_message(pki, tmp_path):
    settings = Settings.from_env({"INTERACT_TLS_CERT_FILE": str(pki.server_cert),
                                  "INTERACT_TLS_KEY_FILE": str(pki.client_key)})
    with pytest.raises(ValueError, match="cannot use"):
        load(settings)  # a key that is not the certificate's
    with pytest.raises(ValueError, match="go together"):
        Settings.from_env({"INTERACT_TLS_CERT_FILE": str(pki.server_cert)})
    with pytest.raises(ValueError, match="needs tls_cert_file"):
        Settings.from_env({"INTERACT_TLS_CLIENT_CA": str(pki.ca)})
    garbage = tmp_path / "ca.pem"
    garbage.write_text("not a certificate")
    with pytest.raises(ValueError, match="tls_client_ca"):
        load(Settings.from_env({**_tls_env(pki, False), "INTERACT_TLS_CLIENT_CA": str(garbage)}))
    missing = {**_tls_env(pki, False), "INTERACT_TLS_CERT_FILE": str(tmp_path / "absent.pem")}
    done = subprocess.run([sys.executable, "-m", "server", "--http-port", "0", "--grpc-port", "0"], cwd=REPO,
                          env={"PATH": "/usr/bin:/bin", **missing}, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "tls_cert_file" in done.stderr and "absent.pem" in done.stderr
