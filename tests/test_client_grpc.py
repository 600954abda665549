"""The client over gRPC against the real server: the same interface and answers as over HTTP,
typed errors with the field, retries through real overload, the bearer token in the metadata, and
the stream helper, including its reconnect after the server is killed and restarted."""

from __future__ import annotations

import asyncio
import sys
import time
from concurrent import futures
from pathlib import Path

import grpc
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "clients" / "python"))

from interact_client import (  # noqa: E402
    NO_RETRY, AsyncForecastClient, ForecastClient, InvalidRequest, JointCandidate, NotFound, Overloaded,
    RetryPolicy,
)
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from interact_client.comad import load_episode  # noqa: E402
from tests.conftest import SNAPSHOT, free_port, needs_snapshot, run_server  # noqa: E402


@pytest.fixture()
def client(server):
    with ForecastClient.grpc(f"127.0.0.1:{server.grpc_port}") as c:
        yield c


def test_health_models_and_forecast_match_http(server, client, comad_window):
    w = comad_window
    assert client.protocol == "grpc"
    health = client.health()
    assert health.live and health.ready
    assert {m.name for m in client.models()} >= {"interact", "interact-marginal"}
    candidates = {"goal": w.robot_goal, "hold": w.robot_history[-1],
                  "home": np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])}
    over_grpc = client.forecast(w.human_history, w.robot_history, candidates, deadline_s=5.0)
    with ForecastClient.http(server.url) as http:
        over_http = http.forecast(w.human_history, w.robot_history, candidates)
    assert over_grpc.ids == over_http.ids and over_grpc.ranking == over_http.ranking
    np.testing.assert_allclose(over_grpc.futures(), over_http.futures(), atol=1e-5)
    for a, b in zip(over_grpc.forecasts, over_http.forecasts):
        assert a.min_clearance_m == pytest.approx(b.min_clearance_m, abs=1e-5)
        assert a.min_clearance_time_s == pytest.approx(b.min_clearance_time_s)


def test_errors_carry_code_and_field(client, comad_window):
    w = comad_window
    with pytest.raises(InvalidRequest) as info:
        client.forecast(w.human_history, w.robot_history, [JointCandidate("bad", [9.0] * 7)])
    assert info.value.field and info.value.field.startswith("candidates[0]")
    with pytest.raises(NotFound):
        client.forecast(w.human_history, w.robot_history, {"a": w.robot_goal}, model="no-such-model")


def test_async_grpc_client(server, comad_window):
    w = comad_window

    async def main():
        async with AsyncForecastClient.grpc(f"127.0.0.1:{server.grpc_port}") as client:
            assert (await client.health()).ready
            assert (await client.models())[0].name
            return await asyncio.gather(*[
                client.forecast(w.human_history, w.robot_history, {"g": w.robot_goal}, model="interact-marginal")
                for _ in range(6)
            ])

    results = asyncio.run(main())
    assert [r.model for r in results] == ["interact-marginal"] * 6


def test_real_overload_over_grpc_is_retried(comad_window):
    w = comad_window
    goals = {f"c{k}": w.robot_goal + 0.01 * k for k in range(64)}

    async def burst(target, retry):
        async with AsyncForecastClient.grpc(target, retry=retry) as client:
            return await asyncio.gather(*[client.forecast(w.human_history, w.robot_history, goals)
                                          for _ in range(24)], return_exceptions=True)

    with run_server(env={"INTERACT_WORKERS": "1", "INTERACT_MAX_QUEUE": "0"}) as srv:
        target = f"127.0.0.1:{srv.grpc_port}"
        refused = asyncio.run(burst(target, NO_RETRY))
        overloaded = [r for r in refused if isinstance(r, Overloaded)]
        assert overloaded and all(o.code == "RESOURCE_EXHAUSTED" for o in overloaded)
        assert all(o.retry_after_s is not None for o in overloaded)
        answered = asyncio.run(burst(target, RetryPolicy(max_attempts=200, initial_backoff_s=0.005, max_backoff_s=0.05)))
    assert not [r for r in answered if isinstance(r, Exception)]
    assert max(r.attempts for r in answered) > 1


