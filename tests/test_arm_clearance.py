"""Whole-arm clearance: a candidate whose end effector stays far from the person while its elbow sweeps
through the person's wrist. The keypoints' clearance calls it safe; the arm's clearance, checked here
against an independent computation from Pinocchio's frames and the description's capsules, calls it
unsafe and ranks it last. The same answer over HTTP, gRPC unary and a stream; bad robot input is a
422 / INVALID_ARGUMENT naming the field."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import grpc
import httpx
import numpy as np
import pinocchio as pin
import pytest

from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import run_server

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "clients" / "python"))  # the client package, as its own tests import it
FR3 = REPO / "server" / "robots" / "fr3"
FIXTURE_ROBOTS = Path(__file__).resolve().parent / "fixtures" / "robots"

# The robot stands on a table (base 0.8 m up) at Franka's ready pose; a person stands still behind it
# and to its left, right wrist low. "sweep" turns the arm towards them: its elbow (panda_link4) passes
# through the wrist about two thirds of the way while the gripper stays over half a metre from every joint.
BASE = {"position": [0.0, 0.0, 0.8], "quaternion": [0.0, 0.0, 0.0, 1.0]}
READY = [0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4]
SWEEP = [-0.99, -1.658, 1.316, -2.992, 1.291, 2.747, 1.603]
AWAY = [0.6, -0.5, 0.0, -2.2, 0.0, 1.8, 0.785]
PERSON = np.array([
    [-0.544, 0.195, 0.95], [-0.672, 0.068, 0.9], [-0.416, 0.321, 0.9], [-0.686, -0.017, 0.65],
    [-0.331, 0.335, 0.65], [-0.616, -0.088, 0.45], [-0.26, 0.264, 0.45], [-0.581, -0.123, 0.38],
    [-0.225, 0.228, 0.38],
]) + [0.0, 0.0, 0.8]
MARGIN_M = 0.15


@pytest.fixture(scope="module")
def server():
    with run_server(env={"INTERACT_ROBOT_PATHS": str(FIXTURE_ROBOTS)}) as srv:
        yield srv


@pytest.fixture(scope="module")
def stub(channel):
    return pb_grpc.ForecastServiceStub(channel)


def document(**extra) -> dict:
    return {
        "human_history": np.repeat(PERSON[None], 15, axis=0).tolist(),
        "robot_history": {"joint_positions": [READY] * 15},
        "robot_base_pose": BASE,
        "candidates": [
            {"id": "sweep", "joint_positions": SWEEP},
            {"id": "stay", "joint_positions": READY},
            {"id": "away", "joint_positions": AWAY},
        ],
        "safety_margin_m": MARGIN_M,
        **extra,
    }


def independent_arm_clearance(human_future: np.ndarray, last, goal, robot_dir: Path = FR3, base=BASE):
    """min over frames, capsules and joints of |p - segment| - radius, from Pinocchio's frame placements
    and the description file, one configuration and one point at a time: (metres, seconds, link, joint)."""
    description = json.loads((robot_dir / "robot.json").read_text())
    model = pin.buildModelFromUrdf(str(robot_dir / description["urdf"]))
    data = model.createData()
    x, y, z, w = base["quaternion"]
    world = pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.asarray(base["position"], float))
    last, goal = np.asarray(last, float), np.asarray(goal, float)
    best = (np.inf, None, None, None)
    horizon = len(human_future)
    for h in range(horizon):
        pin.framesForwardKinematics(model, data, last + (h + 1) / horizon * (goal - last))
        for capsule in description["capsules"]:
            placement = world * data.oMf[model.getFrameId(capsule["frame"])]
            a, b = placement.act(np.array(capsule["from"], float)), placement.act(np.array(capsule["to"], float))
            for j, point in enumerate(np.asarray(human_future[h], float)):
                t = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
                distance = np.linalg.norm(point - (a + t * (b - a))) - capsule["radius_m"]
                if distance < best[0]:
                    best = (distance, (h + 1) / 15.0, capsule["link"], j)
    return best


def test_elbow_through_the_wrist_is_unsafe_though_the_gripper_stays_far(server):
    response = httpx.post(server.url + "/v1/forecast", json=document(), timeout=30)
    assert response.status_code == 200, response.text
    body = response.json()
    forecasts = {f["id"]: f for f in body["forecasts"]}
    sweep = forecasts["sweep"]
    # the keypoints' straight line stays far from the person: by that measure sweep is the safest goal
    assert sweep["min_clearance_m"] > MARGIN_M
    assert sweep["min_clearance_m"] >= max(f["min_clearance_m"] for f in forecasts.values()) - 1e-9
    # the arm's elbow passes within 5 cm of the forecast wrist
    assert sweep["arm_min_clearance_m"] < 0.05
    assert sweep["arm_closest_link"] == "panda_link4"
    assert sweep["unsafe"] is True
    assert forecasts["stay"]["unsafe"] is False and forecasts["stay"]["arm_min_clearance_m"] > MARGIN_M
    assert body["ranking"][-1] == "sweep"
    assert body["robot"] == "fr3"

    future = np.asarray(sweep["human_future"])
    distance, when, link, joint = independent_arm_clearance(future, READY, SWEEP)
    assert sweep["arm_min_clearance_m"] == pytest.approx(distance, abs=1e-3)
    assert sweep["arm_min_clearance_time_s"] == pytest.approx(when)
    assert link == "panda_link4" and body["joints"][joint] in ("RWristOut", "RHandOut")
    for cid, goal in (("stay", READY), ("away", AWAY)):
        expected = independent_arm_clearance(np.asarray(forecasts[cid]["human_future"]), READY, goal)
        assert forecasts[cid]["arm_min_clearance_m"] == pytest.approx(expected[0], abs=1e-3)
        assert forecasts[cid]["arm_closest_link"] == expected[2]


def test_keypoint_input_leaves_the_arm_unknown(server):
    from server.kinematics import FrankaKinematics

    base = (BASE["position"], BASE["quaternion"])
    keypoints = FrankaKinematics("fr3").keypoints_from_joints([READY] * 15, base)
    body = httpx.post(
        server.url + "/v1/forecast",
        json=document(robot_history={"keypoints": keypoints.tolist()}),
        timeout=30,
    ).json()
    for forecast in body["forecasts"]:
        assert forecast["arm_min_clearance_m"] is None and forecast["arm_closest_link"] is None
        assert forecast["arm_min_clearance_time_s"] is None
        assert forecast["unsafe"] == (forecast["min_clearance_m"] < MARGIN_M)
    # without a margin nothing is marked either way
    plain = httpx.post(server.url + "/v1/forecast", json={**document(), "safety_margin_m": None}, timeout=30).json()
    assert all(f["unsafe"] is None for f in plain["forecasts"])


def test_ee_pose_candidate_is_solved_from_the_last_joints(server):
    from server.kinematics import FrankaKinematics

    kinematics = FrankaKinematics("fr3")
    position, quaternion = kinematics.flange_pose_from_joints(AWAY)  # base frame
    pose = {"position": position[0].tolist(), "quaternion": quaternion[0].tolist()}
    body = httpx.post(
        server.url + "/v1/forecast",
        json=document(candidates=[{"id": "pose", "ee_pose": pose}, {"id": "joints", "joint_positions": AWAY}]),
        timeout=30,
    ).json()
    by_pose, by_joints = body["forecasts"]
    assert by_pose["arm_min_clearance_m"] is not None and by_pose["arm_closest_link"] is not None
    np.testing.assert_allclose(by_pose["human_future"], by_joints["human_future"], atol=1e-4)


@pytest.mark.parametrize(
    "change, field, words",
    [
        ({"candidates": [{"id": "a", "joint_positions": [0, 0, 0, 0.5, 0, 1.0, 0]}]}, "candidates[0].joint_positions[3]", "limits"),
        ({"robot_history": {"joint_positions": [[0, 0, 0, -1, 0, 5.0, 0]] * 15}}, "robot_history.joint_positions[0][5]", "limits"),
        ({"candidates": [{"id": "a", "joint_positions": READY},
                         {"id": "far", "ee_pose": {"position": [2.0, 0, 0.5], "quaternion": [1, 0, 0, 0]}}]},
         "candidates[1].ee_pose", "out of reach"),
        ({"robot": "kuka"}, "robot", "unknown robot"),
        ({"robot": 3}, "robot", "string"),
        ({"safety_margin_m": -0.1}, "safety_margin_m", "positive"),
        ({"safety_margin_m": "near"}, "safety_margin_m", "positive"),
        ({"robot": "ur5e"}, "robot_history.joint_positions[0]", "expected 6 joint positions"),
    ],
)
def test_bad_robot_input_names_the_field(server, stub, change, field, words):
    response = httpx.post(server.url + "/v1/forecast", json=document(**change), timeout=30)
    assert response.status_code == 422, response.text
    error = response.json()
    assert error["field"] == field and words in error["reason"], error


# --- gRPC: unary and stream -------------------------------------------------------------------------


def tensor(array) -> pb.Tensor:
    array = np.asarray(array, dtype=np.float32)
    return pb.Tensor(shape=array.shape, data=array.ravel().tolist())


GOALS = {"sweep": SWEEP, "stay": READY, "away": AWAY}


def grpc_request(**extra) -> pb.ForecastRequest:
    return pb.ForecastRequest(
        human_history=tensor(np.repeat(PERSON[None], 15, axis=0)),
        robot_history=pb.RobotHistory(joint_positions=tensor([READY] * 15)),
        robot_base_pose=pb.Pose(**BASE),
        candidates=[pb.Candidate(id=cid, joint_positions=tensor(q)) for cid, q in GOALS.items()],
        safety_margin_m=MARGIN_M,
        **extra,
    )


def stream_messages(settings: pb.StreamSettings, frames: int = 20) -> list[pb.StreamRequest]:
    """A still scene observed at 15 Hz; the first message carries the settings and the candidates."""
    messages = [
        pb.StreamRequest(observation=pb.Observation(t=100.0 + i / 15.0, human=tensor(PERSON), robot_joint_positions=tensor(READY)))
        for i in range(frames)
    ]
    messages[0].settings.CopyFrom(settings)
    messages[0].candidate_set.CopyFrom(
        pb.CandidateSet(candidates=[pb.Candidate(id=cid, joint_positions=tensor(q)) for cid, q in GOALS.items()])
    )
    return messages


def assert_same_answer(answer: pb.ForecastResponse, body: dict) -> None:
    assert list(answer.ranking) == body["ranking"] and answer.robot == body["robot"]
    for ours, theirs in zip(answer.forecasts, body["forecasts"]):
        assert ours.id == theirs["id"]
        assert ours.HasField("arm_min_clearance_m") and ours.HasField("unsafe")
        assert ours.arm_min_clearance_m == pytest.approx(theirs["arm_min_clearance_m"], abs=1e-6)
        assert ours.arm_min_clearance_time_s == pytest.approx(theirs["arm_min_clearance_time_s"])
        assert ours.arm_closest_link == theirs["arm_closest_link"]
        assert ours.unsafe == theirs["unsafe"]
        assert ours.min_clearance_m == pytest.approx(theirs["min_clearance_m"], abs=1e-6)


def test_the_same_answer_over_grpc_unary_and_a_stream(server, stub):
    body = httpx.post(server.url + "/v1/forecast", json=document(), timeout=30).json()
    assert_same_answer(stub.Forecast(grpc_request(), timeout=30), body)

    settings = pb.StreamSettings(robot_base_pose=pb.Pose(**BASE), safety_margin_m=MARGIN_M)
    responses = list(stub.StreamForecast(iter(stream_messages(settings)), timeout=60))
    ok = [r for r in responses if r.status.code == pb.STREAM_STATUS_OK]
    assert ok, [r.status for r in responses]
    assert_same_answer(ok[-1].forecast, body)


def test_keypoint_answers_over_grpc_leave_the_arm_fields_absent(server, stub):
    request = grpc_request()
    request.ClearField("safety_margin_m")
    request.candidates[0].keypoints.CopyFrom(tensor([[0.3, 0.0, 1.2], [0.44, 0.0, 1.2]]))
    reply = stub.Forecast(request, timeout=30)
    assert not reply.forecasts[0].HasField("arm_min_clearance_m") and reply.forecasts[0].arm_closest_link == ""
    assert reply.forecasts[1].HasField("arm_min_clearance_m")
    assert not any(f.HasField("unsafe") for f in reply.forecasts)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda r: setattr(r, "robot", "kuka"), "robot"),
        (lambda r: r.candidates[1].joint_positions.data.__setitem__(3, 0.5), "candidates[1].joint_positions[3]"),
        (lambda r: r.candidates[2].ee_pose.CopyFrom(pb.Pose(position=[2.0, 0.0, 0.5], quaternion=[1, 0, 0, 0])),
         "candidates[2].ee_pose"),
        (lambda r: setattr(r, "safety_margin_m", -1.0), "safety_margin_m"),
    ],
)
def test_bad_robot_input_over_grpc_is_invalid_argument(stub, mutate, field):
    request = grpc_request()
    mutate(request)
    with pytest.raises(grpc.RpcError) as error:
        stub.Forecast(request, timeout=30)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert dict(error.value.trailing_metadata())["interact-field"] == field


def test_bad_robot_settings_get_a_stream_status(stub):
    statuses = []
    for settings in (pb.StreamSettings(robot="kuka"), pb.StreamSettings(safety_margin_m=-1.0)):
        responses = list(stub.StreamForecast(iter(stream_messages(settings, frames=1)), timeout=30))
        statuses.append((responses[0].status.code, responses[0].status.field))
    assert statuses == [
        (pb.STREAM_STATUS_INVALID_ARGUMENT, "settings.robot"),
        (pb.STREAM_STATUS_INVALID_ARGUMENT, "settings.safety_margin_m"),
    ]


# --- another arm, known from its description alone --------------------------------------------------

UR5E = FIXTURE_ROBOTS / "ur5e"
UR5E_DH = (  # Universal Robots' published standard DH parameters: a, d, alpha
    (0.0, 0.1625, np.pi / 2), (-0.425, 0.0, 0.0), (-0.3922, 0.0, 0.0),
    (0.0, 0.1333, np.pi / 2), (0.0, 0.0997, -np.pi / 2), (0.0, 0.0996, 0.0),
)
UR5E_LAST = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
UR5E_GOAL = [0.8, -1.2, 1.2, -1.57, -1.57, 0.0]
STANDING = np.array([  # a person 1 m in front of the base, facing it
    [1.0, 0.0, 1.45], [1.0, 0.18, 1.4], [1.0, -0.18, 1.4], [0.95, 0.25, 1.15], [0.95, -0.25, 1.15],
    [0.85, 0.25, 0.95], [0.85, -0.25, 0.95], [0.8, 0.25, 0.88], [0.8, -0.25, 0.88],
])


def dh_keypoints(q) -> np.ndarray:
    """The UR5e's keypoints by the DH product itself, no URDF involved: [2, 3]."""
    transform = np.eye(4)
    for theta, (a, d, alpha) in zip(q, UR5E_DH):
        c, s, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        transform = transform @ np.array([[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]])
    return np.stack([transform[:3, 3] + offset * transform[:3, 2] for offset in (0.0584, 0.1984)])


