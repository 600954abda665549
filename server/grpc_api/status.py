"""The runtime's errors as gRPC status codes, for every servicer alike.

The details string is the same text HTTP puts in its error body (``field: reason``); the field and
a retry hint also travel as trailing metadata so clients need not parse the text.
"""

from __future__ import annotations

import functools
import logging

import grpc

from server.errors import (
    DeadlineExceeded,
    InvalidInput,
    ModelNotFound,
    NotReady,
    Overloaded,
)

log = logging.getLogger("server.grpc")

FIELD_KEY = "interact-field"
RETRY_AFTER_KEY = "retry-after-ms"

_CODES = (
    (InvalidInput, grpc.StatusCode.INVALID_ARGUMENT),
    (ModelNotFound, grpc.StatusCode.NOT_FOUND),
    (Overloaded, grpc.StatusCode.RESOURCE_EXHAUSTED),
    (DeadlineExceeded, grpc.StatusCode.DEADLINE_EXCEEDED),
    (NotReady, grpc.StatusCode.UNAVAILABLE),
)


def status_of(error: BaseException) -> tuple[grpc.StatusCode, str, tuple[tuple[str, str], ...]]:
    """(code, details, trailing metadata) for an error raised by the runtime."""
    for kind, code in _CODES:
        if isinstance(error, kind):
            break
    else:
        return grpc.StatusCode.INTERNAL, "internal error", ()
    metadata: tuple[tuple[str, str], ...] = ()
    if isinstance(error, InvalidInput):
        metadata = ((FIELD_KEY, error.field),)
    elif isinstance(error, Overloaded):
        metadata = ((RETRY_AFTER_KEY, str(max(1, round(error.retry_after_s * 1000)))),)
    details = str(error) if not isinstance(error, ModelNotFound) else (error.args[0] if error.args else "model not found")
    return code, details, metadata


def handle_errors(method):
    """Turn runtime errors raised by a unary servicer method into the matching status."""

    @functools.wraps(method)
    async def wrapper(self, request, context: grpc.aio.ServicerContext):
        try:
            return await method(self, request, context)
        except (InvalidInput, ModelNotFound, Overloaded, DeadlineExceeded, NotReady) as error:
            await context.abort(*status_of(error))
        except Exception:
            log.exception("%s failed", method.__qualname__)
            await context.abort(grpc.StatusCode.INTERNAL, "internal error")

    return wrapper
