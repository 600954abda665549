"""Protobuf <-> the plain values `server.forecast` takes and returns.

Decoding only reshapes: a `Tensor` becomes a numpy array of its declared shape, a oneof becomes the
key the HTTP document would carry. Every check on the values themselves is left to
`ForecastService.parse`, so gRPC and HTTP requests are validated by the same code and fail with the
same field paths.

Tensors cross as bytes, never one Python float at a time: a `Tensor`'s packed `data` field is read
with `np.frombuffer` from the message's own serialisation, and an output tensor is written as its
wire bytes (shape varints, then the array's raw little-endian floats) and parsed by protobuf in C.
For a [15, 9, 3] tensor that is ~1 us each way, against ~10-15 us through `RepeatedScalarContainer`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from server.errors import InvalidInput
from server.grpc_api.gen.interact.v1 import forecast_pb2 as pb

MAX_TENSOR_VALUES = 1 << 22  # far above any valid request; refuses absurd shapes before reshaping


_DATA_TAG = b"\x12"  # field 2 (data), wire type 2 (length-delimited: packed floats)
_SHAPE_TAG = b"\x0a"  # field 1 (shape), packed varints
_SMALL = 32  # below this many values, reading the repeated field directly is as fast


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _values(tensor: pb.Tensor) -> np.ndarray:
    """``tensor.data`` as float32, read from the packed bytes of the message's serialisation.

    Known fields serialise in field order and packed (proto3), so the data are the message's last
    ``4 n`` bytes, right after their tag and length; if anything else is there (unknown fields
    a newer client added), the values are read one by one instead.
    """
    n = len(tensor.data)
    if n < _SMALL:
        return np.asarray(tensor.data, dtype=np.float32)
    raw = tensor.SerializeToString()
    start = len(raw) - 4 * n
    prefix = _DATA_TAG + _varint(4 * n)
    if start >= len(prefix) and raw[start - len(prefix) : start] == prefix:
        values = np.frombuffer(raw, dtype="<f4", count=n, offset=start)
        if values[0] == np.float32(tensor.data[0]) and values[-1] == np.float32(tensor.data[-1]):
            return values.astype(np.float32, copy=False)
    return np.asarray(tensor.data, dtype=np.float32)


def tensor_bytes(array: np.ndarray) -> bytes:
    """The wire form of a `Tensor` holding ``array`` (shape and packed float32 data)."""
    array = np.ascontiguousarray(array, dtype="<f4")
    return _tensor_head(array.shape) + array.tobytes()


def _tensor_head(shape: tuple[int, ...]) -> bytes:
    """A float32 `Tensor`'s wire form up to its data: the packed shape, then the data's tag and length."""
    packed = b"".join(_varint(n) for n in shape)
    return _SHAPE_TAG + _varint(len(packed)) + packed + _DATA_TAG + _varint(4 * math.prod(shape))


def tensor_to_array(tensor: pb.Tensor, field: str) -> np.ndarray:
    """The tensor's values in its declared shape (one axis if none is given)."""
    data = _values(tensor)
    shape = tuple(tensor.shape)
    if not shape:
        return data
    if any(n < 0 for n in shape):
        raise InvalidInput(f"{field}.shape", f"must not be negative, got {list(shape)}")
    size = math.prod(shape)  # exact Python ints; np.prod costs ~3 us a call
    if size > MAX_TENSOR_VALUES or size != data.size:
        raise InvalidInput(f"{field}.data", f"holds {data.size} values; shape {list(shape)} needs {size}")
    return data.reshape(shape)


def array_to_tensor(array: np.ndarray) -> pb.Tensor:
    return pb.Tensor.FromString(tensor_bytes(array))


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
    future = np.ascontiguousarray(result.human_future, dtype="<f4")
    clearance = result.min_clearance_m.tolist()
    when = result.min_clearance_time_s.tolist()
    response = pb.ForecastResponse(
        model=result.model,
        version=result.version,
        rate_hz=result.rate_hz,
        joints=result.joints,
        ranking=result.ranking,
        timing=pb.Timing(
            queue_ms=result.timing.queue_ms, compute_ms=result.timing.compute_ms, total_ms=result.timing.total_ms
        ),
    )
    add = response.forecasts.add
    head = _tensor_head(future.shape[1:])  # every candidate's forecast has the same shape: one head for all
    for k, cid in enumerate(result.candidate_ids):
        add(id=cid, min_clearance_m=clearance[k], min_clearance_time_s=when[k]).human_future.MergeFromString(
            head + future[k].tobytes()
        )
    return response
