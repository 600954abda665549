"""Lost markers ([0, 0, 0], as CoMaD and most mocap exports write them) are filled before the model runs.

The unit tests pin down the fill; the others send a real CoMaD window with lost points to a real
server over HTTP, gRPC, a gRPC stream and the client package, and check that the forecast is the one
of the window filled by hand and within centimetres of the tracked window's, that the answer counts
what was filled, and that a joint never tracked is refused with its name.
"""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "clients" / "python"))

from interact_client import ForecastClient  # noqa: E402
from server.core import lost_points  # noqa: E402
from server.errors import InvalidInput  # noqa: E402
from tests.conftest import HR_HUMAN_INDICES, ROBOT_KEYPOINT_INDICES, SNAPSHOT_EPISODE, metric, needs_snapshot  # noqa: E402
from tests.test_grpc_stream import exchange, observation  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc  # noqa: E402

JOINTS = ("BackTop", "LShoulderBack", "RShoulderBack", "LElbowOut", "RElbowOut", "LWristOut", "RWristOut",
          "LHandOut", "RHandOut")


def test_a_lost_point_takes_its_tracked_neighbours_and_is_held_at_the_ends():
    points = np.stack([np.arange(6.0)[:, None] * [1.0, 2.0, 3.0] + 1.0] * 2, axis=1).astype(np.float32)  # [6, 2, 3]
    lost = points.copy()
    lost[[0, 2, 3, 5], 1] = 0.0  # point 1 lost in frames 0, 2, 3 and 5: tracked in 1 and 4
    filled, count = lost_points.fill(lost, "human_history", JOINTS)
    assert count == 4
    assert np.array_equal(filled[:, 0], points[:, 0])  # the tracked point is untouched
    assert np.allclose(filled[[1, 2, 3, 4], 1], points[[1, 2, 3, 4], 1])  # linear in between: exact here
    assert np.allclose(filled[0, 1], points[1, 1]) and np.allclose(filled[5, 1], points[4, 1])  # held at the ends
    assert np.array_equal(lost[0, 1], [0, 0, 0])  # the caller's array is not changed


def test_a_window_with_nothing_lost_is_passed_through_as_it_is():
    points = np.random.default_rng(0).normal(size=(15, 9, 3)).astype(np.float32)
    points[3, 2, 1] = 0.0  # one coordinate at exactly 0 is not a lost point
    filled, count = lost_points.fill(points, "human_history", JOINTS)
    assert filled is points and count == 0


def test_a_joint_lost_in_every_frame_is_refused_by_name_and_a_robot_keypoint_is_kept():
    points = np.ones((15, 9, 3), np.float32)
    points[:, 5] = 0.0
    with pytest.raises(InvalidInput) as refused:
        lost_points.fill(points, "human_history", JOINTS)
    assert refused.value.field == "human_history" and "point 5 (LWristOut)" in refused.value.reason
    robot = np.ones((15, 2, 3), np.float32)
    robot[:, 1] = 0.0  # a robot keypoint at the origin all along: a robot standing there
    robot[4, 0] = 0.0
    kept, count = lost_points.fill(robot, "robot_history.keypoints", ("a", "b"), required=False)
    assert count == 1 and np.array_equal(kept[:, 1], np.zeros((15, 3))) and np.allclose(kept[4, 0], 1.0)


def test_a_stream_fills_in_time_between_observations_at_uneven_times():
    times = np.array([0.0, 0.01, 0.05, 0.06])
    points = np.stack([times * 2.0 + 1.0] * 3, axis=-1)[:, None]  # [4, 1, 3], moving at 2 m/s
    lost = points.copy()
    lost[1:3] = 0.0
    filled, count = lost_points.interpolate(lost, times)
    assert count == 2 and np.allclose(filled, points)  # linear in time, not in frame index


# --- a real server --------------------------------------------------------------------------------


def _lose(window, frames_points):
    human = window.human_history.copy()
    for frame, point in frames_points:
        human[frame, point] = 0.0
    return human


def _document(human, window):
    return {
        "human_history": human.tolist(),
        "robot_history": {"keypoints": window.robot_history.tolist()},
        "candidates": [{"id": "recorded", "keypoints": window.robot_goal.tolist()}],
    }


@needs_snapshot
def test_http_fills_lost_points_and_says_how_many(server, comad_window):
    # a wrist lost for two middle frames (filled linearly) and a hand lost in the last frame (held)
    lost = [(6, 5), (7, 5), (14, 8)]
    human = _lose(comad_window, lost)
    tracked = httpx.post(server.url + "/v1/forecast", json=_document(comad_window.human_history, comad_window)).json()
    before = metric(server, "interact_lost_points_filled_total", protocol="http")
    answer = httpx.post(server.url + "/v1/forecast", json=_document(human, comad_window))
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert tracked["filled_points"] == 0 and body["filled_points"] == 3
    assert metric(server, "interact_lost_points_filled_total", protocol="http") == before + 3
    # the same forecast as the fill done by hand; a few cm from the tracked window's, not metres
    by_hand, _ = lost_points.fill(human, "human_history", JOINTS)
    expected = httpx.post(server.url + "/v1/forecast", json=_document(by_hand, comad_window)).json()
    future = np.asarray(body["forecasts"][0]["human_future"])
    assert np.allclose(future, expected["forecasts"][0]["human_future"], atol=1e-5)
    gap = np.linalg.norm(future - np.asarray(tracked["forecasts"][0]["human_future"]), axis=-1).max()
    assert gap < 0.1, gap
    sent_as_is = np.linalg.norm(human[-1, 8])  # the hand the model would have started from: the origin
    assert sent_as_is == 0.0 and np.linalg.norm(future[0, 8] - comad_window.human_history[-1, 8]) < 0.1


