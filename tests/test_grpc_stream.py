"""StreamForecast against a real server: resampling, latest wins, rate limits, statuses, stream lifetimes."""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time

import grpc
import httpx
import numpy as np
import pytest

from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import REPO, run_server

SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR" / "data.json"
HUMAN_POINTS = [0, 1, 2, 3, 4, 5, 6, 9, 10]
ROBOT_POINTS = [10, 11]
SENSOR_HZ = 120.0
EPOCH = 1000.0  # observation clocks need not start at zero
MAX_STREAMS = 3
Code = pb.StreamStatusCode


@pytest.fixture(scope="module")
def server():
    with run_server(env={"INTERACT_MAX_STREAMS": str(MAX_STREAMS)}) as srv:
        yield srv


@pytest.fixture(scope="module")
def episode():
    """The CoMaD snapshot at its recorded 120 Hz: times [360], human [360, 9, 3], robot keypoints [360, 2, 3]."""
    raw = json.loads(SNAPSHOT.read_text())
    human = np.asarray(raw["Person_1"], np.float64)[:, HUMAN_POINTS]
    robot = np.asarray(raw["Robot"], np.float64)[:, ROBOT_POINTS]
    return EPOCH + np.arange(len(human)) / SENSOR_HZ, human, robot


def tensor(array) -> pb.Tensor:
    array = np.asarray(array, dtype=np.float32)
    return pb.Tensor(shape=array.shape, data=array.ravel().tolist())


def candidates(robot: np.ndarray) -> pb.CandidateSet:
    goals = robot[200] + np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, -0.2, 0.1], [-0.1, 0.1, -0.1]])[:, None]
    return pb.CandidateSet(candidates=[pb.Candidate(id=f"g{i}", keypoints=tensor(g)) for i, g in enumerate(goals)])


def observation(t, human, robot) -> pb.Observation:
    return pb.Observation(t=float(t), human=tensor(human), robot_keypoints=tensor(robot))


