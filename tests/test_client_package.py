"""The client package stands alone: its vendored stubs match proto/, and importing it pulls in
neither the server, the model code, torch nor ONNX Runtime."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
CLIENT = REPO / "clients" / "python"
sys.path.insert(0, str(CLIENT))

from interact_client import (  # noqa: E402
    ForecastRequest, JointCandidate, KeypointCandidate, Pose, PoseCandidate, RetryPolicy,
)
from interact_client.comad import load_episode  # noqa: E402
from interact_client.errors import Overloaded  # noqa: E402
from interact_client.http_transport import error_from_response, parse_retry_after  # noqa: E402
from tests.conftest import assert_stubs_current  # noqa: E402

SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR"


def test_vendored_stubs_match_the_proto(tmp_path):
    pytest.importorskip("grpc_tools")
    assert_stubs_current(tmp_path / "gen")


def test_import_pulls_in_no_server_model_or_runtime():
    code = (
        "import sys, json; import interact_client, interact_client.cli, interact_client.stream; "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=CLIENT, capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(CLIENT), "PATH": "/usr/bin:/bin"})
    top = set(json.loads(out.stdout))
    assert "interact_client" in top
    assert not top & {"server", "interact", "torch", "onnxruntime", "matplotlib", "fastapi"}, top & {
        "server", "interact", "torch", "onnxruntime", "matplotlib", "fastapi"}


def test_client_sources_do_not_reference_project_packages():
    for path in (CLIENT / "interact_client").rglob("*.py"):
        text = path.read_text()
        for banned in ("from server", "import server", "from interact ", "from interact.", "import interact\n",
                       "import torch", "import onnxruntime"):
            assert banned not in text, f"{path}: {banned!r}"


def test_requests_are_checked_before_they_are_sent():
    human, robot = np.zeros((15, 9, 3)), np.zeros((15, 2, 3))
    request = ForecastRequest.build(human, np.zeros((15, 7)), {
        "kp": np.zeros((2, 3)), "q": np.zeros(7), "pose": Pose((0.5, 0, 0.3)), "pose7": {"position": [0, 0, 1]},
    })
    assert request.robot_history.kind == "joint_positions"
    assert [type(c) for c in request.candidates] == [KeypointCandidate, JointCandidate, PoseCandidate, PoseCandidate]
    with pytest.raises(ValueError, match="human_history"):
        ForecastRequest.build(np.zeros((14, 9, 3)), robot, {"a": np.zeros((2, 3))})
    with pytest.raises(ValueError, match=r"candidates\[a\]"):
        ForecastRequest.build(human, robot, {"a": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="finite"):
        ForecastRequest.build(human, robot, {"a": np.full((2, 3), np.nan)})
    with pytest.raises(ValueError, match="unique"):
        ForecastRequest.build(human, robot, [KeypointCandidate("a", np.zeros((2, 3)))] * 2)
    with pytest.raises(ValueError, match="at least one"):
        ForecastRequest.build(human, robot, {})


def test_backoff_grows_and_honours_retry_after():
    policy = RetryPolicy(initial_backoff_s=0.1, multiplier=2.0, max_backoff_s=0.3, jitter=0.0)
    assert [policy.backoff_s(n) for n in (1, 2, 3, 4)] == pytest.approx([0.1, 0.2, 0.3, 0.3])
    assert policy.backoff_s(1, retry_after_s=0.7) == pytest.approx(0.7)
    assert parse_retry_after("2") == 2.0 and parse_retry_after("0.25") == 0.25 and parse_retry_after(None) is None


def test_server_error_bodies_become_typed_errors():
    import httpx

    overloaded = httpx.Response(503, headers={"Retry-After": "1", "Interact-Status": "RESOURCE_EXHAUSTED"},
                                json={"error": "server overloaded: queue full", "code": "overloaded", "retry_after_ms": 50.0})
    error = error_from_response(overloaded)
    assert isinstance(error, Overloaded) and error.retryable and error.retry_after_s == pytest.approx(0.05)
    invalid = error_from_response(httpx.Response(422, headers={"Interact-Status": "INVALID_ARGUMENT"}, json={
        "error": "human_history: bad", "code": "invalid_input", "field": "human_history", "reason": "bad"}))
    assert invalid.code == "INVALID_ARGUMENT" and invalid.field == "human_history" and not invalid.retryable


@pytest.mark.skipif(not SNAPSHOT.is_dir(), reason="the CoMaD snapshot is not here")
def test_comad_loader_reads_the_snapshot():
    episode = load_episode(SNAPSHOT)
    assert episode.human.shape == (360, 9, 3) and episode.robot.shape == (360, 2, 3)
    assert episode.rate_hz == 120.0
    low = episode.resample(15)
    assert len(low) == 45 and np.array_equal(low.human[1], episode.human[8])
    human, robot = low.window(14)
    assert human.shape == (15, 9, 3) and robot.shape == (15, 2, 3)
    # z-up: the person's back is above the robot's base plane, in metres
    assert 0.5 < float(np.median(episode.human[:, 0, 2])) < 2.5


def test_stream_state_keeps_the_last_second_of_bursts_for_a_reconnect():
    from interact_client.stream import StreamState, observation, observation_burst

    state = StreamState(candidates={"a": np.zeros((2, 3))}, keep_s=1.0)
    times = np.arange(300) / 120
    human = np.arange(300 * 27, dtype=np.float64).reshape(300, 9, 3) / 1e4
    for a in range(0, 300, 8):
        message = state.record_burst(observation_burst(times[a: a + 8], human[a: a + 8], np.zeros((len(times[a: a + 8]), 2, 3))))
        assert list(message.observations.t) == list(times[a: a + 8])
    kept = [o.t for o in state.history]
    assert kept[-1] == pytest.approx(299 / 120) and kept[0] <= kept[-1] - 1.0 < kept[1]
    # a re-opened stream sends them one by one, each with its own values
    first = int(round(kept[0] * 120))
    opening = state.opening()
    np.testing.assert_allclose(opening[1].observation.human.data, human[first].ravel(), atol=1e-6)
    np.testing.assert_allclose(opening[-1].observation.human.data, human[299].ravel(), atol=1e-6)
    with pytest.raises(ValueError, match="not after"):
        state.record_burst(observation_burst([2.0, 2.1], np.zeros((2, 9, 3)), np.zeros((2, 2, 3))))
    with pytest.raises(ValueError, match="increase"):
        observation_burst([3.0, 3.0], np.zeros((2, 9, 3)), np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="robot_keypoints"):
        observation_burst([3.0, 3.1], np.zeros((2, 9, 3)), robot_keypoints=np.zeros((3, 2, 3)))
    assert observation_burst([3.0], np.zeros((1, 9, 3)), np.zeros((1, 7))).HasField("robot_joint_positions")
    assert state.history[-1].t == kept[-1]  # the refused bursts changed nothing
    assert observation(0.0, np.zeros((9, 3)), np.zeros((2, 3))).HasField("robot_keypoints")


def test_stream_state_keeps_a_second_and_hides_what_resending_repeats():
    from forecast_proto.interact.v1 import forecast_pb2 as pb
    from interact_client.stream import StreamState, observation

    state = StreamState(candidates={"a": np.zeros((2, 3))}, max_rate_hz=15, keep_s=1.0)
    for k in range(300):  # 2.5 s at 120 Hz
        state.record(observation(k / 120, np.zeros((9, 3)), np.zeros((2, 3))))
    kept = [o.t for o in state.history]
    assert kept[-1] == pytest.approx(299 / 120)
    assert kept[0] <= kept[-1] - 1.0 < kept[1]  # the whole last second, and the one sample before it
    with pytest.raises(ValueError, match="not after"):
        state.record(observation(1.0, np.zeros((9, 3)), np.zeros(7)))

    opening = state.opening()
    assert opening[0].HasField("settings") and opening[0].HasField("candidate_set")
    assert [m.observation.t for m in opening[1:]] == kept and state.replayed == len(kept) + 1

    def answer(index, t, code=0):
        return pb.StreamResponse(message_index=index, observation_t=t, status=pb.StreamStatus(code=code),
                                 forecast=pb.ForecastResponse(model="m", version=1) if code == 0 else None)

    short = pb.STREAM_STATUS_INSUFFICIENT_HISTORY
    assert state.update(answer(1, kept[0], short)) is None  # the re-sent history filling up again
    assert state.update(answer(len(kept), kept[-1])).ok  # a forecast the caller does not have yet
    assert state.update(answer(len(kept), kept[-1])) is None  # ... and not twice
    fresh = state.update(answer(len(kept) + 1, kept[-1] + 0.01, short))
    assert fresh is not None and fresh.status == "INSUFFICIENT_HISTORY"  # new messages always count
