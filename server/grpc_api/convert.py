"""Protobuf <-> the plain values `server.forecast` takes and returns.

Decoding only reshapes: a `Tensor` becomes a numpy array of its declared shape, a oneof becomes the
key the HTTP document would carry. Every check on the values themselves is left to
`ForecastService.parse`, so gRPC and HTTP requests are validated by the same code and fail with the
same field paths.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.errors import InvalidInput
from server.grpc_api.gen.interact.v1 import forecast_pb2 as pb

MAX_TENSOR_VALUES = 1 << 22  # far above any valid request; refuses absurd shapes before reshaping


def tensor_to_array(tensor: pb.Tensor, field: str) -> np.ndarray:
    """The tensor's values in its declared shape (one axis if none is given)."""
    data = np.asarray(tensor.data, dtype=np.float32)
    shape = tuple(tensor.shape)
    if not shape:
        return data
    if any(n < 0 for n in shape):
        raise InvalidInput(f"{field}.shape", f"must not be negative, got {list(shape)}")
    size = int(np.prod(shape, dtype=np.int64))
    if size > MAX_TENSOR_VALUES or size != data.size:
        raise InvalidInput(f"{field}.data", f"holds {data.size} values; shape {list(shape)} needs {size}")
    return data.reshape(shape)


def array_to_tensor(array: np.ndarray) -> pb.Tensor:
    array = np.asarray(array, dtype=np.float32)
    return pb.Tensor(shape=array.shape, data=array.ravel().tolist())  # tolist: ~6x faster to copy in


def pose_to_document(pose: pb.Pose) -> dict[str, Any]:
    return {"position": list(pose.position), "quaternion": list(pose.quaternion)}


def candidate_to_document(candidate: pb.Candidate, field: str) -> dict[str, Any]:
    document: dict[str, Any] = {"id": candidate.id}
    kind = candidate.WhichOneof("action")
    if kind == "ee_pose":
        document["ee_pose"] = pose_to_document(candidate.ee_pose)
    elif kind is not None:
        document[kind] = tensor_to_array(getattr(candidate, kind), f"{field}.{kind}")
    return document


def candidates_to_document(candidates, field: str = "candidates") -> list[dict[str, Any]]:
    return [candidate_to_document(c, f"{field}[{i}]") for i, c in enumerate(candidates)]


def version_to_document(version: int, field: str = "version") -> int | None:
    """0 means the latest version."""
    if version < 0:
        raise InvalidInput(field, f"must be a positive integer, or 0 for the latest, got {version}")
    return version or None


def request_to_document(request: pb.ForecastRequest) -> dict[str, Any]:
    """A `ForecastRequest` as the `/v1/forecast` document; absent fields stay absent."""
    document: dict[str, Any] = {"candidates": candidates_to_document(request.candidates)}
    if request.model:
        document["model"] = request.model
    version = version_to_document(request.version)
    if version is not None:
        document["version"] = version
    if request.HasField("human_history"):
        document["human_history"] = tensor_to_array(request.human_history, "human_history")
    if request.HasField("robot_history"):
        kind = request.robot_history.WhichOneof("kind")
        document["robot_history"] = (
            {} if kind is None
            else {kind: tensor_to_array(getattr(request.robot_history, kind), f"robot_history.{kind}")}
        )
    if request.HasField("robot_base_pose"):
        document["robot_base_pose"] = pose_to_document(request.robot_base_pose)
    return document


def result_to_response(result) -> pb.ForecastResponse:
    """A `server.forecast.ForecastResult` as a `ForecastResponse`."""
    future = np.asarray(result.human_future, dtype=np.float32)
    frame_shape = future.shape[1:]
    clearance = result.min_clearance_m.tolist()
    when = result.min_clearance_time_s.tolist()
    return pb.ForecastResponse(
        model=result.model,
        version=result.version,
        rate_hz=result.rate_hz,
        joints=result.joints,
        forecasts=[
            pb.CandidateForecast(
                id=cid,
                human_future=pb.Tensor(shape=frame_shape, data=future[k].ravel().tolist()),
                min_clearance_m=clearance[k],
                min_clearance_time_s=when[k],
            )
            for k, cid in enumerate(result.candidate_ids)
        ],
        ranking=result.ranking,
        timing=pb.Timing(
            queue_ms=result.timing.queue_ms, compute_ms=result.timing.compute_ms, total_ms=result.timing.total_ms
        ),
    )