@needs_snapshot
def test_http_refuses_a_joint_lost_in_every_frame_and_counts_nothing(server, comad_window):
    human = comad_window.human_history.copy()
    human[:, 6] = 0.0
    before = metric(server, "interact_lost_points_filled_total", protocol="http")
    refused = httpx.post(server.url + "/v1/forecast", json=_document(human, comad_window))
    assert refused.status_code == 422
    assert refused.json()["field"] == "human_history" and "RWristOut" in refused.json()["reason"]
    assert metric(server, "interact_lost_points_filled_total", protocol="http") == before


def _tensor(a) -> pb.Tensor:
    a = np.asarray(a, np.float32)
    return pb.Tensor(shape=a.shape, data=a.ravel().tolist())


@needs_snapshot
def test_grpc_fills_lost_points_as_http_does(server, channel, comad_window):
    human = _lose(comad_window, [(3, 0), (14, 7)])
    stub = pb_grpc.ForecastServiceStub(channel)
    reply = stub.Forecast(pb.ForecastRequest(
        human_history=_tensor(human), robot_history=pb.RobotHistory(keypoints=_tensor(comad_window.robot_history)),
        candidates=[pb.Candidate(id="recorded", keypoints=_tensor(comad_window.robot_goal))],
    ), timeout=10)
    assert reply.filled_points == 2
    over_http = httpx.post(server.url + "/v1/forecast", json=_document(human, comad_window)).json()
    future = np.asarray(reply.forecasts[0].human_future.data, np.float32).reshape(15, 9, 3)
    assert np.allclose(future, over_http["forecasts"][0]["human_future"], atol=1e-5)
    lost_always = comad_window.human_history.copy()
    lost_always[:, 2] = 0.0
    with pytest.raises(grpc.RpcError) as refused:
        stub.Forecast(pb.ForecastRequest(
            human_history=_tensor(lost_always),
            robot_history=pb.RobotHistory(keypoints=_tensor(comad_window.robot_history)),
            candidates=[pb.Candidate(id="recorded", keypoints=_tensor(comad_window.robot_goal))],
        ), timeout=10)
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "RShoulderBack" in refused.value.details()


@needs_snapshot
def test_a_stream_fills_lost_points_before_its_forecast(server):
    raw = json.loads(SNAPSHOT_EPISODE.read_text())
    human = np.asarray(raw["Person_1"], np.float64)[:130, HR_HUMAN_INDICES]
    robot = np.asarray(raw["Robot"], np.float64)[:130, ROBOT_KEYPOINT_INDICES]
    times = 50.0 + np.arange(len(human)) / 120.0
    goal = pb.CandidateSet(candidates=[pb.Candidate(id="recorded", keypoints=_tensor(robot[-1]))])

    def last_forecast(people) -> pb.StreamResponse:
        messages = [pb.StreamRequest(observation=observation(t, h, r)) for t, h, r in zip(times, people, robot)]
        messages[0].candidate_set.CopyFrom(goal)
        answered = [r for r in asyncio.run(exchange(server.grpc_port, messages))
                    if r.status.code == pb.StreamStatusCode.STREAM_STATUS_OK]
        assert answered and answered[-1].message_index == len(times) - 1  # the newest is always answered
        return answered[-1]

    lost = human.copy()
    lost[60:72, 5] = 0.0  # a wrist out of view for 0.1 s inside the window
    lost[-1, 8] = 0.0  # and a hand in the newest observation
    tracked, filled = last_forecast(human), last_forecast(lost)
    assert tracked.forecast.filled_points == 0 and filled.forecast.filled_points >= 2
    a, b = (np.asarray(r.forecast.forecasts[0].human_future.data).reshape(15, 9, 3) for r in (tracked, filled))
    assert np.linalg.norm(a - b, axis=-1).max() < 0.03  # a hand lost "now" is held from 1/120 s before

    never = human.copy()
    never[:, 3] = 0.0  # an elbow never seen
    messages = [pb.StreamRequest(observation=observation(t, h, r)) for t, h, r in zip(times, never, robot)]
    messages[0].candidate_set.CopyFrom(goal)
    statuses = {r.status.code: r.status for r in asyncio.run(exchange(server.grpc_port, messages))}
    refused = statuses[pb.StreamStatusCode.STREAM_STATUS_INVALID_ARGUMENT]
    assert pb.StreamStatusCode.STREAM_STATUS_OK not in statuses
    assert refused.field == "observation.human" and "LElbowOut" in refused.message


@needs_snapshot
def test_the_client_package_reports_what_was_filled(server, comad_window):
    human = _lose(comad_window, [(2, 4), (14, 4)])
    goals = {"recorded": comad_window.robot_goal}
    for client in (ForecastClient.http(server.url), ForecastClient.http(server.url, compact=True),
                   ForecastClient.grpc(f"127.0.0.1:{server.grpc_port}")):
        with client:
            assert client.forecast(human, comad_window.robot_history, goals).filled_points == 2
            assert client.forecast(comad_window.human_history, comad_window.robot_history, goals).filled_points == 0
