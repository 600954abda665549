"""ObservationBurst against a real server: several observations in one stream message.

A burst is one moment: it is answered at most once, for its newest observation, with the forecast
that the same observations sent one per message give; a bad burst changes nothing.
"""

from __future__ import annotations

import asyncio
import json

import grpc
import numpy as np
import pytest

from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.test_grpc_stream import (
    EPOCH, HUMAN_POINTS, ROBOT_POINTS, SENSOR_HZ, SNAPSHOT, by_code, candidates, exchange, observation, resample,
    tensor,
)

Code = pb.StreamStatusCode
BURST = 8  # 120 Hz in, 15 Hz out: one message per forecast


@pytest.fixture(scope="module")
def episode():
    """The CoMaD snapshot at its recorded 120 Hz: times [360], human [360, 9, 3], robot keypoints [360, 2, 3]."""
    raw = json.loads(SNAPSHOT.read_text())
    human = np.asarray(raw["Person_1"], np.float64)[:, HUMAN_POINTS]
    robot = np.asarray(raw["Robot"], np.float64)[:, ROBOT_POINTS]
    return EPOCH + np.arange(len(human)) / SENSOR_HZ, human, robot


def burst(times, human, robot) -> pb.StreamRequest:
    return pb.StreamRequest(observations=pb.ObservationBurst(t=list(map(float, times)), human=tensor(human),
                                                             robot_keypoints=tensor(robot)))


def assert_forecast_of_the_recording(port: int, cands: pb.CandidateSet, episode, response: pb.StreamResponse) -> None:
    """The streamed forecast is the unary one of the recording's own 15 Hz window ending at its time."""
    times, human, robot = episode
    t = response.observation_t
    with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
        expected = pb_grpc.ForecastServiceStub(channel).Forecast(
            pb.ForecastRequest(model="interact", human_history=tensor(resample(times, human, t)),
                               robot_history=pb.RobotHistory(keypoints=tensor(resample(times, robot, t))),
                               candidates=cands.candidates),
            timeout=10,
        )
    assert list(response.forecast.ranking) == list(expected.ranking)
    for ours, theirs in zip(response.forecast.forecasts, expected.forecasts, strict=True):
        np.testing.assert_allclose(ours.human_future.data, theirs.human_future.data, atol=1e-5)


def test_a_stream_of_bursts_forecasts_each_newest_observation_as_unary_calls_do(server, episode):
    times, human, robot = episode
    cands = candidates(robot)
    starts = range(0, len(times), BURST)
    messages = [burst(times[a: a + BURST], human[a: a + BURST], robot[a: a + BURST]) for a in starts]
    messages[0].settings.CopyFrom(pb.StreamSettings(model="interact", max_rate_hz=15))
    messages[0].candidate_set.CopyFrom(cands)
    responses = asyncio.run(exchange(server.grpc_port, messages))
    codes = by_code(responses)
    assert set(codes) == {Code.STREAM_STATUS_INSUFFICIENT_HISTORY, Code.STREAM_STATUS_OK}

    # 14/15 s of history is 112 observations at 120 Hz past the first: bursts 0..13 end before it.
    short = codes[Code.STREAM_STATUS_INSUFFICIENT_HISTORY]
    assert [r.message_index for r in short] == list(range(14))
    assert all(r.status.field == "observations.t" for r in short)
    assert [r.observation_t for r in short] == [times[a + BURST - 1] for a in starts][:14]

    forecasts = codes[Code.STREAM_STATUS_OK]
    # One answer per burst at most, for its newest observation; sent as fast as the stream takes
    # them, the server may skip bursts (latest wins), never the last one.
    indices = [r.message_index for r in forecasts]
    assert indices == sorted(set(indices)) and indices[-1] == len(messages) - 1
    assert len(forecasts) + sum(r.skipped for r in forecasts) == len(messages) - 14
    for response in forecasts:
        assert response.observation_t == times[response.message_index * BURST + BURST - 1]
        assert_forecast_of_the_recording(server.grpc_port, cands, episode, response)


def test_bursts_and_single_observations_mix_in_one_stream(server, episode):
    times, human, robot = episode
    cands = candidates(robot)
    # 0..119 one by one, 120..239 in one burst, 240..359 one by one again; a forecast for every message
    messages = [pb.StreamRequest(observation=observation(times[i], human[i], robot[i])) for i in range(120)]
    messages.append(burst(times[120:240], human[120:240], robot[120:240]))
    messages += [pb.StreamRequest(observation=observation(times[i], human[i], robot[i])) for i in range(240, 360)]
    messages[0].settings.CopyFrom(pb.StreamSettings(model="interact"))
    messages[0].candidate_set.CopyFrom(cands)
    responses = asyncio.run(exchange(server.grpc_port, messages))
    answered = {r.message_index: r for r in responses if r.status.code == Code.STREAM_STATUS_OK}
    # Every message from the 113th on is due (no rate cap): answered, or superseded (latest wins).
    assert len(answered) + sum(r.skipped for r in answered.values()) == len(messages) - 112
    assert max(answered) == len(messages) - 1
    if 120 in answered:  # the burst, answered for its newest observation
        assert answered[120].observation_t == times[239]
    assert not [r for r in responses if r.status.code not in (Code.STREAM_STATUS_OK, Code.STREAM_STATUS_INSUFFICIENT_HISTORY)]


