"""The gRPC server: every service on one `grpc.aio` server, on the runtime's event loop.

Sharing the loop with uvicorn means one process, one executor, one set of metrics for both
protocols. Health (`grpc.health.v1`) reports SERVING only while the runtime is ready (models loaded
and warmed, not shutting down); reflection lists every service so tools like grpcurl work as is.

One interceptor (`interceptors.py`) gives every call a request id, logs and traces it, checks its
bearer token when authentication is on and refuses inference calls while the server is full; TLS
(and client-certificate checks) come from `server.tls`.
Limits: `grpc_max_receive_bytes` per message, `grpc_max_concurrent_rpcs` calls at once,
`max_streams` forecast streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from grpc_reflection.v1alpha import reflection

from server.auth import TokenSet, open_grpc_services
from server.config import Settings
from server.core import Forecaster
from server.grpc_api.forecast_service import ForecastServicer
from forecast_proto.inference import grpc_predict_v2_pb2, grpc_predict_v2_pb2_grpc
from forecast_proto.interact.v1 import forecast_pb2, forecast_pb2_grpc
from server.grpc_api.interceptors import CallInterceptor
from server.grpc_api.kserve import InferenceServicer
from server.grpc_api.metrics import StreamMetrics

log = logging.getLogger("server.grpc")

SERVICES = (
    forecast_pb2.DESCRIPTOR.services_by_name["ForecastService"].full_name,
    grpc_predict_v2_pb2.DESCRIPTOR.services_by_name["GRPCInferenceService"].full_name,
)
READINESS_POLL_S = 0.05


class GrpcServer:
    """A started gRPC server; `stop()` ends it (health first turns NOT_SERVING)."""

    def __init__(
        self,
        service: Forecaster,
        settings: Settings,
        *,
        tokens: TokenSet | None = None,
        tracer=None,
        tls=None,
        reuse_port: bool = False,
    ):
        self.service = service
        self.settings = settings
        self.port: int | None = None
        self.tls = tls  # server.tls.TlsFiles, or None for a plaintext port
        self.metrics = StreamMetrics(service.metrics.registry)
        self.forecast = ForecastServicer(service, self.metrics)
        self.health = HealthServicer()
        tokens = TokenSet.from_settings(settings) if tokens is None else tokens
        interceptor = CallInterceptor(
            service,
            access_log=settings.access_log,
            tracer=tracer,
            tokens=tokens,
            open_services=open_grpc_services(settings.auth_open_grpc),
        )
        self._server = grpc.aio.server(
            interceptors=[interceptor],
            options=[
                # A port in use is an error, not a second listener; unless several server processes
                # share it on purpose (server.processes).
                ("grpc.so_reuseport", 1 if reuse_port else 0),
                ("grpc.max_receive_message_length", settings.grpc_max_receive),
                # HTTP/2's own bound per connection: calls past it wait in the client, not in the
                # server's memory (the Python server takes calls one by one from gRPC's queue).
                ("grpc.max_concurrent_streams", settings.grpc_concurrent_limit),
            ],
            # Past this many open calls, gRPC refuses new ones (RESOURCE_EXHAUSTED) before any Python
            # runs for them: under heavy overload the refusals must not cost what a call costs.
            maximum_concurrent_rpcs=settings.grpc_concurrent_limit,
        )
        forecast_pb2_grpc.add_ForecastServiceServicer_to_server(self.forecast, self._server)
        grpc_predict_v2_pb2_grpc.add_GRPCInferenceServiceServicer_to_server(InferenceServicer(service), self._server)
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self._server)
        reflection.enable_server_reflection(
            (*SERVICES, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME),
            self._server,
        )
        self._watcher: asyncio.Task | None = None

    async def start(self) -> GrpcServer:
        address = f"{self.settings.grpc_host}:{self.settings.grpc_port}"
        try:
            if self.tls is not None:
                self.port = self._server.add_secure_port(address, self.tls.grpc_credentials())
            else:
                self.port = self._server.add_insecure_port(address)
        except RuntimeError as error:
            raise OSError(f"gRPC cannot bind {address}: {error}") from None
        if not self.port:
            raise OSError(f"gRPC cannot bind {address}")
        await self._set_health(False)
        await self._server.start()
        self._watcher = asyncio.create_task(self._follow_readiness(), name="grpc-health")
        log.info(
            "gRPC listening on %s:%d%s",
            self.settings.grpc_host,
            self.port,
            "" if self.tls is None else (" (TLS, client certificates required)" if self.tls.mutual else " (TLS)"),
        )
        return self

    async def stop(self, grace_s: float | None = None) -> None:
        """Stop taking calls, let running ones finish for up to ``grace_s``, then end."""
        if self._watcher is not None:
            self._watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watcher
        await self.health.enter_graceful_shutdown()
        self.forecast.close_streams()
        await self._server.stop(grace_s)

    async def _set_health(self, serving: bool) -> None:
        status = health_pb2.HealthCheckResponse.SERVING if serving else health_pb2.HealthCheckResponse.NOT_SERVING
        for name in ("", *SERVICES):
            await self.health.set(name, status)

    async def _follow_readiness(self) -> None:
        """Mirror the runtime's readiness into the health service (it changes at warm-up and shutdown)."""
        serving = False
        while True:
            ready = self.service.ready
            if ready != serving:
                serving = ready
                await self._set_health(serving)
            await asyncio.sleep(READINESS_POLL_S)


async def start_grpc_server(service: Forecaster, settings: Settings, **options) -> GrpcServer:
    """Build and start the gRPC server for ``service`` on ``settings.grpc_host:grpc_port``
    (``options``: ``tokens``, ``tracer``, ``tls``, ``reuse_port``, as ``GrpcServer`` takes them)."""
    return await GrpcServer(service, settings, **options).start()
