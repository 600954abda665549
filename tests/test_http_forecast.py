"""``POST /v1/forecast`` against a real server: equal to running the graph directly, conditioning,
clearances and ranking, robot inputs as joints and poses, models listing, stats and metrics."""

from __future__ import annotations

import json
import re

import httpx
import numpy as np
import onnxruntime as ort
import pytest

from tests.conftest import REPO, run_server

STORE = REPO / "model_store"
FIT = REPO / "tests" / "fixtures" / "comad_cabinet_robot_fit.json"


def fit_base_pose() -> list[float]:
    return json.loads(FIT.read_text())["base_pose_xyz_qxyzw"]


@pytest.fixture(scope="module")
def server():
    # the server's default robot base is where the snapshot's robot stood
    with run_server(env={"INTERACT_ROBOT_BASE_POSE": ",".join(map(str, fit_base_pose()))}) as srv:
        yield srv


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.url, timeout=10.0) as c:
        yield c


def direct(model: str, human, robot, candidates) -> np.ndarray:
    """The graph run by onnxruntime itself: [K, 15, 9, 3]."""
    session = ort.InferenceSession(str(STORE / model / "1" / "model.onnx"))
    feeds = {
        "human_history": np.asarray(human, np.float32)[None],
        "robot_history": np.asarray(robot, np.float32)[None],
        "candidates": np.asarray(candidates, np.float32)[None],
    }
    names = {i.name for i in session.get_inputs()}
    return session.run(None, {k: v for k, v in feeds.items() if k in names})[0][0]


def request(window, goals, model="interact", **extra) -> dict:
    body = {
        "model": model,
        "human_history": window.human_history.tolist(),
        "robot_history": {"keypoints": window.robot_history.tolist()},
        "candidates": [{"id": f"c{k}", "keypoints": np.asarray(g).tolist()} for k, g in enumerate(goals)],
    }
    body.update(extra)
    return body


def goals_around(window) -> np.ndarray:
    """The goal the robot really reached, and two others 40 cm away."""
    real = window.robot_goal
    return np.stack([real, real + [0.4, 0.0, 0.0], real + [0.0, -0.4, 0.1]]).astype(np.float32)


def test_forecast_matches_the_graph_run_directly(client, comad_window):
    goals = goals_around(comad_window)
    response = client.post("/v1/forecast", json=request(comad_window, goals))
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["model"] == "interact" and body["version"] == 1 and body["rate_hz"] == 15
    assert len(body["joints"]) == 9 and body["joints"][0] == "BackTop"
    assert [f["id"] for f in body["forecasts"]] == ["c0", "c1", "c2"]
    served = np.array([f["human_future"] for f in body["forecasts"]])
    assert served.shape == (3, 15, 9, 3)
    expected = direct("interact", comad_window.human_history, comad_window.robot_history, goals)
    np.testing.assert_allclose(served, expected, atol=1e-5)
    assert set(body["timing_ms"]) == {"queue", "compute", "total"}
    assert 0 < body["timing_ms"]["compute"] <= body["timing_ms"]["total"]


def test_clearance_and_ranking(client, comad_window):
    goals = goals_around(comad_window)
    body = client.post("/v1/forecast", json=request(comad_window, goals)).json()
    start = comad_window.robot_history[-1].astype(np.float64)
    for forecast, goal in zip(body["forecasts"], goals):
        future = np.asarray(forecast["human_future"])  # [15, 9, 3]
        best = (np.inf, None)
        for h in range(15):
            robot = start + (h + 1) / 15 * (goal - start)
            d = np.linalg.norm(future[h][:, None] - robot[None], axis=-1).min()
            best = min(best, (d, (h + 1) / 15), key=lambda x: x[0])
        assert forecast["min_clearance_m"] == pytest.approx(best[0], abs=1e-5)
        assert forecast["min_clearance_time_s"] == pytest.approx(best[1])
    by_clearance = sorted(body["forecasts"], key=lambda f: -f["min_clearance_m"])
    assert body["ranking"] == [f["id"] for f in by_clearance]


def test_interact_forecasts_depend_on_the_candidate(client, comad_window):
    body = client.post("/v1/forecast", json=request(comad_window, goals_around(comad_window))).json()
    futures = np.array([f["human_future"] for f in body["forecasts"]])
    assert np.abs(futures[0] - futures[1]).max() > 1e-4
    assert np.abs(futures[0] - futures[2]).max() > 1e-4