def test_bearer_token_travels_as_metadata(comad_window):
    """A tiny real gRPC server that records the metadata of the calls it gets."""
    seen = []

    def forecast(request, context):
        seen.append(dict(context.invocation_metadata()))
        future = pb.Tensor(shape=[15, 9, 3], data=[0.0] * 405)
        return pb.ForecastResponse(model="m", version=1, rate_hz=15, ranking=[c.id for c in request.candidates],
                                   forecasts=[pb.CandidateForecast(id=c.id, human_future=future, min_clearance_m=1.0,
                                                                   min_clearance_time_s=1.0)
                                              for c in request.candidates])

    handler = grpc.method_handlers_generic_handler("interact.v1.ForecastService", {
        "Forecast": grpc.unary_unary_rpc_method_handler(
            forecast, request_deserializer=pb.ForecastRequest.FromString,
            response_serializer=pb.ForecastResponse.SerializeToString),
    })
    fake = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    fake.add_generic_rpc_handlers((handler,))
    port = fake.add_insecure_port("127.0.0.1:0")
    fake.start()
    try:
        with ForecastClient.grpc(f"127.0.0.1:{port}", token="s3cret") as client:
            result = client.forecast(comad_window.human_history, comad_window.robot_history, {"a": comad_window.robot_goal})
    finally:
        fake.stop(0)
    assert result.ids == ("a",) and seen[0]["authorization"] == "Bearer s3cret"


# --- streaming -----------------------------------------------------------------------------------


@needs_snapshot
def test_stream_forecasts_the_snapshot(client):
    episode = load_episode(SNAPSHOT)
    pushed = 150  # 1.25 s at 120 Hz
    with client.stream(candidates={"hold": episode.robot[0]}, max_rate_hz=15) as stream:
        for i in range(pushed):
            stream.push(float(episode.times[i]), episode.human[i], robot_keypoints=episode.robot[i])
        forecast = None
        deadline = time.monotonic() + 10
        while forecast is None and time.monotonic() < deadline:
            update = stream.get(timeout=0.5)
            if update is not None and update.ok:
                forecast = update
    assert forecast is not None, "no forecast from 1.25 s of observations"
    assert forecast.forecast.futures().shape == (1, 15, 9, 3)
    assert forecast.observation_t >= 14 / 15 - 1e-6


@needs_snapshot
def test_stream_push_many_gets_the_forecast_of_single_pushes(client):
    episode = load_episode(SNAPSHOT)
    candidates = {"hold": episode.robot[0]}
    newest = {}
    for how in ("one by one", "eight at a time"):  # every message due a forecast; the newest always gets one
        with client.stream(candidates=candidates) as stream:
            if how == "one by one":
                for i in range(160):
                    stream.push(float(episode.times[i]), episode.human[i], robot_keypoints=episode.robot[i])
            else:
                for a in range(0, 160, 8):
                    stream.push_many(episode.times[a: a + 8], episode.human[a: a + 8], episode.robot[a: a + 8])
            deadline = time.monotonic() + 10
            while how not in newest and time.monotonic() < deadline:
                update = stream.get(timeout=0.5)
                if update is not None and update.ok and update.observation_t == pytest.approx(episode.times[159]):
                    newest[how] = update.forecast.futures()
    assert set(newest) == {"one by one", "eight at a time"}
    np.testing.assert_allclose(newest["eight at a time"], newest["one by one"], atol=1e-5)


