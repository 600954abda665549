"""The server's one interceptor: the gRPC counterpart of the HTTP middlewares, around every method.

``CallInterceptor`` gives each call a request id (the client's ``x-request-id`` metadata when it is a
safe token, else fresh) and sends it back: in the trailing metadata of a unary call (with its status,
whatever the status; no extra message on the wire), in the initial metadata of a streaming one (its
first answer). It logs one line per call with ``access_log`` (and every call that failed on the
server's side), opens a trace span when tracing is on, and:

- with authentication on, refuses calls without an accepted ``authorization: Bearer <token>``
  metadata entry with UNAUTHENTICATED before the request is even parsed; services named in
  ``auth_open_grpc`` (health, by default) are open;
- refuses inference calls with RESOURCE_EXHAUSTED, before they are converted or validated, while the
  server is full (``server.admission``);
- answers a request that is not a valid protobuf message with INVALID_ARGUMENT ("request is not a
  valid ForecastRequest message"), not UNKNOWN with the parser's exception text; in a StreamForecast
  call it reaches the stream, which answers it with a status and goes on;
- answers an exception a servicer let escape with INTERNAL "internal error", logged with the
  request id, not UNKNOWN with the exception's text;
- makes metadata a servicer sends back valid: a value that came from the client (the path of a bad
  field, say, naming an input ``"a\nb"``) is escaped to printable ASCII, where grpc would otherwise
  fail the whole answer with INTERNAL "Invalid metadata".

grpc.aio runs a server's interceptors on every call, so each method's wrapped handler is built on its
first call and kept: per call, the interceptor is a dictionary lookup (and the token check when
authentication is on), and everything a call needs is read from its own context.
"""

from __future__ import annotations

import inspect
import logging
import time
from typing import Any, Callable

import grpc

from server import request_context
from server.admission import INFER_GRPC_METHODS
from server.auth import TokenSet
from server.errors import MalformedBody, Overloaded
from server.grpc_api.status import abort
from server.logs import log_request
from server.request_context import RequestInfo
from server.tracing import GRPC_SERVER_ERRORS

log = logging.getLogger("server.grpc")

# Codes that are the server's fault; such calls are always logged.
SERVER_FAULTS = frozenset({grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN, grpc.StatusCode.DATA_LOSS})


class MalformedMessage:
    """What the guarded deserializer returns for bytes that do not parse."""

    __slots__ = ("error",)

    def __init__(self, error: Exception):
        self.error = error


def _guarded(deserialize: Callable[[bytes], Any] | None) -> Callable[[bytes], Any] | None:
    if deserialize is None:
        return None

    def parse(data: bytes):
        try:
            return deserialize(data)
        except Exception as error:  # protobuf's DecodeError, or anything a parser raises
            return MalformedMessage(error)

    return parse


def _message_name(deserialize) -> str:
    owner = getattr(deserialize, "__self__", None)
    return getattr(owner, "__name__", "protobuf")


def _kind(handler: grpc.RpcMethodHandler) -> tuple[str, Callable, Callable]:
    """(kind, behavior, factory) of a method handler."""
    if handler.request_streaming and handler.response_streaming:
        return "stream_stream", handler.stream_stream, grpc.stream_stream_rpc_method_handler
    if handler.request_streaming:
        return "stream_unary", handler.stream_unary, grpc.stream_unary_rpc_method_handler
    if handler.response_streaming:
        return "unary_stream", handler.unary_stream, grpc.unary_stream_rpc_method_handler
    return "unary_unary", handler.unary_unary, grpc.unary_unary_rpc_method_handler


def _printable(value):
    """A metadata value grpc accepts: printable ASCII for text keys (bytes pass, for ``-bin`` keys)."""
    if isinstance(value, str) and not (value.isascii() and value.isprintable()):
        return value.encode("unicode_escape").decode("ascii")
    return value


def _valid_metadata(metadata):
    return tuple((key, _printable(value)) for key, value in metadata or ())


