"""One attempt of each call over gRPC (`interact.v1.ForecastService`), sync and async.

Health comes from the KServe v2 service (`ServerLive` / `ServerReady`) that the server also exposes,
so the client needs no extra health-checking package. The channel reconnects quickly after a server
restart (short reconnect backoff), which the stream helper relies on.
"""

from __future__ import annotations

import grpc

from . import wire_proto
from forecast_proto.inference import grpc_predict_v2_pb2 as kserve_pb
from forecast_proto.inference import grpc_predict_v2_pb2_grpc as kserve_grpc
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from .errors import ForecastError, make_error
from .retry import Deadline
from .types import ForecastRequest, ForecastResult, Health, ModelInfo

# Trailing metadata the server adds to a failed call.
FIELD_KEY = "interact-field"
RETRY_AFTER_KEY = "retry-after-ms"

CHANNEL_OPTIONS = (
    ("grpc.initial_reconnect_backoff_ms", 100),
    ("grpc.min_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 1000),
    ("grpc.max_receive_message_length", 64 * 1024 * 1024),
    ("grpc.max_send_message_length", 64 * 1024 * 1024),
    ("grpc.keepalive_time_ms", 10000),
    ("grpc.keepalive_timeout_ms", 5000),
)


def error_from_rpc(error: grpc.RpcError) -> ForecastError:
    """A ForecastError from a failed call: status name, details, and the field and retry hint the
    server puts in its trailing metadata."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = (error.details() if hasattr(error, "details") else None) or str(error)
    trailers = {}
    if hasattr(error, "trailing_metadata"):
        try:
            trailers = {k: v for k, v in (error.trailing_metadata() or ())}
        except Exception:  # an aio error before the call started has none
            trailers = {}
    field = trailers.get(FIELD_KEY)
    if field and details.startswith(field + ": "):
        details = details[len(field) + 2:]  # the same "field: reason" text as HTTP; keep the reason
    try:
        retry_after_s = float(trailers[RETRY_AFTER_KEY]) / 1000.0 if RETRY_AFTER_KEY in trailers else None
    except ValueError:
        retry_after_s = None
    return make_error(code.name, details, field=field, retry_after_s=retry_after_s)


def metadata(token: str | None) -> tuple[tuple[str, str], ...]:
    return (("authorization", f"Bearer {token}"),) if token else ()


class _Base:
    def __init__(self, target: str, token: str | None, timeout_s: float):
        self.target = target
        self.timeout_s = timeout_s
        self.metadata = metadata(token)

    def _timeout(self, deadline: Deadline) -> float:
        remaining = deadline.remaining()
        return self.timeout_s if remaining is None else max(1e-3, min(self.timeout_s, remaining))


class GrpcTransport(_Base):
    """Synchronous calls on one channel (HTTP/2: every call shares its connection)."""

    def __init__(self, target: str, token: str | None = None, timeout_s: float = 10.0,
                 channel: grpc.Channel | None = None, credentials: grpc.ChannelCredentials | None = None):
        super().__init__(target, token, timeout_s)
        if channel is None:
            channel = (grpc.secure_channel(target, credentials, options=CHANNEL_OPTIONS) if credentials
                       else grpc.insecure_channel(target, options=CHANNEL_OPTIONS))
        self.channel = channel
        self.stub = pb_grpc.ForecastServiceStub(channel)
        self.kserve = kserve_grpc.GRPCInferenceServiceStub(channel)

    def _call(self, method, message, deadline: Deadline):
        try:
            return method(message, timeout=self._timeout(deadline), metadata=self.metadata)
        except grpc.RpcError as error:
            raise error_from_rpc(error) from error

    def forecast(self, request: ForecastRequest, deadline: Deadline) -> ForecastResult:
        reply = self._call(self.stub.Forecast, wire_proto.request_message(request), deadline)
        return wire_proto.forecast_result(reply)

    def health(self, deadline: Deadline) -> Health:
        try:
            live = self._call(self.kserve.ServerLive, kserve_pb.ServerLiveRequest(), deadline).live
            ready = live and self._call(self.kserve.ServerReady, kserve_pb.ServerReadyRequest(), deadline).ready
        except ForecastError as error:
            return Health(False, False, str(error))
        return Health(bool(live), bool(ready), "" if ready else "server not ready")

    def models(self, deadline: Deadline) -> list[ModelInfo]:
        reply = self._call(self.stub.ListModels, pb.ListModelsRequest(), deadline)
        return [wire_proto.model_info(m) for m in reply.models]

    def stream_call(self, requests):
        """Open `StreamForecast` on `requests` (an iterator of StreamRequest); the stream helper's hook."""
        return self.stub.StreamForecast(requests, metadata=self.metadata)

    def close(self) -> None:
        self.channel.close()


class AsyncGrpcTransport(_Base):
    """The same calls on a grpc.aio channel."""

    def __init__(self, target: str, token: str | None = None, timeout_s: float = 10.0,
                 channel: grpc.aio.Channel | None = None, credentials: grpc.ChannelCredentials | None = None):
        super().__init__(target, token, timeout_s)
        if channel is None:
            channel = (grpc.aio.secure_channel(target, credentials, options=CHANNEL_OPTIONS) if credentials
                       else grpc.aio.insecure_channel(target, options=CHANNEL_OPTIONS))
        self.channel = channel
        self.stub = pb_grpc.ForecastServiceStub(channel)
        self.kserve = kserve_grpc.GRPCInferenceServiceStub(channel)

    async def _call(self, method, message, deadline: Deadline):
        try:
            return await method(message, timeout=self._timeout(deadline), metadata=self.metadata)
        except grpc.RpcError as error:
            raise error_from_rpc(error) from error

    async def forecast(self, request: ForecastRequest, deadline: Deadline) -> ForecastResult:
        reply = await self._call(self.stub.Forecast, wire_proto.request_message(request), deadline)
        return wire_proto.forecast_result(reply)

    async def health(self, deadline: Deadline) -> Health:
        try:
            live = (await self._call(self.kserve.ServerLive, kserve_pb.ServerLiveRequest(), deadline)).live
            ready = live and (await self._call(self.kserve.ServerReady, kserve_pb.ServerReadyRequest(), deadline)).ready
        except ForecastError as error:
            return Health(False, False, str(error))
        return Health(bool(live), bool(ready), "" if ready else "server not ready")

    async def models(self, deadline: Deadline) -> list[ModelInfo]:
        reply = await self._call(self.stub.ListModels, pb.ListModelsRequest(), deadline)
        return [wire_proto.model_info(m) for m in reply.models]

    def stream_call(self, requests):
        """Open `StreamForecast` on an async iterator of StreamRequest; the stream helper's hook."""
        return self.stub.StreamForecast(requests, metadata=self.metadata)

    async def close(self) -> None:
        await self.channel.close()