@needs_snapshot
def test_stream_resends_history_after_the_server_is_killed(comad_window):
    """Kill the server mid-stream, start a new one on the same port: the helper reconnects and
    re-sends its last second, so the first new observation gets a forecast at once (a bare
    reconnect would answer INSUFFICIENT_HISTORY for another second)."""
    episode = load_episode(SNAPSHOT)
    port = free_port()
    target = f"127.0.0.1:{port}"

    def ok_for(stream, t, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            update = stream.get(timeout=0.5)
            if update is not None and update.ok and update.observation_t >= t - 1e-9:
                return update
        return None

    client = ForecastClient.grpc(target)
    with run_server(args=["--grpc-port", str(port)]) as first:
        stream = client.stream(candidates={"hold": episode.robot[0]}, reconnect_timeout_s=90)
        for i in range(130):
            stream.push(float(episode.times[i]), episode.human[i], robot_keypoints=episode.robot[i])
        assert ok_for(stream, float(episode.times[129]), 15), "no forecast before the drop"
        first.process.kill()  # a crash, not a graceful stop
        first.process.wait(10)
        end = time.monotonic() + 10
        while stream.connected.is_set() and time.monotonic() < end:
            time.sleep(0.05)
        assert not stream.connected.is_set(), "the helper did not notice the drop"
        # observations keep coming while the server is down: they are kept, not lost
        for i in range(130, 140):
            stream.push(float(episode.times[i]), episode.human[i], robot_keypoints=episode.robot[i])
    try:
        with run_server(args=["--grpc-port", str(port)]):
            t = float(episode.times[140])
            stream.push(t, episode.human[140], robot_keypoints=episode.robot[140])
            update = ok_for(stream, t, 60)
            assert update is not None, "no forecast after the reconnect"
            assert stream.reconnects >= 1
            assert update.observation_t == pytest.approx(t)
    finally:
        stream.close()
        client.close()


@needs_snapshot
def test_async_stream_forecasts_and_reconnects():
    """The asyncio stream helper: forecasts, then the same resend-after-restart as the blocking one."""
    episode = load_episode(SNAPSHOT)
    port = free_port()

    async def ok_for(stream, t, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            update = await stream.get(timeout=0.5)
            if update is not None and update.ok and update.observation_t >= t - 1e-9:
                return update
        return None

    async def main():
        async with AsyncForecastClient.grpc(f"127.0.0.1:{port}") as client:
            with run_server(args=["--grpc-port", str(port)]) as first:
                stream = client.stream(candidates={"hold": episode.robot[0]}, max_rate_hz=15, reconnect_timeout_s=90)
                for i in range(130):
                    stream.push(float(episode.times[i]), episode.human[i], robot_keypoints=episode.robot[i])
                before = await ok_for(stream, 1.0, 15)
                first.process.kill()
                first.process.wait(10)
            await asyncio.sleep(0.3)
            with run_server(args=["--grpc-port", str(port)]):
                t = float(episode.times[131])
                for i in range(131, 141):  # 1/12 s of new motion: one of these is due at 15 Hz
                    stream.push(float(episode.times[i]), episode.human[i], robot_keypoints=episode.robot[i])
                after = await ok_for(stream, t, 60)
                await stream.close()
            return before, after, stream.reconnects

    before, after, reconnects = asyncio.run(main())
    assert before is not None and before.forecast.futures().shape == (1, 15, 9, 3)
    assert after is not None and float(episode.times[131]) <= after.observation_t <= float(episode.times[140])
    assert reconnects >= 1


def test_a_forecast_without_a_shape_takes_its_frames_from_the_answers_joints():
    """The answer's joints, not a constant, give the shape of a forecast tensor sent without one."""
    from interact_client import wire_proto

    joints = [f"j{i}" for i in range(4)]
    values = np.arange(5 * len(joints) * 3, dtype=np.float32)
    answer = pb.ForecastResponse(model="m", version=1, rate_hz=10.0, joints=joints, forecasts=[
        pb.CandidateForecast(id="a", human_future=pb.Tensor(data=values))
    ])
    (forecast,) = wire_proto.forecast_result(answer).forecasts
    assert forecast.human_future.shape == (5, 4, 3)
    np.testing.assert_array_equal(forecast.human_future.ravel(), values)