class _SafeContext:
    """The servicer's view of the call's context: every metadata value it sends made valid, and the
    request id kept in the trailing metadata whatever else the servicer puts there."""

    __slots__ = ("_context", "_trailing")

    def __init__(self, context, trailing=()):
        self._context = context
        self._trailing = tuple(trailing)

    def __getattr__(self, name):
        return getattr(self._context, name)

    async def abort(self, code, details="", trailing_metadata=()):
        await self._context.abort(code, details, _valid_metadata(trailing_metadata) + self._trailing)

    def set_trailing_metadata(self, metadata) -> None:
        self._context.set_trailing_metadata(_valid_metadata(metadata) + self._trailing)

    async def send_initial_metadata(self, metadata) -> None:
        await self._context.send_initial_metadata(_valid_metadata(metadata))


def _metadata_value(metadata, key: str):
    for item in metadata or ():
        if item.key == key:
            return item.value
    return None


# --- the interceptor -------------------------------------------------------------------------------


class CallInterceptor(grpc.aio.ServerInterceptor):
    def __init__(
        self,
        service,
        *,
        access_log: bool = False,
        tracer=None,
        tokens: TokenSet | None = None,
        open_services: frozenset[str] = frozenset(),
    ):
        """``service``: the Forecaster whose admission count, failure records and metrics calls share."""
        self.service = service
        self.access_log = access_log
        self.tracer = tracer
        self.tokens = tokens if tokens is not None and tokens.enabled else None
        self.open_services = open_services
        self._handlers: dict[tuple[str, bool], grpc.RpcMethodHandler] = {}  # (method, refused) -> wrapped

    async def intercept_service(self, continuation, details: grpc.HandlerCallDetails):
        method = details.method
        refused = self.tokens is not None and not self._authenticated(method, details)
        handler = self._handlers.get((method, refused))
        if handler is None:
            found = await continuation(details)
            if found is None:
                return None
            handler = self._handlers[(method, refused)] = self._wrap(method, found, refused)
        if refused:
            self.service.metrics.auth_failures.labels("grpc").inc()
        return handler

    def _authenticated(self, method: str, details: grpc.HandlerCallDetails) -> bool:
        service = method.lstrip("/").partition("/")[0]
        return service in self.open_services or self.tokens.accepts_header(
            _metadata_value(details.invocation_metadata, "authorization"))

    def _wrap(self, method: str, handler: grpc.RpcMethodHandler, refused: bool) -> grpc.RpcMethodHandler:
        """``handler`` with the request id, logs, traces and guards around it: the servicer's own
        behaviour, or (``refused``) UNAUTHENTICATED for a call without an accepted token, whose
        request is never parsed."""
        kind, behavior, factory = _kind(handler)
        name = method.lstrip("/")
        message = _message_name(handler.request_deserializer)
        deserializer = None if refused else _guarded(handler.request_deserializer)
        if refused:
            behavior = _deny_stream if handler.response_streaming else _deny_unary
        elif kind == "unary_unary" and method in INFER_GRPC_METHODS:
            behavior = self._admitted(behavior)
        begin, finish, record_failure = self._begin, self._finish, self.service.record_failure

        async def reject(context):
            error = MalformedBody("body", f"request is not a valid {message} message")
            info = request_context.current()
            if info is not None:
                info.code = "malformed_body"
                record_failure(error, "grpc", info.started)
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT, error.reason)

        if kind in ("unary_unary", "stream_unary"):

            async def wrapped(request, context):
                info, token, span = await begin(name, context, streaming=False)
                try:
                    if isinstance(request, MalformedMessage):
                        await reject(context)
                    if kind == "stream_unary":
                        request = _checked_stream(request, context, reject)
                    echo = ((request_context.HEADER, info.request_id),)
                    return await behavior(request, _SafeContext(context, echo))
                except BaseException as error:
                    await _internal_unless_handled(error, context, info)
                    raise
                finally:
                    finish(info, token, span, context)

        else:

            async def wrapped(request, context):
                info, token, span = await begin(name, context, streaming=True)
                try:
                    if isinstance(request, MalformedMessage):
                        await reject(context)
                    if kind == "stream_stream":
                        request = _checked_stream(request, context, reject, name in TOLERANT_STREAMS)
                    result = behavior(request, _SafeContext(context))
                    if inspect.isasyncgen(result):
                        async for response in result:
                            yield response
                    else:
                        await result
                except BaseException as error:
                    await _internal_unless_handled(error, context, info)
                    raise
                finally:
                    finish(info, token, span, context)

        return factory(wrapped, request_deserializer=deserializer, response_serializer=handler.response_serializer)

    def _admitted(self, behavior):
        """``behavior`` behind the admission count: RESOURCE_EXHAUSTED, with the executor's details and
        ``retry-after-ms``, while the server is full. The count is taken when the call's behaviour
        starts and given back when it ends, so calls that never start (cancelled, oversized) hold nothing."""
        service, admission = self.service, self.service.admission

        async def admitted(request, context):
            if not admission.enter():
                error = Overloaded(service.executor.retry_after_s)
                info = request_context.current()
                arrived = info.started if info is not None else time.monotonic()
                service.record_failure(error, "grpc", arrived)
                if info is not None:
                    info.code = "overloaded"
                service.metrics.refusal_duration.labels("grpc").observe(time.monotonic() - arrived)
                await abort(context, error)
            try:
                return await behavior(request, context)
            finally:
                admission.leave()

        return admitted

    async def _begin(self, method: str, context, *, streaming: bool):
        metadata = context.invocation_metadata()
        request_id = request_context.accept_request_id(_metadata_value(metadata, request_context.HEADER))
        info = RequestInfo(request_id, "grpc", method)
        token = request_context.begin(info)
        span = None
        if self.tracer is not None:
            carrier = {m.key: m.value for m in metadata or () if isinstance(m.value, str)}
            service, _, name = method.partition("/")
            span = self.tracer.start(
                method, carrier, {"rpc.system": "grpc", "rpc.service": service, "rpc.method": name}, info
            )
        echo = ((request_context.HEADER, request_id),)
        if not streaming:
            context.set_trailing_metadata(echo)  # sent with the status; kept by aborts (_SafeContext)
            return info, token, span
        try:
            await context.send_initial_metadata(echo)
        except Exception:  # the client is already gone; the call ends as cancelled
            pass
        return info, token, span

    def _finish(self, info: RequestInfo, token, span, context) -> None:
        request_context.end(token)
        code = _code(context)
        info.status = code.name
        failed = code in SERVER_FAULTS
        if self.access_log or failed:
            log_request(info, code.name, failed=failed)
        if span is not None:
            self.tracer.end(span, info, {"rpc.grpc.status_code": code.value[0]}, code.name in GRPC_SERVER_ERRORS)


