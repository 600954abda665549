"""One scene, and the same request for every interface the benchmark calls.

Every figure of the benchmark is for the same input: a person 1 m in front of the robot, 15 frames
of history, K candidate goals. ``feeds(k)`` is that input as the graph takes it (the raw ONNX Runtime
call); the other functions write the same values as each protocol's request.
"""

from __future__ import annotations

import numpy as np
import orjson

HEADER_LENGTH = "Inference-Header-Content-Length"


def scene(k: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Histories [15, 9, 3] and [15, 2, 3], candidates [K, 2, 3], float32, world frame (z-up, metres)."""
    rng = np.random.default_rng(seed)
    human = np.array([1.0, 0.0, 1.2]) + 0.01 * np.cumsum(rng.standard_normal((15, 9, 3)), axis=0)
    robot = np.array([0.4, 0.0, 1.0]) + 0.01 * np.cumsum(rng.standard_normal((15, 2, 3)), axis=0)
    goals = robot[-1] + 0.2 * rng.standard_normal((k, 2, 3))
    return {
        "human_history": human.astype(np.float32),
        "robot_history": robot.astype(np.float32),
        "candidates": goals.astype(np.float32),
    }


def feeds(k: int, seed: int = 0) -> dict[str, np.ndarray]:
    """The graph's inputs for the scene, batch of one."""
    return {name: value[None] for name, value in scene(k, seed).items()}


def forecast_document(k: int, seed: int = 0, **fields) -> dict:
    """The ``POST /v1/forecast`` body (``fields``: more top-level fields, e.g. ``deadline_ms``)."""
    s = scene(k, seed)
    return {
        "human_history": s["human_history"].tolist(),
        "robot_history": {"keypoints": s["robot_history"].tolist()},
        "candidates": [{"id": f"c{i}", "keypoints": g.tolist()} for i, g in enumerate(s["candidates"])],
        **fields,
    }


def forecast_body(k: int, seed: int = 0, **fields) -> bytes:
    return orjson.dumps(forecast_document(k, seed, **fields))


def kserve_json_body(k: int, seed: int = 0) -> bytes:
    """A KServe v2 infer body with JSON tensor data."""
    inputs = [
        {"name": name, "shape": list(value.shape), "datatype": "FP32", "data": value.ravel().tolist()}
        for name, value in feeds(k, seed).items()
    ]
    return orjson.dumps({"inputs": inputs})


def kserve_binary_body(k: int, seed: int = 0) -> tuple[bytes, int]:
    """A KServe v2 infer body with binary tensor data (as tritonclient sends it) and its header length."""
    arrays = feeds(k, seed)
    inputs = [
        {"name": name, "shape": list(value.shape), "datatype": "FP32", "parameters": {"binary_data_size": value.nbytes}}
        for name, value in arrays.items()
    ]
    header = orjson.dumps({"inputs": inputs, "outputs": [{"name": "human_future", "parameters": {"binary_data": True}}]})
    return header + b"".join(np.ascontiguousarray(v).tobytes() for v in arrays.values()), len(header)


def grpc_request(k: int, seed: int = 0):
    """The ``interact.v1.ForecastService/Forecast`` request."""
    from forecast_proto.interact.v1 import forecast_pb2 as pb

    s = scene(k, seed)

    def tensor(array: np.ndarray) -> pb.Tensor:
        return pb.Tensor(shape=array.shape, data=array.ravel())

    return pb.ForecastRequest(
        human_history=tensor(s["human_history"]),
        robot_history=pb.RobotHistory(keypoints=tensor(s["robot_history"])),
        candidates=[pb.Candidate(id=f"c{i}", keypoints=tensor(g)) for i, g in enumerate(s["candidates"])],
    )


def http_request(
    method: str, path: str, body: bytes = b"", headers: dict[str, str] | None = None, host: str = "127.0.0.1"
) -> bytes:
    """A complete HTTP/1.1 keep-alive request, as bytes to write to a socket as is (JSON if it has a body)."""
    lines = [f"{method} {path} HTTP/1.1", f"Host: {host}", f"Content-Length: {len(body)}"]
    if body:
        lines.append("Content-Type: application/json")
    lines += [f"{name}: {value}" for name, value in (headers or {}).items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body