def test_bad_bursts_get_a_status_naming_the_field_and_change_nothing(server, episode):
    times, human, robot = episode
    cands = candidates(robot)
    good = [burst(times[a: a + BURST], human[a: a + BURST], robot[a: a + BURST]) for a in range(0, 160, BURST)]
    good[0].settings.CopyFrom(pb.StreamSettings(model="interact", max_rate_hz=15))
    good[0].candidate_set.CopyFrom(cands)
    t, h, r = times[160:168], human[160:168], robot[160:168]
    nan = h.copy()
    nan[3, 2, 1] = np.nan
    both = burst(t, h, r)
    both.observation.CopyFrom(observation(times[170], human[170], robot[170]))
    joints = pb.StreamRequest(observations=pb.ObservationBurst(t=list(t), human=tensor(h),
                                                               robot_joint_positions=tensor(np.zeros((8, 7)))))
    expected = [  # (message, status code, field)
        (burst([], np.zeros((0, 9, 3)), np.zeros((0, 2, 3))), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.t"),
        (burst(t[::-1], h, r), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.t"),
        (burst(np.r_[t[:4], t[4:] + 1.0], h, r), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.t"),  # a gap
        (burst(t, h[:, :8], r), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.human[0]"),
        (burst(t, h[:7], r), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.human"),
        (burst(t, nan, r), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.human[3][2][1]"),
        (burst(t, h, r[:, :1]), Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.robot_keypoints[0]"),
        (pb.StreamRequest(observations=pb.ObservationBurst(t=list(t), human=tensor(h))),
         Code.STREAM_STATUS_INVALID_ARGUMENT, "observations"),
        (joints, Code.STREAM_STATUS_INVALID_ARGUMENT, "observations.robot_joint_positions"),
        (both, Code.STREAM_STATUS_INVALID_ARGUMENT, "observations"),
        (burst(times[159:167], human[159:167], robot[159:167]), Code.STREAM_STATUS_DUPLICATE_TIMESTAMP, "observations.t"),
        (burst(times[100:108], human[100:108], robot[100:108]), Code.STREAM_STATUS_OUT_OF_ORDER, "observations.t"),
    ]
    after = [burst(times[a: a + BURST], human[a: a + BURST], robot[a: a + BURST]) for a in range(160, 200, BURST)]
    gap = burst(times[199] + 0.7 + np.arange(8) / SENSOR_HZ, human[200:208], robot[200:208])
    messages = good + [m for m, _, _ in expected] + after + [gap]
    responses = asyncio.run(exchange(server.grpc_port, messages))

    by_index: dict[int, list] = {}
    for response in responses:
        by_index.setdefault(response.message_index, []).append(response)
    for offset, (_, code, field) in enumerate(expected):
        (status,) = by_index[len(good) + offset]
        assert (status.status.code, status.status.field) == (code, field), status
        assert status.status.message
    # None of the bad bursts was taken: the good ones after them (times 160..199) are neither
    # duplicates nor out of order, and the last one's forecast is that of the recording's own window
    # (sent as fast as the stream takes them, the ones before may be superseded: latest wins).
    first_after, last_after = len(good) + len(expected), len(good) + len(expected) + len(after) - 1
    for index in range(first_after, last_after + 1):
        assert [r.status.code for r in by_index.get(index, [])] in ([], [Code.STREAM_STATUS_OK])
    (ours,) = by_index[last_after]
    assert ours.observation_t == times[199]
    assert_forecast_of_the_recording(server.grpc_port, cands, episode, ours)
    gap_statuses = [(r.status.code, r.status.field) for r in by_index[len(messages) - 1]]
    assert gap_statuses == [(Code.STREAM_STATUS_HISTORY_RESET, "observations.t"),
                            (Code.STREAM_STATUS_INSUFFICIENT_HISTORY, "observations.t")]


def test_lost_markers_inside_a_burst_are_filled(server, episode):
    times, human, robot = episode
    cands = candidates(robot)
    lost = human.copy()
    lost[330:340, 6] = 0.0  # the right wrist lost for 1/12 s, in the last bursts
    results = []
    for history in (human, lost):
        messages = [burst(times[a: a + BURST], history[a: a + BURST], robot[a: a + BURST]) for a in range(0, 360, BURST)]
        messages[0].settings.CopyFrom(pb.StreamSettings(model="interact", max_rate_hz=15))
        messages[0].candidate_set.CopyFrom(cands)
        responses = asyncio.run(exchange(server.grpc_port, messages))
        last = [r for r in responses if r.status.code == Code.STREAM_STATUS_OK and r.message_index == len(messages) - 1]
        results.append(last[0].forecast)
    intact, filled = results
    assert intact.filled_points == 0 and filled.filled_points > 0
    gap = np.abs(np.asarray(intact.forecasts[0].human_future.data) - np.asarray(filled.forecasts[0].human_future.data))
    assert gap.max() < 0.03
