"""The gRPC server: every service on one `grpc.aio` server, on the runtime's event loop.

Sharing the loop with uvicorn means one process, one executor, one set of metrics for both
protocols. Health (`grpc.health.v1`) reports SERVING only while the runtime is ready (models loaded
and warmed, not shutting down); reflection lists every service so tools like grpcurl work as is.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from grpc_reflection.v1alpha import reflection

from server.config import Settings
from server.forecast import ForecastService
from server.grpc_api.forecast_service import ForecastServicer
from server.grpc_api.gen.inference import grpc_predict_v2_pb2, grpc_predict_v2_pb2_grpc
from server.grpc_api.gen.interact.v1 import forecast_pb2, forecast_pb2_grpc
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

    def __init__(self, service: ForecastService, settings: Settings):
        self.service = service
        self.settings = settings
        self.port: int | None = None
        self.metrics = StreamMetrics(service.metrics.registry)
        self.forecast = ForecastServicer(service, self.metrics)
        self.health = HealthServicer()
        self._server = grpc.aio.server(
            options=[
                ("grpc.so_reuseport", 0),  # a port in use is an error, not a second listener
                ("grpc.max_receive_message_length", settings.max_body_bytes),
            ]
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
            self.port = self._server.add_insecure_port(address)
        except RuntimeError as error:
            raise OSError(f"gRPC cannot bind {address}: {error}") from None
        if not self.port:
            raise OSError(f"gRPC cannot bind {address}")
        await self._set_health(False)
        await self._server.start()
        self._watcher = asyncio.create_task(self._follow_readiness(), name="grpc-health")
        log.info("gRPC listening on %s:%d", self.settings.grpc_host, self.port)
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


async def start_grpc_server(service: ForecastService, settings: Settings) -> GrpcServer:
    """Build and start the gRPC server for ``service`` on ``settings.grpc_host:grpc_port``."""
    return await GrpcServer(service, settings).start()