def test_a_ur5e_works_from_its_description_alone(server):
    by_joints = {
        "robot": "ur5e",
        "human_history": np.repeat(STANDING[None], 15, axis=0).tolist(),
        "robot_history": {"joint_positions": [UR5E_LAST] * 15},
        "candidates": [{"id": "goal", "joint_positions": UR5E_GOAL}],
        "safety_margin_m": MARGIN_M,
    }
    response = httpx.post(server.url + "/v1/forecast", json=by_joints, timeout=30)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["robot"] == "ur5e"
    served = body["forecasts"][0]

    # the keypoints are the DH chain's: the same forecast as for keypoints computed here
    by_keypoints = {
        "human_history": by_joints["human_history"],
        "robot_history": {"keypoints": [dh_keypoints(UR5E_LAST).tolist()] * 15},
        "candidates": [{"id": "goal", "keypoints": dh_keypoints(UR5E_GOAL).tolist()}],
    }
    reference = httpx.post(server.url + "/v1/forecast", json=by_keypoints, timeout=30).json()["forecasts"][0]
    np.testing.assert_allclose(served["human_future"], reference["human_future"], atol=1e-5)
    assert served["min_clearance_m"] == pytest.approx(reference["min_clearance_m"], abs=1e-5)

    # and its links' capsules are the description's
    identity = {"position": [0.0, 0.0, 0.0], "quaternion": [0.0, 0.0, 0.0, 1.0]}
    distance, when, link, _ = independent_arm_clearance(
        np.asarray(served["human_future"]), UR5E_LAST, UR5E_GOAL, robot_dir=UR5E, base=identity
    )
    assert served["arm_min_clearance_m"] == pytest.approx(distance, abs=1e-3)
    assert served["arm_min_clearance_time_s"] == pytest.approx(when) and served["arm_closest_link"] == link
    assert served["unsafe"] == (distance < MARGIN_M)

    beyond = {**by_joints, "candidates": [{"id": "goal", "joint_positions": [0.0, -1.2, 3.5, 0.0, 0.0, 0.0]}]}
    error = httpx.post(server.url + "/v1/forecast", json=beyond, timeout=30).json()
    assert error["field"] == "candidates[0].joint_positions[2]" and "UR5E limits" in error["reason"]