def test_marginal_forecasts_ignore_the_candidate(client, comad_window):
    goals = goals_around(comad_window)
    body = client.post("/v1/forecast", json=request(comad_window, goals, model="interact-marginal")).json()
    assert body["model"] == "interact-marginal"
    futures = np.array([f["human_future"] for f in body["forecasts"]])
    np.testing.assert_array_equal(futures[0], futures[1])
    np.testing.assert_array_equal(futures[0], futures[2])
    expected = direct("interact-marginal", comad_window.human_history, comad_window.robot_history, goals)
    np.testing.assert_allclose(futures, expected, atol=1e-5)


def test_default_model_and_versions(client, comad_window):
    body = request(comad_window, goals_around(comad_window)[:1])
    del body["model"]
    first = client.post("/v1/forecast", json=body).json()
    assert first["model"] == "interact" and first["version"] == 1
    for version in (1, "1", "latest"):
        again = client.post("/v1/forecast", json={**body, "version": version}).json()
        assert again["version"] == 1
        assert again["forecasts"][0]["human_future"] == first["forecasts"][0]["human_future"]


def test_many_candidates_in_one_call(client, comad_window):
    rng = np.random.default_rng(0)
    goals = comad_window.robot_goal + 0.3 * rng.standard_normal((64, 1, 3)).astype(np.float32)
    response = client.post("/v1/forecast", json=request(comad_window, goals))
    assert response.status_code == 200
    served = np.array([f["human_future"] for f in response.json()["forecasts"]])
    np.testing.assert_allclose(
        served, direct("interact", comad_window.human_history, comad_window.robot_history, goals), atol=1e-5
    )


# --- robot as joints and poses -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def fit(comad_window):
    """Joint states fitted to the snapshot's robot points, at 15 Hz, aligned with ``comad_window``."""
    data = json.loads(FIT.read_text())
    q = np.asarray(data["joint_positions"], np.float64)[::8]
    base = data["base_pose_xyz_qxyzw"]
    return {
        "history": q[comad_window.start : comad_window.start + 15],
        "goal": q[comad_window.start + 29],
        "base_pose": {"position": base[:3], "quaternion": base[3:]},
    }


def test_joint_positions_give_the_same_forecast_as_their_keypoints(client, comad_window, fit):
    from server.kinematics import FrankaKinematics

    kinematics = FrankaKinematics("fr3")
    base = (fit["base_pose"]["position"], fit["base_pose"]["quaternion"])
    history_keypoints = kinematics.keypoints_from_joints(fit["history"], base).astype(np.float32)
    goal_keypoints = kinematics.keypoints_from_joints(fit["goal"][None], base)[0].astype(np.float32)
    # the fit reproduces the recorded keypoints to a fraction of a millimetre
    assert np.abs(history_keypoints - comad_window.robot_history).max() < 1e-3

    by_joints = {
        "human_history": comad_window.human_history.tolist(),
        "robot_history": {"joint_positions": fit["history"].tolist()},
        "robot_base_pose": fit["base_pose"],
        "candidates": [{"id": "goal", "joint_positions": fit["goal"].tolist()}],
    }
    response = client.post("/v1/forecast", json=by_joints)
    assert response.status_code == 200, response.text
    served = np.array(response.json()["forecasts"][0]["human_future"])
    expected = direct("interact", comad_window.human_history, history_keypoints, goal_keypoints[None])[0]
    np.testing.assert_allclose(served, expected, atol=1e-5)

    # without robot_base_pose the server's configured default applies (here: the same pose)
    by_default = {k: v for k, v in by_joints.items() if k != "robot_base_pose"}
    again = client.post("/v1/forecast", json=by_default).json()
    np.testing.assert_allclose(np.array(again["forecasts"][0]["human_future"]), served, atol=1e-6)
    elsewhere = client.post(
        "/v1/forecast", json={**by_joints, "robot_base_pose": {"position": [0, 0, 0], "quaternion": [0, 0, 0, 1]}}
    ).json()
    assert np.abs(np.array(elsewhere["forecasts"][0]["human_future"]) - served).max() > 1e-4


def test_ee_pose_candidate_equals_its_joint_positions(client, comad_window, fit):
    from server.kinematics import FrankaKinematics

    position, quaternion = FrankaKinematics("fr3").flange_pose_from_joints(fit["goal"][None])  # base frame
    body = {
        "human_history": comad_window.human_history.tolist(),
        "robot_history": {"keypoints": comad_window.robot_history.tolist()},
        "robot_base_pose": fit["base_pose"],
        "candidates": [
            {"id": "joints", "joint_positions": fit["goal"].tolist()},
            {"id": "pose", "ee_pose": {"position": position[0].tolist(), "quaternion": quaternion[0].tolist()}},
        ],
    }
    response = client.post("/v1/forecast", json=body)
    assert response.status_code == 200, response.text
    joints, pose = (np.array(f["human_future"]) for f in response.json()["forecasts"])
    np.testing.assert_allclose(joints, pose, atol=1e-4)


