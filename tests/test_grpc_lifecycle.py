"""The gRPC side's lifetime: UNAVAILABLE and NOT_SERVING until warm-up ends, then SERVING; open
streams ended promptly on shutdown; settings from the environment.

Also the deadline path that needs no timing luck: a call whose deadline is already gone when it is
handled is refused before anything is queued.
"""

from __future__ import annotations

import asyncio
import threading
import time

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from server.config import Settings
from server.errors import DeadlineExceeded
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import run_server


def tensor(array) -> pb.Tensor:
    array = np.asarray(array, dtype=np.float32)
    return pb.Tensor(shape=array.shape, data=array.ravel().tolist())


def request() -> pb.ForecastRequest:
    return pb.ForecastRequest(
        human_history=tensor(np.full((15, 9, 3), 0.5)),
        robot_history=pb.RobotHistory(keypoints=tensor(np.zeros((15, 2, 3)))),
        candidates=[pb.Candidate(id="a", keypoints=tensor(np.zeros((2, 3))))],
    )


def test_unavailable_until_ready_then_serving():
    with run_server(env={"INTERACT_WARMUP_DELAY_S": "4"}, wait="live") as server:
        with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
            grpc.channel_ready_future(channel).result(timeout=30)
            health = health_pb2_grpc.HealthStub(channel)
            stub = pb_grpc.ForecastServiceStub(channel)
            check = health_pb2.HealthCheckRequest(service="interact.v1.ForecastService")
            assert health.Check(check, timeout=5).status == health_pb2.HealthCheckResponse.NOT_SERVING
            with pytest.raises(grpc.RpcError) as error:
                stub.Forecast(request(), timeout=5)
            assert error.value.code() == grpc.StatusCode.UNAVAILABLE
            with pytest.raises(grpc.RpcError) as error:
                list(stub.StreamForecast(iter([pb.StreamRequest()]), timeout=5))
            assert error.value.code() == grpc.StatusCode.UNAVAILABLE

            # Watch sees the switch to SERVING once warm-up ends.
            for reply in health.Watch(check, timeout=30):
                if reply.status == health_pb2.HealthCheckResponse.SERVING:
                    break
            assert stub.Forecast(request(), timeout=10).forecasts[0].id == "a"


def test_shutdown_ends_open_streams_promptly():
    with run_server() as server:
        with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
            stub = pb_grpc.ForecastServiceStub(channel)
            hold = threading.Event()

            def requests():
                yield pb.StreamRequest(observation=pb.Observation(
                    t=0.0, human=tensor(np.zeros((9, 3))), robot_keypoints=tensor(np.zeros((2, 3)))))
                hold.wait(30)

            stream = stub.StreamForecast(requests(), timeout=30)
            assert next(stream).status.code == pb.STREAM_STATUS_INSUFFICIENT_HISTORY
            started = time.monotonic()
            assert server.stop() == 0
            with pytest.raises(grpc.RpcError) as error:
                next(stream)
            hold.set()
        assert error.value.code() == grpc.StatusCode.UNAVAILABLE
        assert time.monotonic() - started < 5.0  # not the full shutdown grace


def test_grpc_settings_come_from_the_environment():
    settings = Settings.from_env(
        {"INTERACT_GRPC_PORT": "50999", "INTERACT_MAX_STREAMS": "5", "INTERACT_STREAM_MAX_GAP_S": "0.3"}
    )
    assert (settings.grpc_host, settings.grpc_port, settings.max_streams, settings.stream_max_gap_s) == (
        "127.0.0.1", 50999, 5, 0.3
    )
    defaults = Settings.from_env({})
    assert (defaults.grpc_port, defaults.max_streams, defaults.stream_max_gap_s) == (50051, 64, 0.5)
    with pytest.raises(ValueError, match="max_streams"):
        Settings.from_env({"INTERACT_MAX_STREAMS": "0"})


class _Gone:
    """A servicer context whose deadline has passed."""

    def time_remaining(self):
        return -0.001

    async def abort(self, code, details="", trailing_metadata=()):
        raise _Aborted(code, details)


class _Aborted(Exception):
    def __init__(self, code, details):
        super().__init__(details)
        self.code = code


class _Service:
    """Stands in for the runtime: counts what reaches it."""

    def __init__(self):
        self.forecasts = 0
        self.failures = []

    async def forecast(self, *args, **kwargs):
        self.forecasts += 1

    def record_failure(self, error, protocol, received):
        self.failures.append((type(error), protocol))


def test_a_deadline_gone_on_arrival_is_refused_before_any_work():
    from server.grpc_api.forecast_service import ForecastServicer

    service = _Service()
    servicer = ForecastServicer.__new__(ForecastServicer)
    servicer.service = service
    started = time.monotonic()
    with pytest.raises(_Aborted) as aborted:
        asyncio.run(servicer.Forecast(request(), _Gone()))
    assert aborted.value.code == grpc.StatusCode.DEADLINE_EXCEEDED
    assert service.forecasts == 0
    assert service.failures == [(DeadlineExceeded, "grpc")]
    assert time.monotonic() - started < 1.0