def resample(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    """The model's 15 Hz window ending at ``t``, by linear interpolation (independent of the server's)."""
    targets = t - np.arange(14, -1, -1) / 15.0
    flat = values.reshape(len(values), -1)
    return np.stack([np.interp(targets, times, flat[:, c]) for c in range(flat.shape[1])], axis=1).reshape(
        (15,) + values.shape[1:]
    )


async def exchange(port: int, messages, *, timeout: float = 60) -> list[pb.StreamResponse]:
    """Send every message as fast as the stream takes them; return every response."""

    async def requests():
        for message in messages:
            yield message

    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        call = pb_grpc.ForecastServiceStub(channel).StreamForecast(requests(), timeout=timeout)
        return [response async for response in call]


def open_streams(server) -> float:
    text = httpx.get(server.url + "/metrics", timeout=5).text
    return float(re.search(r"^interact_grpc_open_streams (\S+)$", text, re.MULTILINE).group(1))


def wait_for_open_streams(server, value: float, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while open_streams(server) != value:
        assert time.monotonic() < end, f"open streams stayed at {open_streams(server)}, expected {value}"
        time.sleep(0.02)


def by_code(responses) -> dict[int, list[pb.StreamResponse]]:
    out: dict[int, list] = {}
    for r in responses:
        out.setdefault(r.status.code, []).append(r)
    return out


def test_stream_of_the_snapshot_matches_unary_forecasts(server, episode):
    times, human, robot = episode
    cands = candidates(robot)
    messages = [
        pb.StreamRequest(observation=observation(times[i], human[i], robot[i])) for i in range(len(times))
    ]
    messages[0].settings.CopyFrom(pb.StreamSettings(model="interact", max_rate_hz=0))
    messages[0].candidate_set.CopyFrom(cands)
    responses = asyncio.run(exchange(server.grpc_port, messages))
    codes = by_code(responses)
    assert set(codes) == {Code.STREAM_STATUS_INSUFFICIENT_HISTORY, Code.STREAM_STATUS_OK}

    # 15 frames at 15 Hz span 14/15 s: 112 observations at 120 Hz come first.
    short = codes[Code.STREAM_STATUS_INSUFFICIENT_HISTORY]
    assert [r.message_index for r in short] == list(range(112))
    assert all(r.status.field == "observation.t" and "history" in r.status.message for r in short)

    forecasts = codes[Code.STREAM_STATUS_OK]
    indices = [r.message_index for r in forecasts]
    # sent as fast as possible, so the server may skip to newer observations (latest wins), even the
    # first one due; the newest is always answered
    assert indices == sorted(set(indices)) and indices[0] >= 112 and indices[-1] == len(times) - 1
    # Every due observation was either forecast or superseded by a newer one (latest wins).
    assert len(forecasts) + sum(r.skipped for r in forecasts) == len(times) - 112

    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        for response in forecasts:
            i = response.message_index
            assert response.observation_t == times[i]
            window_human = resample(times, human, response.observation_t)
            window_robot = resample(times, robot, response.observation_t)
            # At 120 Hz the 15 Hz samples fall on recorded frames: every 8th, ending at this one.
            np.testing.assert_allclose(window_human, human[i - 8 * np.arange(14, -1, -1)], atol=1e-9)
            unary = stub.Forecast(
                pb.ForecastRequest(
                    model="interact",
                    human_history=tensor(window_human),
                    robot_history=pb.RobotHistory(keypoints=tensor(window_robot)),
                    candidates=cands.candidates,
                ),
                timeout=10,
            )
            streamed = response.forecast
            assert [f.id for f in streamed.forecasts] == ["g0", "g1", "g2", "g3"]
            assert list(streamed.ranking) == list(unary.ranking)
            for ours, theirs in zip(streamed.forecasts, unary.forecasts):
                np.testing.assert_allclose(ours.human_future.data, theirs.human_future.data, atol=1e-5)
                assert ours.min_clearance_m == pytest.approx(theirs.min_clearance_m, abs=1e-5)


class JointSpaceScene:
    """A person in front of an arm that is sent as joint positions, 130 observations at 120 Hz."""

    def __init__(self, n: int = 130):
        self.times = EPOCH + np.arange(n) / SENSOR_HZ  # [n]
        rng = np.random.default_rng(2)
        self.human = (np.array([0.8, 0.0, 1.2]) + 0.1 * rng.standard_normal((1, 9, 3))
                      + 0.1 * np.sin(self.times)[:, None, None])  # [n, 9, 3]
        home = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8])
        self.q = home + 0.2 * np.sin(np.arange(n) / 40.0)[:, None]  # [n, 7]
        self.goal = pb.CandidateSet(candidates=[pb.Candidate(id="home", joint_positions=tensor(home))])

    def messages(self, base: pb.Pose) -> list[pb.StreamRequest]:
        """One observation per message; the first also sets the base pose and the candidates."""
        messages = [
            pb.StreamRequest(observation=pb.Observation(t=t, human=tensor(h), robot_joint_positions=tensor(j)))
            for t, h, j in zip(self.times, self.human, self.q)
        ]
        messages[0].settings.CopyFrom(pb.StreamSettings(robot_base_pose=base))
        messages[0].candidate_set.CopyFrom(self.goal)
        return messages

    def unary(self, server, t: float, base: pb.Pose) -> pb.ForecastResponse:
        """The unary forecast of the window ending at ``t``."""
        with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
            return pb_grpc.ForecastServiceStub(channel).Forecast(
                pb.ForecastRequest(
                    human_history=tensor(resample(self.times, self.human, t)),
                    robot_history=pb.RobotHistory(joint_positions=tensor(resample(self.times, self.q, t))),
                    robot_base_pose=base,
                    candidates=self.goal.candidates,
                ),
                timeout=10,
            )


def test_joint_space_stream_matches_unary(server):
    scene = JointSpaceScene()
    base = pb.Pose(position=[0.0, 0.0, 0.8], quaternion=[0.0, 0.0, 0.0, 1.0])
    forecasts = by_code(asyncio.run(exchange(server.grpc_port, scene.messages(base))))[Code.STREAM_STATUS_OK]
    last = forecasts[-1]
    assert last.message_index == len(scene.times) - 1
    unary = scene.unary(server, last.observation_t, base)
    np.testing.assert_allclose(last.forecast.forecasts[0].human_future.data, unary.forecasts[0].human_future.data, atol=1e-5)


def test_new_settings_apply_to_the_candidates_already_sent(server):
    """Joint-space candidates are keypoints in the base's frame: moving the base moves them. Settings
    under which the stream's candidates no longer fit are refused, and the stream keeps the old ones."""
    scene = JointSpaceScene()
    first = pb.Pose(position=[0.0, 0.0, 0.8], quaternion=[0.0, 0.0, 0.0, 1.0])
    moved = pb.Pose(position=[0.3, 0.1, 0.8], quaternion=[0.0, 0.0, 0.0, 1.0])
    too_far = pb.Pose(position=[99.8, 0.0, 0.0], quaternion=[0.0, 0.0, 0.0, 1.0])  # the arm reaches past 100 m
    messages = scene.messages(first)
    messages.insert(20, pb.StreamRequest(settings=pb.StreamSettings(robot_base_pose=moved)))
    messages.insert(40, pb.StreamRequest(settings=pb.StreamSettings(robot_base_pose=too_far)))
    codes = by_code(asyncio.run(exchange(server.grpc_port, messages)))

    [refused] = codes[Code.STREAM_STATUS_INVALID_ARGUMENT]
    assert refused.message_index == 40
    assert refused.status.field == "candidate_set.candidates[0].joint_positions"
    assert "send a candidate set with them" in refused.status.message
    last = codes[Code.STREAM_STATUS_OK][-1]
    assert last.message_index == len(messages) - 1
    unary = scene.unary(server, last.observation_t, moved)
    np.testing.assert_allclose(last.forecast.forecasts[0].human_future.data, unary.forecasts[0].human_future.data, atol=1e-5)
    before = scene.unary(server, last.observation_t, first)
    assert np.abs(np.subtract(before.forecasts[0].human_future.data, unary.forecasts[0].human_future.data)).max() > 1e-3