def test_robots_listing(server):
    listing = httpx.get(server.url + "/v1/robots", timeout=10).json()
    assert listing["default_robot"] == "fr3"
    robots = {r["name"]: r for r in listing["robots"]}
    assert set(robots) == {"fr3", "panda", "ur5e"}
    assert robots["fr3"]["default"] and robots["fr3"]["flange_frame"] == "panda_link8"
    assert robots["fr3"]["joint_limits_rad"][3] == [-3.0421, -0.1518]
    assert robots["ur5e"]["joints"][0] == "shoulder_pan_joint" and len(robots["ur5e"]["joint_limits_rad"]) == 6
    assert {c["link"] for c in robots["fr3"]["capsules"]} >= {"panda_link4", "panda_hand"}


# --- the client library and its command line ---------------------------------------------------------


@pytest.mark.parametrize("protocol", ["http", "grpc"])
def test_the_client_exposes_the_arm_fields(server, protocol):
    from interact_client import ForecastClient

    client = ForecastClient.http(server.url) if protocol == "http" else ForecastClient.grpc(f"127.0.0.1:{server.grpc_port}")
    with client:
        result = client.forecast(
            np.repeat(PERSON[None], 15, axis=0), np.array([READY] * 15), GOALS,
            robot_base_pose=BASE, robot="fr3", safety_margin_m=MARGIN_M,
        )
    sweep = result["sweep"]
    assert result.robot == "fr3" and result.ranking[-1] == "sweep" and result.unsafe == ("sweep",)
    assert sweep.arm_closest_link == "panda_link4" and sweep.unsafe is True
    assert sweep.clearance_m == sweep.arm_min_clearance_m < 0.05 < MARGIN_M < sweep.min_clearance_m


def test_the_command_line_prints_the_arm_fields(server, tmp_path, capsys):
    from interact_client.cli import main

    path = tmp_path / "request.json"
    body = document()
    body.pop("safety_margin_m")
    path.write_text(json.dumps(body))
    assert main(["--url", server.url, "forecast", str(path), "--safety-margin", str(MARGIN_M)]) == 0
    out = capsys.readouterr().out
    assert "arm clearance m" in out and "closest link" in out and "robot fr3" in out
    last = out.strip().splitlines()[-2]  # the lowest-ranked candidate, above the timing line
    assert "sweep" in last and "panda_link4" in last and last.rstrip().endswith("yes")
