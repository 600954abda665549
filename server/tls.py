"""TLS for both servers from one certificate, key and (for mutual TLS) client CA.

The files are read and checked once at start-up with the standard library's ``ssl`` (the key must
match the certificate, the CA must parse), so a bad file stops the server with a message that names
it instead of surfacing as a handshake failure on the first client. HTTP gets uvicorn's ``ssl_*``
options; gRPC gets ``grpc.ssl_server_credentials`` built from the same bytes. With a client CA, both
require a client certificate signed by it.
"""

from __future__ import annotations

import ssl
from dataclasses import dataclass
from pathlib import Path

import grpc

from server.config import Settings


@dataclass(frozen=True)
class TlsFiles:
    cert_file: Path
    key_file: Path
    client_ca: Path | None
    cert: bytes
    key: bytes
    ca: bytes | None

    @property
    def mutual(self) -> bool:
        return self.client_ca is not None

    def uvicorn_options(self) -> dict:
        """Keyword arguments for ``uvicorn.Config``."""
        options = {"ssl_certfile": str(self.cert_file), "ssl_keyfile": str(self.key_file)}
        if self.client_ca is not None:
            options.update(ssl_ca_certs=str(self.client_ca), ssl_cert_reqs=ssl.CERT_REQUIRED)
        return options

    def grpc_credentials(self) -> grpc.ServerCredentials:
        return grpc.ssl_server_credentials(
            [(self.key, self.cert)], root_certificates=self.ca, require_client_auth=self.mutual
        )


def _read(path: Path, setting: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as error:
        raise ValueError(f"{setting} {path}: {error.strerror or error}") from None


def load(settings: Settings) -> TlsFiles | None:
    """The TLS files of ``settings`` checked, or None when TLS is off. ValueError names a bad file."""
    if settings.tls_cert_file is None:
        return None
    cert = _read(settings.tls_cert_file, "tls_cert_file")
    key = _read(settings.tls_key_file, "tls_key_file")
    ca = _read(settings.tls_client_ca, "tls_client_ca") if settings.tls_client_ca is not None else None
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(settings.tls_cert_file, settings.tls_key_file)
    except (ssl.SSLError, OSError) as error:
        raise ValueError(
            f"tls_cert_file/tls_key_file: cannot use {settings.tls_cert_file} with {settings.tls_key_file}: {error}"
        ) from None
    if ca is not None:
        try:
            context.load_verify_locations(cadata=ca.decode("ascii", "replace"))
        except (ssl.SSLError, ValueError) as error:
            raise ValueError(f"tls_client_ca {settings.tls_client_ca}: not a PEM CA bundle: {error}") from None
    return TlsFiles(settings.tls_cert_file, settings.tls_key_file, settings.tls_client_ca, cert, key, ca)