# --- listing, docs, stats, metrics ----------------------------------------------------------------------


def test_models_listing(client):
    listing = client.get("/v1/models").json()
    names = {m["name"] for m in listing["models"]}
    assert {"interact", "interact-marginal"} <= names
    one = client.get("/v1/models/interact").json()
    version = one["versions"][0]
    assert one["latest"] == 1 and version["state"] == "ready"
    assert version["card"]["contract"]["rate_hz"] == 15
    assert "file" not in version["card"]["graph"]
    assert str(REPO) not in json.dumps(listing)
    missing = client.get("/v1/models/nope")
    assert missing.status_code == 404 and "nope" in missing.json()["error"]


def test_openapi_documents_the_request(client):
    document = client.get("/openapi.json").json()
    assert "/v1/forecast" in document["paths"] and "/v2/models/{name}/infer" in document["paths"]
    schemas = document["components"]["schemas"]
    assert {"ForecastRequest", "Candidate", "ForecastResponse", "InferRequest"} <= set(schemas)
    body = document["paths"]["/v1/forecast"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"]["$ref"] == "#/components/schemas/ForecastRequest" and body["example"]["candidates"]
    assert client.get("/docs").status_code == 200
    # every documented error answer names its gRPC status in a header, as it is sent
    errors = document["paths"]["/v1/forecast"]["post"]["responses"]
    assert all("Interact-Status" in errors[code]["headers"] for code in ("400", "404", "413", "422", "503", "504"))
    refused = client.post("/v1/forecast", json={"human_history": []})
    assert refused.status_code == 422 and refused.headers["Interact-Status"] == "INVALID_ARGUMENT"


def test_example_in_the_docs_is_served(client):
    from server.http.schemas import EXAMPLE_FORECAST_REQUEST

    response = client.post("/v1/forecast", json=EXAMPLE_FORECAST_REQUEST)
    assert response.status_code == 200, response.text
    assert len(response.json()["ranking"]) == 3


def _counter(metrics_text: str, **labels) -> float:
    for line in metrics_text.splitlines():
        if line.startswith("interact_requests_total{"):
            found = dict(re.findall(r'(\w+)="([^"]*)"', line))
            if all(found.get(k) == v for k, v in labels.items()):
                return float(line.rsplit(" ", 1)[1])
    return 0.0


def test_metrics_count_what_was_sent(client, comad_window):
    ok = dict(model="interact", version="1", protocol="http", code="ok")
    bad = dict(model="interact", version="1", protocol="http", code="invalid_input")
    before = client.get("/metrics").text
    body = request(comad_window, goals_around(comad_window))
    for _ in range(5):
        assert client.post("/v1/forecast", json=body).status_code == 200
    for _ in range(2):
        assert client.post("/v1/forecast", json={**body, "candidates": []}).status_code == 422
    after = client.get("/metrics").text
    assert _counter(after, **ok) - _counter(before, **ok) == 5
    assert _counter(after, **bad) - _counter(before, **bad) == 2
    for name in (
        "interact_request_duration_seconds_bucket",
        "interact_queue_duration_seconds_bucket",
        "interact_compute_duration_seconds_bucket",
        "interact_candidates_per_request_bucket",
        "interact_queue_depth",
        'interact_model_load_state{model="interact",state="ready",version="1"} 1.0',
        "interact_server_ready 1.0",
    ):
        assert name in after


def test_stats_window_and_kserve_statistics(client, comad_window):
    body = request(comad_window, goals_around(comad_window))
    for _ in range(3):
        client.post("/v1/forecast", json=body)
    stats = client.get("/v1/stats").json()
    entry = next(e for e in stats["entries"] if e["model"] == "interact" and e["protocol"] == "http")
    assert entry["requests"] >= 3 and entry["rate_per_s"] > 0
    assert entry["latency_ms"]["p50"] <= entry["latency_ms"]["p90"] <= entry["latency_ms"]["p99"]
    assert stats["server"]["ready"] is True
    kserve = client.get("/v2/models/interact/stats").json()["model_stats"][0]
    assert kserve["name"] == "interact" and kserve["version"] == "1"
    assert kserve["inference_stats"]["success"]["count"] >= 3
    assert kserve["inference_stats"]["compute_infer"]["ns"] > 0
    assert client.get("/v2/models/nope/stats").status_code == 404


def test_ui_page_is_served(client):
    assert client.get("/ui/").status_code == 200
