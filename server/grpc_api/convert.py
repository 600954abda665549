"""Protobuf <-> the core's types (``server.core.types``).

Decoding only reshapes: a `Tensor` becomes a numpy array of its declared shape, a oneof names the
kind of robot input. Every check on the values is left to ``server.core.checks``, so gRPC and HTTP
requests are validated by the same code and fail with the same field paths.

Tensors cross as bytes, never one Python float at a time: a `Tensor`'s packed `data` field is read
with `np.frombuffer` from the message's own serialisation, and an output tensor is written as its
wire bytes (shape varints, then the array's raw little-endian floats) and parsed by protobuf in C.
For a [15, 9, 3] tensor that is ~1 us each way, against ~10-15 us through `RepeatedScalarContainer`.
"""

from __future__ import annotations

import math
import numpy as np

from server.core.types import CandidatesGiven, ForecastQuery, PoseGiven, RobotHistoryGiven
from server.errors import InvalidInput
from server.validation import tensor_size
from forecast_proto.interact.v1 import forecast_pb2 as pb


_DATA_TAG = b"\x12"  # field 2 (data), wire type 2 (length-delimited: packed floats)
_SHAPE_TAG = b"\x0a"  # field 1 (shape), packed varints
_SMALL = 32  # below this many values, reading the repeated field directly is as fast


def _varint(value: int) -> bytes:
    """The unsigned varint of ``value`` >= 0 (a negative one would never end: Python's shift keeps -1)."""
    if value < 0:
        raise ValueError(f"a varint of {value}: only counts >= 0 are written here")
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
    size = tensor_size(shape, f"{field}.shape")
    if size != data.size:
        raise InvalidInput(f"{field}.data", f"holds {data.size} values; shape {list(shape)} needs {size}")
    return data.reshape(shape)


def array_to_tensor(array: np.ndarray) -> pb.Tensor:
    return pb.Tensor.FromString(tensor_bytes(array))


def pose_given(pose: pb.Pose) -> PoseGiven:
    return PoseGiven(list(pose.position), list(pose.quaternion))


def candidates_given(candidates, field: str = "candidates") -> CandidatesGiven:
    ids = [candidate.id for candidate in candidates]
    kinds = [candidate.WhichOneof("action") for candidate in candidates]
    if kinds and kinds.count("keypoints") == len(kinds):
        same = _same_shape_values([candidate.keypoints for candidate in candidates])
        if same is not None:
            return CandidatesGiven(ids, kinds, list(same))
    values = []
    for i, (candidate, kind) in enumerate(zip(candidates, kinds)):
        if kind == "ee_pose":
            values.append(pose_given(candidate.ee_pose))
        else:
            values.append(None if kind is None else tensor_to_array(getattr(candidate, kind), f"{field}[{i}].{kind}"))
    return CandidatesGiven(ids, kinds, values)


def _same_shape_values(tensors) -> np.ndarray | None:
    """[N, *shape] float32 from N small tensors whose serialisations are all the first one's head
    (its shape, then its data's tag and length) plus packed floats: one join and one array view for
    the usual candidate set, instead of a conversion per tensor. None when any tensor differs (another
    shape, a data count that does not fit it, unknown fields): those are read one by one."""
    shape = tuple(tensors[0].shape)
    if not shape or min(shape) < 1:  # no shape, or a dimension the full check refuses by name
        return None
    head = _tensor_head(shape)
    width = len(head) + 4 * math.prod(shape)
    joined = b"".join([tensor.SerializeToString() for tensor in tensors])
    if len(joined) != width * len(tensors):
        return None
    rows = np.frombuffer(joined, np.uint8).reshape(len(tensors), width)
    if not (rows[:, : len(head)] == np.frombuffer(head, np.uint8)).all():
        return None
    return rows[:, len(head) :].copy().view("<f4").reshape(len(tensors), *shape)


def version_of(version: int, field: str = "version") -> int | None:
    """0 means the latest version."""
    if version < 0:
        raise InvalidInput(field, f"must be a positive integer, or 0 for the latest, got {version}")
    return version or None


def request_to_query(request: pb.ForecastRequest, deadline_ms: float | None = None) -> ForecastQuery:
    """A `ForecastRequest` as the core's query; absent message fields stay None."""
    robot = None
    if request.HasField("robot_history"):
        kind = request.robot_history.WhichOneof("kind")
        values = None if kind is None else tensor_to_array(getattr(request.robot_history, kind), f"robot_history.{kind}")
        robot = RobotHistoryGiven(kind, values)
    return ForecastQuery(
        candidates=candidates_given(request.candidates),
        model=request.model or None,
        version=version_of(request.version),
        human_history=(
            tensor_to_array(request.human_history, "human_history") if request.HasField("human_history") else None
        ),
        robot_history=robot,
        robot_base_pose=pose_given(request.robot_base_pose) if request.HasField("robot_base_pose") else None,
        deadline_ms=deadline_ms,
        robot=request.robot or None,
        safety_margin_m=request.safety_margin_m if request.HasField("safety_margin_m") else None,
    )


def result_to_response(result) -> pb.ForecastResponse:
    """A `server.core.ForecastResult` as a `ForecastResponse`."""
    future = np.ascontiguousarray(result.human_future, dtype="<f4")
    clearance = result.min_clearance_m.tolist()
    when = result.min_clearance_time_s.tolist()
    response = pb.ForecastResponse(
        model=result.model,
        version=result.version,
        rate_hz=result.rate_hz,
        joints=result.joints,
        ranking=result.ranking,
        robot=result.robot or "",
        filled_points=result.filled_points,
        timing=pb.Timing(
            queue_ms=result.timing.queue_ms, compute_ms=result.timing.compute_ms, total_ms=result.timing.total_ms
        ),
    )
    add = response.forecasts.add
    head = _tensor_head(future.shape[1:])  # every candidate's forecast has the same shape: one head for all
    arm = result.arm_min_clearance_m is not None or result.unsafe is not None
    for k, cid in enumerate(result.candidate_ids):
        forecast = add(id=cid, min_clearance_m=clearance[k], min_clearance_time_s=when[k])
        forecast.human_future.MergeFromString(head + future[k].tobytes())
        if arm:
            _arm_fields(forecast, result, k)
    return response


def _arm_fields(forecast: pb.CandidateForecast, result, k: int) -> None:
    """The whole arm's clearance and the safety verdict of candidate ``k``, where there are any."""
    if result.arm_known(k):
        forecast.arm_min_clearance_m = float(result.arm_min_clearance_m[k])
        forecast.arm_min_clearance_time_s = float(result.arm_min_clearance_time_s[k])
        forecast.arm_closest_link = result.arm_closest_link[k]
    if result.unsafe is not None:
        forecast.unsafe = bool(result.unsafe[k])