def _code(context) -> grpc.StatusCode:
    try:
        code = context.code()
    except Exception:  # an older grpc without ServicerContext.code()
        return grpc.StatusCode.UNKNOWN
    if code is None:
        cancelled = getattr(context, "cancelled", None)
        return grpc.StatusCode.CANCELLED if cancelled is not None and cancelled() else grpc.StatusCode.OK
    return code


async def _internal_unless_handled(error: BaseException, context, info: RequestInfo) -> None:
    """An exception no servicer turned into a status: INTERNAL, no text from the exception."""
    if isinstance(error, (grpc.aio.AbortError, GeneratorExit)) or not isinstance(error, Exception):
        return  # an abort already set the status; cancellation and exit pass through
    log.error("unexpected error in %s", info.method, exc_info=error)
    info.code = "internal"
    try:
        await context.abort(grpc.StatusCode.INTERNAL, "internal error")
    except grpc.aio.UsageError:  # a status was already on its way (an abort that failed to send)
        raise grpc.aio.AbortError() from None


# Streams whose servicer answers a malformed message with a status of its own and goes on.
TOLERANT_STREAMS = {"interact.v1.ForecastService/StreamForecast"}


async def _checked_stream(requests, context, reject, tolerant: bool = False):
    """A client stream whose malformed messages end the call with INVALID_ARGUMENT, or (``tolerant``)
    reach the servicer as ``MalformedMessage``."""
    async for request in requests:
        if isinstance(request, MalformedMessage) and not tolerant:
            await reject(context)
        yield request


# --- calls without an accepted token ----------------------------------------------------------------


async def _deny(context) -> None:
    info = request_context.current()
    if info is not None:
        info.code = "unauthenticated"
    await context.abort(grpc.StatusCode.UNAUTHENTICATED, "unauthenticated")


async def _deny_unary(request, context):
    await _deny(context)


async def _deny_stream(request, context):
    await _deny(context)
    yield  # never reached: it makes this an async generator, as streaming handlers are
