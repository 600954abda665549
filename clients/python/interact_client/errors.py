"""One error family for both transports, so a planner handles "overloaded" or "bad field" once.

`code` is the gRPC status name: over HTTP the service says it in its `Interact-Status` header (the
status its gRPC API gives the same request); HTTP answers without it (a proxy, an older server) are
mapped by their status with `HTTP_TO_CODE`. `field` names the offending request field when the server
said which.
"""

from __future__ import annotations

HTTP_TO_CODE = {
    400: "INVALID_ARGUMENT",
    401: "UNAUTHENTICATED",
    403: "PERMISSION_DENIED",
    404: "NOT_FOUND",
    408: "DEADLINE_EXCEEDED",
    409: "FAILED_PRECONDITION",
    413: "INVALID_ARGUMENT",
    422: "INVALID_ARGUMENT",
    429: "RESOURCE_EXHAUSTED",
    499: "CANCELLED",
    500: "INTERNAL",
    501: "UNIMPLEMENTED",
    503: "UNAVAILABLE",
    504: "DEADLINE_EXCEEDED",
}

# Worth another try after a pause: the server was busy or not reachable, not wrong about the request.
RETRYABLE_CODES = frozenset({"UNAVAILABLE", "RESOURCE_EXHAUSTED"})


class ForecastError(Exception):
    """A request the service did not answer with a forecast."""

    def __init__(self, code: str, message: str, *, field: str | None = None, http_status: int | None = None,
                 retry_after_s: float | None = None):
        detail = f"{field}: {message}" if field else message
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.message = message
        self.field = field
        self.http_status = http_status
        self.retry_after_s = retry_after_s

    @property
    def retryable(self) -> bool:
        return self.code in RETRYABLE_CODES


class InvalidRequest(ForecastError):
    """The request is malformed: `field` says where."""


class NotFound(ForecastError):
    """The named model or version is not loaded."""


class Overloaded(ForecastError):
    """The server refused the request because its queue was full (HTTP 503, RESOURCE_EXHAUSTED)."""


class Unavailable(ForecastError):
    """The server could not be reached or is not ready."""


class DeadlineExceeded(ForecastError):
    """The answer would have come (or came) after the caller's deadline."""


class Unauthenticated(ForecastError):
    """The bearer token was missing or refused."""


_CLASSES = {
    "INVALID_ARGUMENT": InvalidRequest,
    "NOT_FOUND": NotFound,
    "RESOURCE_EXHAUSTED": Overloaded,
    "UNAVAILABLE": Unavailable,
    "DEADLINE_EXCEEDED": DeadlineExceeded,
    "UNAUTHENTICATED": Unauthenticated,
    "PERMISSION_DENIED": Unauthenticated,
}


def make_error(code: str, message: str, **kwargs) -> ForecastError:
    """The most specific ForecastError subclass for a status code."""
    return _CLASSES.get(code, ForecastError)(code, message, **kwargs)
