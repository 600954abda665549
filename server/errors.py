"""The service's errors, shared by every protocol.

Each error type carries its own stable ``code`` (a metric label and the ``code`` of an HTTP error body),
its HTTP status and its gRPC status name, so adapters read them off the error instead of keeping
tables. A validation error also carries the path of the offending field
(``candidates[2].joint_positions[4]``) and a reason; HTTP and gRPC send the same text.
"""

from __future__ import annotations


class ServiceError(Exception):
    """An outcome the service answers on purpose: nothing was computed and no state was changed.

    A subclass names its outcome in the class line: ``code``, ``http`` (status) and ``grpc`` (a
    ``grpc.StatusCode`` name); a subclass of a subclass inherits what it does not name.
    """

    code = "internal"
    http_status = 500
    grpc_status = "INTERNAL"

    def __init_subclass__(cls, code: str | None = None, http: int | None = None, grpc: str | None = None, **kw):
        super().__init_subclass__(**kw)
        cls.code = code or cls.code
        cls.http_status = http or cls.http_status
        cls.grpc_status = grpc or cls.grpc_status

    @property
    def message(self) -> str:
        """The text sent to the client (HTTP ``error``, gRPC details, stream status message)."""
        return str(self.args[0]) if self.args else self.code

    def details(self) -> dict:
        """Fields an HTTP error body carries beside ``error`` and ``code``."""
        return {}


class InvalidInput(ServiceError, ValueError, code="invalid_input", http=422, grpc="INVALID_ARGUMENT"):
    """A request field is wrong."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason

    def details(self) -> dict:
        return {"field": self.field, "reason": self.reason}

    def prefixed(self, prefix: str) -> "InvalidInput":
        """The same error, with its field placed under ``prefix`` (e.g. a request path)."""
        field = f"{prefix}.{self.field}" if not self.field.startswith("[") else f"{prefix}{self.field}"
        return type(self)(field, self.reason)


class MalformedBody(InvalidInput, code="malformed_body", http=400):
    """The body is not a document at all (not JSON, not the binary layout, not a protobuf message)."""


class ModelNotFound(ServiceError, LookupError, code="model_not_found", http=404, grpc="NOT_FOUND"):
    """The named model or version is not in the store (or failed to load)."""


class Overloaded(ServiceError, RuntimeError, code="overloaded", http=503, grpc="RESOURCE_EXHAUSTED"):
    """The executor's queue is full: the request was refused without being queued."""

    def __init__(self, retry_after_s: float = 0.05):
        super().__init__("server overloaded: queue full")
        self.retry_after_s = retry_after_s

    def details(self) -> dict:
        return {"retry_after_ms": round(self.retry_after_s * 1e3, 1)}


class DeadlineExceeded(ServiceError, TimeoutError, code="deadline_exceeded", http=504, grpc="DEADLINE_EXCEEDED"):
    """The request's deadline passed before it could be computed; it was not computed."""


class NotReady(ServiceError, RuntimeError, code="not_ready", http=503, grpc="UNAVAILABLE"):
    """The server is not ready (warming up or shutting down)."""


class PayloadTooLarge(ServiceError, code="payload_too_large", http=413, grpc="INVALID_ARGUMENT"):
    """The body (or its decompressed form) is over the configured limit. Over HTTP only (gRPC refuses a
    message over its own limit before any code runs); the request is wrong, not the server busy, so
    the status a client retries on (RESOURCE_EXHAUSTED) is not its status."""

    def __init__(self, limit: int, size: int | None = None):
        detail = f"{size} bytes" if size is not None else "more"
        super().__init__(f"body: request body is {detail}; the limit is {limit} bytes")
        self.limit = limit


class UnsupportedEncoding(ServiceError, code="unsupported_encoding", http=415, grpc="INVALID_ARGUMENT"):
    """A Content-Encoding other than gzip, deflate or identity."""


def error_code(error: BaseException) -> str:
    """The stable name of an outcome; anything the service did not raise on purpose is ``internal``."""
    return error.code if isinstance(error, ServiceError) else "internal"
