"""`interact.v1.ForecastService`: the planner's API, on the runtime every protocol shares."""

from __future__ import annotations

import asyncio
import time

import grpc
import orjson

from server.errors import DeadlineExceeded
from server.core import Forecaster
from server.core.checks import MAX_DEADLINE_MS
from server.grpc_api import convert
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from server.grpc_api.metrics import StreamMetrics
from server.grpc_api.status import abort, handle_errors
from server.grpc_api.stream import StreamSession
from server.model_store import ModelVersion


PROTOCOL = "grpc"


def deadline_ms(context: grpc.aio.ServicerContext) -> float | None:
    """The client's remaining time, as the request's ``deadline_ms``; DeadlineExceeded if none is left."""
    remaining = context.time_remaining()
    if remaining is None:
        return None
    if remaining <= 0:
        raise DeadlineExceeded("the call's deadline had passed when it arrived")
    return min(remaining * 1e3, MAX_DEADLINE_MS)


def model_info(entry: ModelVersion, versions: list[int]) -> pb.ModelInfo:
    card = entry.card
    return pb.ModelInfo(
        name=entry.name,
        version=entry.version,
        versions=versions,
        conditional=card.conditional,
        ready=entry.ready,
        description=str(card.document.get("description", "")),
        rate_hz=card.rate_hz,
        history_frames=card.history_frames,
        horizon_frames=card.horizon_frames,
        human_joints=card.human_joints,
        robot_keypoints=card.robot_keypoints,
        card_json=orjson.dumps(card.public()).decode(),
    )


def robot_info(entry: dict) -> pb.RobotInfo:
    """One entry of ``RobotKinematics.listing()`` as its message (limits 0 and unknown without kinematics)."""
    limits = entry["joint_limits_rad"]
    bounds = limits if limits is not None else [(0.0, 0.0)] * len(entry["joints"])
    keypoints = entry["keypoints"]
    return pb.RobotInfo(
        name=entry["name"],
        title=entry["title"],
        is_default=entry["default"],
        dof=len(entry["joints"]),
        joints=[pb.RobotJoint(name=n, lower_rad=lo, upper_rad=up) for n, (lo, up) in zip(entry["joints"], bounds)],
        limits_known=limits is not None,
        base_frame=entry["base_frame"],
        flange_frame=entry["flange_frame"],
        keypoints=pb.RobotKeypoints(names=keypoints["names"], axis=keypoints["axis"], offsets_m=keypoints["offsets_m"]),
        capsules=[
            pb.LinkCapsule(link=c["link"], frame=c["frame"], start=c["from"], end=c["to"], radius_m=c["radius_m"])
            for c in entry["capsules"]
        ],
        sources=entry["sources"],
    )


class ForecastServicer(pb_grpc.ForecastServiceServicer):
    def __init__(self, service: Forecaster, metrics: StreamMetrics):
        self.service = service
        self.metrics = metrics
        self.max_streams = service.settings.max_streams
        self.sessions: set[StreamSession] = set()

    async def Forecast(self, request: pb.ForecastRequest, context: grpc.aio.ServicerContext) -> pb.ForecastResponse:
        received = time.monotonic()
        try:
            query = convert.request_to_query(request, deadline_ms(context))
        except Exception as error:  # counted like any failed request, then answered by its status
            self.service.record_failure(error, PROTOCOL, received)
            await abort(context, error)
        try:
            result = await self.service.forecast(query, protocol=PROTOCOL, received=received)
        except Exception as error:  # recorded by the service
            await abort(context, error, "Forecast")
        return convert.result_to_response(result)

    async def StreamForecast(self, request_iterator, context: grpc.aio.ServicerContext):
        if len(self.sessions) >= self.max_streams:
            self.metrics.refused.inc()
            await context.abort(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"{len(self.sessions)} streams are open; this server takes at most {self.max_streams}",
            )
        try:
            session = StreamSession(self.service, self.metrics, self.service.settings.stream_max_gap_s)
        except Exception as error:
            await abort(context, error)
        self.sessions.add(session)
        self.metrics.open_streams.inc()
        self.service.admission.streams += 1
        reader = asyncio.create_task(session.read(request_iterator), name="stream-reader")
        try:
            async for response in session.responses(reader):
                yield response
            if session.closing:
                await context.abort(grpc.StatusCode.UNAVAILABLE, "server shutting down")
        finally:
            # Runs when the stream ends, fails or is cancelled by a vanished client: nothing is kept.
            reader.cancel()
            self.sessions.discard(session)
            self.metrics.open_streams.dec()
            self.service.admission.streams -= 1

    def close_streams(self) -> None:
        """Ask every open stream to end (shutdown): clients see UNAVAILABLE and can go elsewhere."""
        for session in list(self.sessions):
            session.close()

    @handle_errors
    async def ListModels(self, request: pb.ListModelsRequest, context) -> pb.ListModelsResponse:
        models = []
        for name in self.service.store.names():
            entries = [e for e in self.service.store.versions(name) if e.card is not None]
            ready = [e for e in entries if e.ready]
            shown = ready[-1] if ready else (entries[-1] if entries else None)
            if shown is not None:
                models.append(model_info(shown, [e.version for e in ready]))
        return pb.ListModelsResponse(models=models, default_model=self.service.settings.default_model)

    @handle_errors
    async def GetModel(self, request: pb.GetModelRequest, context) -> pb.ModelInfo:
        entry = self.service.resolve(request.name, convert.version_of(request.version), serving=False)
        return model_info(entry, [e.version for e in self.service.store.versions(entry.name) if e.ready])

    @handle_errors
    async def ListRobots(self, request: pb.ListRobotsRequest, context) -> pb.ListRobotsResponse:
        listing = self.service.robot.listing()
        return pb.ListRobotsResponse(
            robots=[robot_info(entry) for entry in listing["robots"]], default_robot=listing["default_robot"]
        )
