"""Bad input gets a 4xx whose JSON names the field and the reason; never a 500, never a dead worker."""

from __future__ import annotations

import copy
import gzip
import json
import socket
import time

import httpx
import pytest

from tests.conftest import run_server

MAX_BODY = 64 * 1024
MAX_CANDIDATES = 16


@pytest.fixture(scope="module")
def server():
    with run_server(
        env={"INTERACT_MAX_BODY_BYTES": str(MAX_BODY), "INTERACT_MAX_CANDIDATES": str(MAX_CANDIDATES)}
    ) as srv:
        yield srv


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.url, timeout=10.0) as c:
        yield c


@pytest.fixture(scope="module")
def good(comad_window) -> dict:
    return {
        "human_history": comad_window.human_history.tolist(),
        "robot_history": {"keypoints": comad_window.robot_history.tolist()},
        "candidates": [
            {"id": "a", "keypoints": comad_window.robot_goal.tolist()},
            {"id": "b", "keypoints": (comad_window.robot_goal + 0.2).tolist()},
        ],
    }


def mutate(body: dict, path: tuple, value) -> dict:
    out = copy.deepcopy(body)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


DELETE = object()
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]

# (name, path to change, new value, status, field, words in the reason)
# fmt: off
CASES = [
    ("history too short", ("human_history",), "FRAMES14", 422, "human_history", "expected 15 frames, got 14"),
    ("a frame misses a joint", ("human_history", 3), "JOINTS8", 422, "human_history[3]", "expected 9 joints, got 8"),
    ("a joint has 2 coordinates", ("human_history", 3, 2), [1.0, 2.0], 422, "human_history[3][2]", "expected 3"),
    ("a coordinate is text", ("human_history", 3, 2, 1), "x", 422, "human_history[3][2][1]", "must be a number"),
    ("out of bounds", ("human_history", 3, 2, 1), 1e6, 422, "human_history[3][2][1]", "bound"),
    ("history missing", ("human_history",), DELETE, 422, "human_history", "required"),
    ("robot keypoints wrong", ("robot_history", "keypoints", 0), [[0, 0, 0]], 422, "robot_history.keypoints[0]", "expected 2 keypoints"),
    ("robot history both kinds", ("robot_history", "joint_positions"), [HOME] * 15, 422, "robot_history", "exactly one"),
    ("robot history neither", ("robot_history",), {}, 422, "robot_history", "exactly one"),
    ("robot joints out of limits", ("robot_history",), {"joint_positions": [HOME] * 14 + [[0, 0, 0, 0.5, 0, 1.5, 0]]}, 422, "robot_history.joint_positions[14][3]", "limits"),
    ("no candidates", ("candidates",), [], 422, "candidates", "at least one"),
    ("too many candidates", ("candidates",), "MANY", 422, "candidates", f"at most {MAX_CANDIDATES}"),
    ("candidates not a list", ("candidates",), {"id": "a"}, 422, "candidates", "list"),
    ("duplicate ids", ("candidates", 1, "id"), "a", 422, "candidates[1].id", "duplicate"),
    ("id not a string", ("candidates", 1, "id"), 7, 422, "candidates[1].id", "string"),
    ("candidate keypoints wrong", ("candidates", 1, "keypoints"), [[0, 0, 0]], 422, "candidates[1].keypoints", "expected 2 keypoints"),
    ("candidate two forms", ("candidates", 1, "joint_positions"), HOME, 422, "candidates[1]", "exactly one"),
    ("candidate no form", ("candidates", 1, "keypoints"), DELETE, 422, "candidates[1]", "exactly one"),
    ("candidate joints short", ("candidates", 1), {"id": "b", "joint_positions": HOME[:6]}, 422, "candidates[1].joint_positions", "expected 7"),
    ("candidate joint over limit", ("candidates", 1), {"id": "b", "joint_positions": HOME[:3] + [0.5] + HOME[4:]}, 422, "candidates[1].joint_positions[3]", "limits"),
    ("ee pose zero quaternion", ("candidates", 1), {"id": "b", "ee_pose": {"position": [0.4, 0, 0.5], "quaternion": [0, 0, 0, 0]}}, 422, "candidates[1].ee_pose.quaternion", "zero"),
    ("ee pose no position", ("candidates", 1), {"id": "b", "ee_pose": {"quaternion": [0, 0, 0, 1]}}, 422, "candidates[1].ee_pose.position", "required"),
    ("unknown candidate field", ("candidates", 1, "keypoint"), [[0, 0, 0]], 422, "candidates[1].keypoint", "unknown field"),
    ("unknown field", ("deadline",), 5, 422, "deadline", "unknown field"),
    ("base pose short", ("robot_base_pose",), {"position": [0, 0], "quaternion": [0, 0, 0, 1]}, 422, "robot_base_pose.position", "expected 3"),
    ("deadline negative", ("deadline_ms",), -1, 422, "deadline_ms", "positive"),
    ("model not a string", ("model",), 3, 422, "model", "string"),
    ("version malformed", ("version",), "v1", 422, "version", "positive integer"),
    ("unknown model", ("model",), "nope", 404, None, "unknown model 'nope'"),
    ("unknown version", ("version",), 9, 404, None, "no version 9"),
]
# fmt: on