def test_output_rate_is_capped_on_the_observation_clock(server, episode):
    times, human, robot = episode
    messages = [pb.StreamRequest(observation=observation(times[i], human[i], robot[i])) for i in range(len(times))]
    messages[0].settings.CopyFrom(pb.StreamSettings(max_rate_hz=10))
    messages[0].candidate_set.CopyFrom(candidates(robot))
    codes = by_code(asyncio.run(exchange(server.grpc_port, messages)))
    # Due every 12th observation (0.1 s at 120 Hz); the window is complete from observation 112 on.
    assert [r.message_index for r in codes[Code.STREAM_STATUS_INSUFFICIENT_HISTORY]] == list(range(0, 112, 12))
    forecasts = codes[Code.STREAM_STATUS_OK]
    assert all(r.message_index % 12 == 0 for r in forecasts)
    assert np.all(np.diff([r.observation_t for r in forecasts]) >= 0.1 - 1e-9)
    assert len(forecasts) + sum(r.skipped for r in forecasts) == len(range(120, len(times), 12))


def test_bad_messages_get_a_status_and_the_stream_goes_on(server, episode):
    times, human, robot = episode
    good = [pb.StreamRequest(observation=observation(times[i], human[i], robot[i])) for i in range(120)]
    good[0].candidate_set.CopyFrom(candidates(robot))
    t_next = times[120]
    bad_candidates = candidates(robot)
    bad_candidates.candidates[1].keypoints.CopyFrom(tensor(np.zeros(5)))
    nan_human = human[120].copy()
    nan_human[2, 1] = np.nan
    no_robot = pb.Observation(t=t_next, human=tensor(human[120]))
    expected = [  # (message, status code, field)
        (pb.StreamRequest(observation=observation(t_next, human[120][:8], robot[120])),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "observation.human"),
        (pb.StreamRequest(observation=observation(t_next, nan_human, robot[120])),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "observation.human[2][1]"),
        (pb.StreamRequest(observation=no_robot), Code.STREAM_STATUS_INVALID_ARGUMENT, "observation"),
        (pb.StreamRequest(observation=observation(times[119], human[120], robot[120])),
         Code.STREAM_STATUS_DUPLICATE_TIMESTAMP, "observation.t"),
        (pb.StreamRequest(observation=observation(times[100], human[120], robot[120])),
         Code.STREAM_STATUS_OUT_OF_ORDER, "observation.t"),
        # Times no clock in seconds reaches (the first found by the hostile campaign): refused, so the
        # stream's later observations in seconds are not older than them.
        (pb.StreamRequest(observation=observation(6.937240272474986e16, human[120], robot[120])),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "observation.t"),
        (pb.StreamRequest(observations=pb.ObservationBurst(
            t=[t_next, 1.7e18], human=tensor(human[120:122]), robot_keypoints=tensor(robot[120:122]))),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.t[1]"),
        (pb.StreamRequest(observation=pb.Observation(t=t_next, human=tensor(human[120]), robot_joint_positions=tensor(np.zeros(7)))),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "observation.robot_joint_positions"),
        (pb.StreamRequest(candidate_set=bad_candidates),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "candidate_set.candidates[1].keypoints"),
        (pb.StreamRequest(candidate_set=pb.CandidateSet()), Code.STREAM_STATUS_INVALID_ARGUMENT, "candidate_set.candidates"),
        (pb.StreamRequest(candidate_set=pb.CandidateSet(candidates=[
            pb.Candidate(id="a", keypoints=pb.Tensor(shape=[-2, 3], data=[0.0] * 6))])),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "candidate_set.candidates[0].keypoints.shape"),
        (pb.StreamRequest(settings=pb.StreamSettings(model="nope")), Code.STREAM_STATUS_NOT_FOUND, "settings.model"),
        (pb.StreamRequest(settings=pb.StreamSettings(max_rate_hz=-1)), Code.STREAM_STATUS_INVALID_ARGUMENT, "settings.max_rate_hz"),
        # One bad part spoils the whole message: its observation must not be taken either.
        (pb.StreamRequest(candidate_set=bad_candidates, observation=observation(t_next, human[120], robot[120])),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "candidate_set.candidates[1].keypoints"),
    ]
    after = [pb.StreamRequest(observation=observation(times[i], human[i], robot[i])) for i in range(120, 140)]
    gap_t = times[139] + 0.7
    gap = [pb.StreamRequest(observation=observation(gap_t, human[140], robot[140]))]
    messages = good + [m for m, _, _ in expected] + after + gap
    responses = asyncio.run(exchange(server.grpc_port, messages))

    by_index: dict[int, list] = {}
    for r in responses:
        by_index.setdefault(r.message_index, []).append(r)
    for offset, (_, code, field) in enumerate(expected):
        (status,) = by_index[len(good) + offset]
        assert (status.status.code, status.status.field) == (code, field), status
        assert status.status.message
    first_after = len(good) + len(expected)
    # The observation that came with a bad candidate set was not taken: sending its time again is fine.
    assert all(r.status.code != Code.STREAM_STATUS_DUPLICATE_TIMESTAMP for r in by_index.get(first_after, []))
    assert any(r.status.code == Code.STREAM_STATUS_OK and r.message_index >= first_after for r in responses)
    gap_codes = [r.status.code for r in by_index[len(messages) - 1]]
    assert gap_codes == [Code.STREAM_STATUS_HISTORY_RESET, Code.STREAM_STATUS_INSUFFICIENT_HISTORY]


def test_cancelled_stream_releases_its_state(server, episode):
    times, human, robot = episode

    async def scenario():
        hold = asyncio.Event()

        async def requests():
            yield pb.StreamRequest(candidate_set=candidates(robot))
            for i in range(130):
                yield pb.StreamRequest(observation=observation(times[i], human[i], robot[i]))
            await hold.wait()  # keep the stream open

        async with grpc.aio.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
            call = pb_grpc.ForecastServiceStub(channel).StreamForecast(requests())
            async for response in call:
                if response.status.code == Code.STREAM_STATUS_OK:
                    break
            assert open_streams(server) == 1
            call.cancel()

    asyncio.run(scenario())
    wait_for_open_streams(server, 0)


CLIENT = """
import sys, time, grpc, numpy as np
from forecast_proto.interact.v1 import forecast_pb2 as pb, forecast_pb2_grpc as pb_grpc
def requests():
    i = 0
    while True:
        yield pb.StreamRequest(observation=pb.Observation(
            t=i / 100, human=pb.Tensor(shape=[9, 3], data=[0.5] * 27), robot_keypoints=pb.Tensor(shape=[2, 3], data=[0.1] * 6)))
        i += 1
        time.sleep(0.01)
channel = grpc.insecure_channel(sys.argv[1])
for response in pb_grpc.ForecastServiceStub(channel).StreamForecast(requests()):
    print("open", flush=True)
"""


def test_vanished_client_leaves_no_state_behind(server):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    client = subprocess.Popen(
        [sys.executable, "-c", CLIENT, f"127.0.0.1:{server.grpc_port}"], stdout=subprocess.PIPE, env=env, cwd=REPO
    )
    try:
        assert client.stdout.readline().strip() == b"open"
        assert open_streams(server) == 1
    finally:
        client.kill()  # no goodbye: the connection just drops
        client.wait(10)
    wait_for_open_streams(server, 0)


def test_streams_over_the_limit_are_refused(server):
    async def scenario():
        async with grpc.aio.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
            stub = pb_grpc.ForecastServiceStub(channel)
            first = pb.StreamRequest(observation=pb.Observation(
                t=0.0, human=tensor(np.zeros((9, 3))), robot_keypoints=tensor(np.zeros((2, 3)))))
            calls = []
            for _ in range(MAX_STREAMS):
                call = stub.StreamForecast()
                await call.write(first)
                assert (await call.read()).status.code == Code.STREAM_STATUS_INSUFFICIENT_HISTORY
                calls.append(call)
            assert open_streams(server) == MAX_STREAMS
            refused = stub.StreamForecast()  # refused at once, before any message
            with pytest.raises(grpc.aio.AioRpcError) as error:
                await refused.read()
            assert error.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            assert str(MAX_STREAMS) in error.value.details()
            # Closing one makes room for another.
            await calls[0].done_writing()
            assert await calls[0].read() == grpc.aio.EOF
            wait_for_open_streams(server, MAX_STREAMS - 1)
            again = stub.StreamForecast()
            await again.write(first)
            assert (await again.read()).status.code == Code.STREAM_STATUS_INSUFFICIENT_HISTORY
            for call in calls[1:] + [again]:
                call.cancel()

    asyncio.run(scenario())
    wait_for_open_streams(server, 0)
