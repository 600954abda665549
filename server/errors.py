"""Errors the runtime raises on bad input, shared by every protocol.

A validation error carries the path of the offending field (``candidates[2].joint_positions[4]``)
and a reason; HTTP turns it into a 422 body, gRPC into INVALID_ARGUMENT, with the same text.
"""

from __future__ import annotations


class InvalidInput(ValueError):
    """A request field is wrong. Nothing was computed and no state was changed."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason

    def prefixed(self, prefix: str) -> "InvalidInput":
        """The same error, with its field placed under ``prefix`` (e.g. a request path)."""
        field = f"{prefix}.{self.field}" if not self.field.startswith("[") else f"{prefix}{self.field}"
        return InvalidInput(field, self.reason)


class ModelNotFound(LookupError):
    """The named model or version is not in the store (or not loaded)."""


class Overloaded(RuntimeError):
    """The executor's queue is full: the request was refused without being queued."""

    def __init__(self, retry_after_s: float = 0.05):
        super().__init__("server overloaded: queue full")
        self.retry_after_s = retry_after_s


class DeadlineExceeded(TimeoutError):
    """The request's deadline passed before it could be computed; it was not computed."""


class NotReady(RuntimeError):
    """The server is not ready (warming up or shutting down)."""