def _value(marker, body):
    if marker == "FRAMES14":
        return body["human_history"][:14]
    if marker == "JOINTS8":
        return body["human_history"][3][:8]
    if marker == "MANY":
        return [{"id": str(i), "keypoints": body["candidates"][0]["keypoints"]} for i in range(MAX_CANDIDATES + 1)]
    return marker


@pytest.mark.parametrize("name, path, value, status, field, words", CASES, ids=[c[0] for c in CASES])
def test_bad_field(client, good, name, path, value, status, field, words):
    body = mutate(good, path, _value(value, good))
    response = client.post("/v1/forecast", json=body)
    assert response.status_code == status, response.text
    error = response.json()
    assert words in error["error"]
    if field is not None:
        assert error["field"] == field, error
        assert words in error["reason"]
        assert error["error"].startswith(field)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_values_name_their_field(client, good, literal):
    body = mutate(good, ("human_history", 4, 6, 2), float(literal.lower().replace("infinity", "inf")))
    text = json.dumps(body)  # the standard library writes NaN / Infinity literals
    assert literal in text
    response = client.post("/v1/forecast", content=text, headers={"content-type": "application/json"})
    assert response.status_code == 422
    assert response.json()["field"] == "human_history[4][6][2]" and "finite" in response.json()["reason"]


def test_nan_in_candidate(client, good):
    body = mutate(good, ("candidates", 1, "keypoints", 0, 2), float("nan"))
    response = client.post("/v1/forecast", content=json.dumps(body))
    assert response.status_code == 422 and response.json()["field"] == "candidates[1].keypoints[0][2]"


@pytest.mark.parametrize(
    "content, words",
    [(b"{not json", "not valid JSON"), (b"", "empty"), (b'{"human_history": [1, 2', "not valid JSON")],
    ids=["garbage", "empty", "truncated"],
)
def test_malformed_body(client, content, words):
    response = client.post("/v1/forecast", content=content)
    assert response.status_code == 400
    assert response.json()["field"] == "body" and words in response.json()["reason"]


def test_body_not_an_object(client):
    response = client.post("/v1/forecast", json=[1, 2, 3])
    assert response.status_code == 422 and response.json()["field"] == "body"


def test_body_over_the_limit(client, good):
    big = dict(good, padding="x" * MAX_BODY)
    response = client.post("/v1/forecast", json=big)
    assert response.status_code == 413 and str(MAX_BODY) in response.json()["error"]


def test_chunked_body_over_the_limit(client):
    def chunks():
        for _ in range(MAX_BODY // 1024 + 2):
            yield b" " * 1024

    response = client.post("/v1/forecast", content=chunks())
    assert response.status_code == 413


def test_gzip_bomb_is_refused(client):
    bomb = gzip.compress(b" " * (MAX_BODY * 4))
    response = client.post("/v1/forecast", content=bomb, headers={"content-encoding": "gzip"})
    assert response.status_code == 413


def test_gzip_body_is_accepted(client, good):
    content = gzip.compress(json.dumps(good).encode())
    response = client.post(
        "/v1/forecast", content=content, headers={"content-encoding": "gzip", "content-type": "application/json"}
    )
    assert response.status_code == 200, response.text


def test_unsupported_encoding(client, good):
    response = client.post("/v1/forecast", content=json.dumps(good), headers={"content-encoding": "br"})
    assert response.status_code == 415 and "br" in response.json()["error"]


def test_client_vanishing_mid_body(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as sock:
        sock.sendall(b"POST /v1/forecast HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n{\"human")
    time.sleep(0.2)
    assert httpx.get(server.url + "/v2/health/live").status_code == 200


def test_unknown_route_and_method(client):
    assert client.get("/v1/nothing").status_code == 404
    response = client.get("/v1/forecast")
    assert response.status_code == 405 and response.json()["code"] == "method_not_allowed"


@pytest.mark.parametrize("path", ["/v2/health/ready", "/v2/health/live", "/v1/models", "/v2/models/interact",
                                  "/v1/nothing", "/v1/forecast"])
def test_head_is_answered_as_get_without_the_body(client, path):
    # health checkers and curl -I send HEAD; every server must take it where it takes GET (RFC 9110)
    head, get = client.head(path), client.get(path)
    assert (head.status_code, head.content) == (get.status_code, b"")
    assert head.headers["content-length"] == str(len(get.content))
    assert head.headers["content-type"] == get.headers["content-type"]
    if path == "/v1/forecast":
        assert head.status_code == 405 and head.headers["allow"] == "POST"


def test_server_survives_everything(server, client, good):
    metrics = client.get("/metrics").text
    assert 'code="internal"' not in metrics
    assert server.process.poll() is None
    assert client.post("/v1/forecast", json=good).status_code == 200
    assert "Traceback" not in server.logs()
