"""Service errors as gRPC statuses, for every servicer alike.

The code is the error's own ``grpc_status``; the details are the text HTTP puts in its error body
(``field: reason``); the field and a retry hint also travel as trailing metadata so clients need not
parse the text.
"""

from __future__ import annotations

import functools
import logging

import grpc

from server.errors import InvalidInput, Overloaded, ServiceError

log = logging.getLogger("server.grpc")

FIELD_KEY = "interact-field"
RETRY_AFTER_KEY = "retry-after-ms"


def status_of(error: BaseException) -> tuple[grpc.StatusCode, str, tuple[tuple[str, str], ...]]:
    """(code, details, trailing metadata) for an error raised by the service."""
    if not isinstance(error, ServiceError):
        return grpc.StatusCode.INTERNAL, "internal error", ()
    metadata: tuple[tuple[str, str], ...] = ()
    if isinstance(error, InvalidInput):
        metadata = ((FIELD_KEY, error.field),)
    elif isinstance(error, Overloaded):
        metadata = ((RETRY_AFTER_KEY, str(max(1, round(error.retry_after_s * 1000)))),)
    return grpc.StatusCode[error.grpc_status], error.message, metadata


async def abort(context: grpc.aio.ServicerContext, error: BaseException, what: str = "call"):
    """End the call with the error's status; unexpected errors are logged with their traceback."""
    code, details, metadata = status_of(error)
    if code is grpc.StatusCode.INTERNAL:
        log.error("%s failed", what, exc_info=error)
    await context.abort(code, details, metadata)


def handle_errors(method):
    """Turn errors raised by a unary servicer method into their status."""

    @functools.wraps(method)
    async def wrapper(self, request, context: grpc.aio.ServicerContext):
        try:
            return await method(self, request, context)
        except grpc.aio.AbortError:
            raise
        except Exception as error:
            await abort(context, error, method.__qualname__)

    return wrapper
