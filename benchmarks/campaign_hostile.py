"""Hostile input on every surface: property-based campaigns (hypothesis) against a real server.

    python benchmarks/campaign_hostile.py --examples 2000 --seed 1 --rounds 3   # the run in RELIABILITY.md

Three surfaces, each a hypothesis property whose cases are counted by the status they got:

- ``grpc``: messages for every unary RPC (``Forecast``, ``ModelInfer``, ``GetModel``, ``ModelMetadata``,
  ``ModelReady``), built from the proto descriptors: a valid request with one to three fields set to
  random or boundary values of their declared type (NaN, +-inf, float32 and int64 limits, negative
  counts, huge dims, empty and oversize tensors, wrong datatypes, long and odd strings), or a message
  of random fields; then, on the wire, unknown fields added (every wire type, deep groups), truncated,
  or bytes flipped. Sent as raw bytes (identity serializers), so the server's own decoding is tried.
- ``stream``: ``StreamForecast`` calls with random interleavings of observations (in order,
  duplicated, out of order, far-future and non-finite timestamps, robot kind changes), bursts of
  them (good, with times that repeat, go back, jump or are not numbers, mutated fields), candidate
  sets (good and bad), settings (other model, unknown model or version, rates and gaps of any value,
  base poses) and messages made as for ``grpc``; ended by half-closing (then a good second of
  observations must be forecast: the stream survived), or cancelled midway.
- ``http``: bodies outside the schema on the inference and repository routes: deep nesting, huge
  numbers and exponents, long strings, invalid UTF-8, duplicate keys, wrong content types, chunked,
  truncated and malformed chunked bodies, slow senders; one in five offering to switch to HTTP/2
  (``Upgrade: h2c``); on raw sockets so the framing is the client's.

What every case must get: a documented 4xx, 503 or 504, or a valid answer, and a valid forecast sent
as JSON by length, chunked or slowly a 200 (HTTP); a status other
than UNKNOWN / INTERNAL / DATA_LOSS (gRPC), with no traceback in its details; a per-message stream
status other than INTERNAL, and a forecast after the good second. After the campaign the server's
open streams and requests are back to zero, its threads to their count before, its memory within a
bound, and a forecast of a fixed scene is bitwise the one before. Prints a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import struct
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "clients" / "python"))

import grpc  # noqa: E402
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import seed as hypothesis_seed  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from google.protobuf.descriptor import FieldDescriptor as FD  # noqa: E402

from benchmarks.payloads import forecast_body, grpc_request, kserve_binary_body, scene  # noqa: E402
from benchmarks.reliability_harness import metric_sum, proc_stats, scrape  # noqa: E402
from forecast_proto.inference import grpc_predict_v2_pb2 as kpb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from server.grpc_api.history import MAX_TIME_S  # noqa: E402

# --- what an answer may be ----------------------------------------------------------------------------

# gRPC statuses a client's bad request may get; UNKNOWN, INTERNAL and DATA_LOSS would be the server's.
GRPC_FINE = {
    grpc.StatusCode.OK, grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.RESOURCE_EXHAUSTED, grpc.StatusCode.DEADLINE_EXCEEDED,
}
# HTTP statuses: the documented 4xx (403: model loads are off), 503 (overloaded, not ready) and 504
# (the request's deadline passed).
HTTP_FINE = {200, 400, 403, 404, 405, 408, 411, 413, 415, 422, 431, 503, 504}
STREAM_BAD = {pb.STREAM_STATUS_INTERNAL}

HUMAN, KEYPOINTS = (9, 3), (2, 3)
MODELS = ("interact", "interact-marginal")


@dataclass
class Tally:
    """Cases per surface and the statuses they got; failures with the case that caused them."""

    cases: Counter = field(default_factory=Counter)
    statuses: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    slow: dict = field(default_factory=dict)  # surface: (seconds, case) of its slowest case
    lock: threading.Lock = field(default_factory=threading.Lock)

    def count(self, surface: str, status) -> None:
        with self.lock:
            self.cases[surface] += 1
            self.statuses.setdefault(surface, Counter())[str(status)] += 1

    def slowest(self, surface: str, seconds: float, what: str) -> None:
        with self.lock:
            if seconds > self.slow.get(surface, (0.0, ""))[0]:
                self.slow[surface] = (round(seconds, 3), what)

    def fail(self, surface: str, what: str) -> None:
        with self.lock:
            self.failures.append(f"{surface}: {what}")

    def summary(self) -> dict:
        return {
            surface: {
                "cases": self.cases[surface],
                "statuses": dict(sorted(self.statuses.get(surface, {}).items())),
                "5xx_or_internal": sum(n for s, n in self.statuses.get(surface, {}).items() if _is_server_fault(s)),
            }
            for surface in sorted(self.statuses)
        } | {"stream messages sent": self.cases["stream messages sent"]} | {"failures": self.failures[:20], "failure_count": len(self.failures), "slowest case": self.slow}


def _is_server_fault(status: str) -> bool:
    if status.isdigit():
        return int(status) >= 500 and int(status) not in (503, 504)
    return status in ("UNKNOWN", "INTERNAL", "DATA_LOSS", "STREAM_STATUS_INTERNAL")


# --- values of each protobuf type, random and at the boundaries -----------------------------------------

F32_MAX = float(np.finfo(np.float32).max)
_FLOAT_EDGES = [0.0, -0.0, 1.0, -1.0, 0.5, 100.0, 100.001, -100.001, 1e-45, F32_MAX, -F32_MAX,
                math.nan, math.inf, -math.inf]
_DOUBLE_EDGES = _FLOAT_EDGES + [1e308, -1e308, 5e-324, 1e16]
_INT_EDGES = {
    FD.TYPE_INT32: [0, 1, -1, 2, 7, 15, 2**31 - 1, -2**31], FD.TYPE_SINT32: [0, -1, 2**31 - 1, -2**31],
    FD.TYPE_INT64: [0, 1, -1, 2, 2**31, 2**62, 2**63 - 1, -2**63], FD.TYPE_SINT64: [0, -1, 2**63 - 1, -2**63],
    FD.TYPE_UINT32: [0, 1, 2**32 - 1], FD.TYPE_UINT64: [0, 1, 2**63, 2**64 - 1],
    FD.TYPE_FIXED32: [0, 2**32 - 1], FD.TYPE_FIXED64: [0, 2**64 - 1],
    FD.TYPE_SFIXED32: [0, -2**31], FD.TYPE_SFIXED64: [0, -2**63],
}
_INT_RANGE = {
    FD.TYPE_INT32: (-2**31, 2**31 - 1), FD.TYPE_SINT32: (-2**31, 2**31 - 1), FD.TYPE_SFIXED32: (-2**31, 2**31 - 1),
    FD.TYPE_INT64: (-2**63, 2**63 - 1), FD.TYPE_SINT64: (-2**63, 2**63 - 1), FD.TYPE_SFIXED64: (-2**63, 2**63 - 1),
    FD.TYPE_UINT32: (0, 2**32 - 1), FD.TYPE_FIXED32: (0, 2**32 - 1),
    FD.TYPE_UINT64: (0, 2**64 - 1), FD.TYPE_FIXED64: (0, 2**64 - 1),
}
_WORDS = ["", "interact", "interact-marginal", "human_history", "robot_history", "candidates", "human_future",
          "FP32", "FP64", "INT32", "INT64", "BOOL", "BYTES", "FP16", "fp32", "1", "2", "0", "-1", "latest",
          "99999999999999999999", "a\nb", "\x00", "\u00fc\u4e2d", "\U0001f916", " ", "x" * 129, "y" * 5000]


def floats(width: int = 64):
    edges = _FLOAT_EDGES if width == 32 else _DOUBLE_EDGES
    return st.one_of(st.sampled_from(edges), st.floats(-2.0, 2.0, width=width),
                     st.floats(allow_nan=True, allow_infinity=True, width=width))


def scalar(fd):
    """A strategy for one value of a scalar field, from its declared type."""
    if fd.type == FD.TYPE_ENUM:
        return st.one_of(st.sampled_from([v.number for v in fd.enum_type.values]), st.integers(-2**31, 2**31 - 1))
    return typed(fd.type)


def typed(kind: int):
    """A strategy for values of a protobuf scalar type (``FieldDescriptor.TYPE_*``, not enums)."""
    if kind == FD.TYPE_FLOAT:
        return floats(32)
    if kind == FD.TYPE_DOUBLE:
        return floats(64)
    if kind in _INT_RANGE:
        lo, hi = _INT_RANGE[kind]
        return st.one_of(st.sampled_from(_INT_EDGES[kind]), st.integers(lo, hi), st.integers(max(lo, -3), 70))
    if kind == FD.TYPE_BOOL:
        return st.booleans()
    if kind == FD.TYPE_STRING:
        return st.one_of(st.sampled_from(_WORDS), st.text(max_size=40))
    if kind == FD.TYPE_BYTES:
        return st.one_of(st.binary(max_size=64), st.integers(0, 200).map(lambda n: bytes(4 * n)))
    raise TypeError(kind)


_SHAPES = [(15, 9, 3), (15, 2, 3), (15, 7), (2, 3), (9, 3), (7,), (1, 15, 9, 3), (1, 15, 2, 3), (1, 4, 2, 3),
           (), (0,), (0, 3), (1,), (14, 9, 3), (16, 9, 3), (15, 9, 4), (2, 2), (3, 2), (8,), (6,),
           (1,) * 17, (1,) * 70, (2**31 - 1, 2), (0, 2**31 - 1), (-1, 3), (2**16, 2**16), (1, 257, 2, 3),
           (65, 15, 9, 3), (1, 0, 2, 3), (4194305,)]


@st.composite
def tensor_values(draw, shape):
    """Values for a tensor of ``shape``: the right count or not, ordinary or not."""
    size = math.prod(shape) if shape and min(shape) >= 0 else 0
    count = draw(st.one_of(st.just(size), st.integers(0, 40))) if size <= 4096 else draw(st.integers(0, 40))
    if draw(st.booleans()):
        base = np.asarray(draw(st.lists(st.floats(-2.0, 2.0, width=32), min_size=1, max_size=4)), np.float32)
        values = np.resize(base, count).tolist()
        for _ in range(draw(st.integers(0, 3)) if count else 0):
            values[draw(st.integers(0, count - 1))] = draw(floats(32))
        return values
    return draw(st.lists(floats(32), min_size=min(count, 16), max_size=min(count, 16))) if count <= 16 else [0.0] * count


@st.composite
def interact_tensor(draw):
    shape = draw(st.one_of(st.sampled_from(_SHAPES), st.lists(typed(FD.TYPE_INT32), max_size=5).map(tuple)))
    return pb.Tensor(shape=shape, data=draw(tensor_values(shape)))


_DTYPES = {"FP32": ("fp32_contents", np.float32), "FP64": ("fp64_contents", np.float64),
           "INT32": ("int_contents", np.int32), "INT64": ("int64_contents", np.int64)}


@st.composite
def infer_input(draw):
    """A KServe input tensor with raw contents of a drawn size, or typed contents."""
    name = draw(st.sampled_from(["human_history", "robot_history", "candidates", "extra", "", "human_history"]))
    datatype = draw(st.sampled_from(["FP32"] * 4 + ["FP64", "INT32", "INT64", "BOOL", "BYTES", "", "fp32"]))
    shape = draw(st.one_of(st.sampled_from(_SHAPES), st.lists(typed(FD.TYPE_INT64), max_size=5).map(tuple)))
    tensor = kpb.ModelInferRequest.InferInputTensor(name=name, datatype=datatype, shape=shape)
    size = math.prod(shape) if shape and min(shape) >= 0 else 0
    itemsize = np.dtype(_DTYPES.get(datatype, ("", np.float32))[1]).itemsize
    raw = None
    if draw(st.booleans()) or datatype not in _DTYPES:
        n = draw(st.one_of(st.just(size * itemsize), st.integers(0, 64))) if size <= 200_000 else draw(
            st.integers(0, 64))
        values = np.zeros(n // itemsize * itemsize, np.uint8)
        raw = values.tobytes()
        if datatype in ("FP32", "FP64") and n:
            array = np.frombuffer(bytearray(raw), _DTYPES[datatype][1])
            array[:] = draw(st.sampled_from([0.5, math.nan, math.inf, 1e30, -0.0]))
            raw = array.tobytes()
    else:
        name_of, dtype = _DTYPES[datatype]
        count = draw(st.one_of(st.just(size), st.integers(0, 20))) if size <= 4096 else draw(st.integers(0, 20))
        element = floats(32 if dtype is np.float32 else 64) if dtype in (np.float32, np.float64) else st.integers(
            -2**31, 2**31 - 1)
        values = [draw(element)] * count if count > 16 else draw(st.lists(element, min_size=count, max_size=count))
        getattr(tensor.contents, name_of).extend(values)
    return tensor, raw


# --- valid requests, and descriptor-driven damage -------------------------------------------------------


def valid_forecast(k: int = 3) -> pb.ForecastRequest:
    return grpc_request(k)


def valid_infer(k: int = 3) -> kpb.ModelInferRequest:
    arrays = {name: value[None] for name, value in scene(k).items()}
    request = kpb.ModelInferRequest(model_name="interact")
    for name, value in arrays.items():
        request.inputs.add(name=name, datatype="FP32", shape=value.shape)
        request.raw_input_contents.append(np.ascontiguousarray(value, "<f4").tobytes())
    return request


def _repeated(fd) -> bool:
    is_repeated = getattr(fd, "is_repeated", None)
    return is_repeated if isinstance(is_repeated, bool) else fd.label == FD.LABEL_REPEATED


def _set_scalar(message, fd, draw) -> None:
    if _repeated(fd):
        values = draw(st.lists(scalar(fd), max_size=6))
        del getattr(message, fd.name)[:]
        getattr(message, fd.name).extend(values)
    else:
        setattr(message, fd.name, draw(scalar(fd)))


def _random_message(draw, message, depth: int = 0) -> None:
    """Fill ``message`` with random fields from its descriptor (any subset, any values)."""
    for fd in message.DESCRIPTOR.fields:
        if not draw(st.booleans()):
            continue
        if fd.type != FD.TYPE_MESSAGE:
            _set_scalar(message, fd, draw)
        elif fd.message_type.GetOptions().map_entry:
            target = getattr(message, fd.name)
            for key in draw(st.lists(st.sampled_from(["binary_data_size", "timeout", "binary_data", "x", ""]),
                                     max_size=2)):
                entry = target[key]
                if entry.DESCRIPTOR.fields and depth < 3:
                    _random_message(draw, entry, depth + 1)
        elif fd.message_type.full_name == "interact.v1.Tensor":
            if _repeated(fd):
                getattr(message, fd.name).extend(draw(st.lists(interact_tensor(), max_size=2)))
            else:
                getattr(message, fd.name).CopyFrom(draw(interact_tensor()))
        elif depth < 3:
            if _repeated(fd):
                for _ in range(draw(st.integers(0, 3))):
                    _random_message(draw, getattr(message, fd.name).add(), depth + 1)
            else:
                _random_message(draw, getattr(message, fd.name), depth + 1)


def _mutate(draw, message, depth: int = 0) -> str:
    """Set one field somewhere in ``message`` to a drawn value of its type (or clear it); its path."""
    fields = list(message.DESCRIPTOR.fields)
    if not fields:
        return "(no fields)"
    fd = draw(st.sampled_from(fields))
    if fd.type == FD.TYPE_MESSAGE and not fd.message_type.GetOptions().map_entry and depth < 4 and draw(st.booleans()):
        if _repeated(fd):
            items = getattr(message, fd.name)
            if len(items) and draw(st.booleans()):
                i = draw(st.integers(0, len(items) - 1))
                return f"{fd.name}[{i}]." + _mutate(draw, items[i], depth + 1)
            if fd.message_type.full_name == "interact.v1.Tensor":
                items.add().CopyFrom(draw(interact_tensor()))
            else:
                _random_message(draw, items.add(), depth + 1)
            return f"{fd.name}[+]"
        return f"{fd.name}." + _mutate(draw, getattr(message, fd.name), depth + 1)
    choice = draw(st.integers(0, 9))
    if choice == 0:
        message.ClearField(fd.name)
        return f"{fd.name}=cleared"
    if fd.type != FD.TYPE_MESSAGE:
        _set_scalar(message, fd, draw)
    elif fd.message_type.full_name == "interact.v1.Tensor":
        target = getattr(message, fd.name)
        if _repeated(fd):
            target.add().CopyFrom(draw(interact_tensor()))
        else:
            target.CopyFrom(draw(interact_tensor()))
    elif fd.message_type.full_name == "inference.ModelInferRequest.InferInputTensor":
        tensor, raw = draw(infer_input())
        message.inputs.append(tensor)
        if raw is not None and draw(st.booleans()):
            message.raw_input_contents.append(raw)
    elif fd.message_type.GetOptions().map_entry:
        entry = getattr(message, fd.name)[draw(st.sampled_from(["binary_data_size", "timeout", "x"]))]
        _random_message(draw, entry, depth + 1)
    elif _repeated(fd):
        _random_message(draw, getattr(message, fd.name).add(), depth + 1)
    else:
        _random_message(draw, getattr(message, fd.name), depth + 1)
    return fd.name


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


@st.composite
def unknown_fields(draw) -> bytes:
    """Fields no message declares: every wire type, valid and not (groups nested past any limit)."""
    out = b""
    for _ in range(draw(st.integers(1, 4))):
        number = draw(st.one_of(st.integers(16, 2000), st.just(2**29 - 1), st.integers(1, 15)))
        wire = draw(st.sampled_from([0, 1, 2, 5, 2, 0, 3, 6, 7]))
        tag = _varint(number << 3 | wire)
        if wire == 0:
            out += tag + _varint(draw(st.integers(0, 2**64 - 1)))
        elif wire == 1:
            out += tag + struct.pack("<d", draw(floats()))
        elif wire == 5:
            out += tag + struct.pack("<f", draw(floats(32)))
        elif wire == 2:
            payload = draw(st.binary(max_size=32))
            out += tag + _varint(draw(st.one_of(st.just(len(payload)), st.integers(0, 2**32)))) + payload
        elif wire == 3:
            depth = draw(st.sampled_from([1, 5, 101, 2000]))
            out += (tag * depth) + _varint(number << 3 | 4) * depth
        else:
            out += tag + draw(st.binary(max_size=8))
    return out


@st.composite
def on_the_wire(draw, message) -> tuple[bytes, str]:
    """``message`` serialised, then maybe damaged: unknown fields, truncation or flipped bytes."""
    data = message.SerializeToString()
    how = draw(st.sampled_from(["as is"] * 5 + ["unknown fields", "unknown fields", "truncated", "flipped",
                                                "garbage"]))
    if how == "unknown fields":
        extra = draw(unknown_fields())
        data = extra + data if draw(st.booleans()) else data + extra
    elif how == "truncated" and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif how == "flipped" and data:
        data = bytearray(data)
        for _ in range(draw(st.integers(1, 6))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
        data = bytes(data)
    elif how == "garbage":
        data = draw(st.binary(max_size=512))
    return data, how


UNARY = {
    "/interact.v1.ForecastService/Forecast": (valid_forecast, pb.ForecastRequest, pb.ForecastResponse),
    "/inference.GRPCInferenceService/ModelInfer": (valid_infer, kpb.ModelInferRequest, kpb.ModelInferResponse),
    "/interact.v1.ForecastService/GetModel": (lambda: pb.GetModelRequest(name="interact"), pb.GetModelRequest,
                                              pb.ModelInfo),
    "/inference.GRPCInferenceService/ModelMetadata": (lambda: kpb.ModelMetadataRequest(name="interact"),
                                                      kpb.ModelMetadataRequest, kpb.ModelMetadataResponse),
    "/inference.GRPCInferenceService/ModelReady": (lambda: kpb.ModelReadyRequest(name="interact"),
                                                   kpb.ModelReadyRequest, kpb.ModelReadyResponse),
}
_UNARY_WEIGHTS = ["/interact.v1.ForecastService/Forecast"] * 4 + ["/inference.GRPCInferenceService/ModelInfer"] * 4 + [
    "/interact.v1.ForecastService/GetModel", "/inference.GRPCInferenceService/ModelMetadata",
    "/inference.GRPCInferenceService/ModelReady"]


@st.composite
def unary_case(draw) -> tuple[str, bytes, str]:
    """(method, request bytes, what was done to it)."""
    method = draw(st.sampled_from(_UNARY_WEIGHTS))
    make, request_type, _ = UNARY[method]
    if draw(st.integers(0, 4)) == 0:
        message = request_type()
        _random_message(draw, message)
        what = ["random"]
    else:
        message = make()
        what = [_mutate(draw, message) for _ in range(draw(st.integers(1, 3)))]
    data, how = draw(on_the_wire(message))
    return method, data, f"{'; '.join(what)} ({how})"


def call_unary(channel, tally: Tally, method: str, data: bytes, what: str = "") -> grpc.StatusCode:
    """One raw call; counted, and checked: a fine status, no traceback, a response that parses."""
    try:
        answer = channel.unary_unary(method)(data, timeout=30)
    except grpc.RpcError as error:
        code, details = error.code(), error.details() or ""
        tally.count("grpc", code.name)
        if code not in GRPC_FINE or "Traceback" in details:
            tally.fail("grpc", f"{method} {what}: {code.name} {details[:200]!r} for {data[:80]!r}")
        return code
    tally.count("grpc", "OK")
    try:
        UNARY[method][2].FromString(answer)
    except Exception as error:  # noqa: BLE001 - any parse failure is a finding
        tally.fail("grpc", f"{method} {what}: OK answer that does not parse ({error})")
    return grpc.StatusCode.OK


# --- streams --------------------------------------------------------------------------------------------


def _tensor(array) -> pb.Tensor:
    array = np.asarray(array, np.float32)
    return pb.Tensor(shape=array.shape, data=array.ravel().tolist())


def observation(t: float, robot: str = "keypoints", human_value: float = 0.5) -> pb.StreamRequest:
    o = pb.Observation(t=t, human=_tensor(np.full(HUMAN, human_value)))
    if robot == "keypoints":
        o.robot_keypoints.CopyFrom(_tensor(np.zeros(KEYPOINTS)))
    else:
        o.robot_joint_positions.CopyFrom(_tensor([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]))
    return pb.StreamRequest(observation=o)


def burst(times, robot: str = "keypoints") -> pb.StreamRequest:
    """Observations at ``times`` in one ObservationBurst."""
    n = len(times)
    b = pb.ObservationBurst(t=list(times), human=_tensor(np.full((n, *HUMAN), 0.5)))
    if robot == "keypoints":
        b.robot_keypoints.CopyFrom(_tensor(np.zeros((n, *KEYPOINTS))))
    else:
        b.robot_joint_positions.CopyFrom(_tensor(np.tile([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], (n, 1))))
    return pb.StreamRequest(observations=b)


def good_candidates(k: int = 2) -> pb.CandidateSet:
    return pb.CandidateSet(candidates=[pb.Candidate(id=f"g{i}", keypoints=_tensor(np.full(KEYPOINTS, 0.1 * i)))
                                       for i in range(k)])


@st.composite
def stream_step(draw, clock: list) -> list:
    """One client message for a stream (as bytes) and how ``clock`` (the last good time) moves."""
    kind = draw(st.sampled_from(["next"] * 6 + ["duplicate", "older", "future", "odd time", "robot joints",
                                                "candidates", "bad candidates", "settings", "descriptor",
                                                "garbage", "combined", "burst", "burst", "odd burst",
                                                "bad burst"]))
    t = clock[0]
    if kind == "next":
        clock[0] = t + draw(st.sampled_from([1 / 15, 1 / 30, 1 / 120, 0.2, 0.6]))
        return [(observation(clock[0]).SerializeToString(), kind)]
    if kind == "duplicate":
        return [(observation(t).SerializeToString(), kind)]
    if kind == "older":
        return [(observation(t - draw(st.sampled_from([1e-3, 1.0, 1e6]))).SerializeToString(), kind)]
    if kind == "future":
        clock[0] = t + draw(st.sampled_from([1e3, 1e6, 1e9]))
        return [(observation(clock[0]).SerializeToString(), kind)]
    if kind == "odd time":
        return [(observation(draw(st.sampled_from([math.nan, math.inf, -math.inf, -1e308]))).SerializeToString(),
                 kind)]
    if kind == "robot joints":
        clock[0] = t + 1 / 15
        return [(observation(clock[0], robot="joints").SerializeToString(), kind)]
    if kind == "candidates":
        return [(pb.StreamRequest(candidate_set=good_candidates(draw(st.integers(1, 4)))).SerializeToString(), kind)]
    if kind == "bad candidates":
        message = pb.StreamRequest(candidate_set=good_candidates(2))
        _mutate(draw, message.candidate_set)
        return [(message.SerializeToString(), kind)]
    if kind == "settings":
        s = pb.StreamSettings(
            model=draw(st.sampled_from(MODELS + ("", "nope", "interact\n"))),
            version=draw(st.sampled_from([0, 0, 1, 2, -1, 2**63 - 1])),
            max_rate_hz=draw(st.sampled_from([0.0, 0.0, 5.0, 15.0, 1e9, -1.0, math.nan, math.inf])),
            max_gap_s=draw(st.sampled_from([0.0, 0.0, 0.5, 2.0, 10.0, 11.0, -0.1, math.nan])),
        )
        if draw(st.booleans()):
            s.robot_base_pose.CopyFrom(pb.Pose(position=draw(st.sampled_from([[0, 0, 0], [0.5, 0, 0], [1e9, 0, 0]])),
                                               quaternion=draw(st.sampled_from([[0, 0, 0, 1], [0, 0, 0, 0],
                                                                                [math.nan, 0, 0, 1], [0, 0, 1]]))))
        return [(pb.StreamRequest(settings=s).SerializeToString(), kind)]
    if kind == "descriptor":
        message = pb.StreamRequest()
        if draw(st.booleans()):
            _random_message(draw, message)
        else:
            message.CopyFrom(observation(t + 1 / 15))
            _mutate(draw, message)
        data, how = draw(on_the_wire(message))
        return [(data, f"{kind} ({how})")]
    if kind == "garbage":
        return [(draw(st.binary(min_size=1, max_size=128)), kind)]
    if kind == "burst":
        n = draw(st.integers(1, 16))
        times = t + np.arange(1, n + 1) * draw(st.sampled_from([1 / 120, 1 / 15, 0.2]))
        clock[0] = float(times[-1])
        return [(burst(times.tolist(), draw(st.sampled_from(["keypoints"] * 3 + ["joints"]))).SerializeToString(), kind)]
    if kind == "odd burst":  # times that repeat, go back, jump, or are not numbers; none, or past the limit
        times = draw(st.sampled_from([
            [t + 0.01, t + 0.01], [t + 0.02, t + 0.01], [t + 0.01, t + 5.0], [t, t + 0.01], [t - 1.0, t + 0.01],
            [t + 0.01, math.nan], [math.inf], [], (t + np.arange(1, 1300) / 120).tolist(),
        ]))
        return [(burst(times).SerializeToString(), kind)]
    if kind == "bad burst":  # a good burst with one to three fields set to random or boundary values
        message = burst([t + 1 / 120, t + 2 / 120])
        if draw(st.booleans()):
            message.observation.CopyFrom(observation(t + 3 / 120).observation)
        else:
            _mutate(draw, message.observations)
        return [(message.SerializeToString(), kind)]
    clock[0] = t + 1 / 15  # combined: settings, candidates and an observation in one message
    message = observation(clock[0])
    message.candidate_set.CopyFrom(good_candidates(2))
    message.settings.CopyFrom(pb.StreamSettings(model=draw(st.sampled_from(MODELS))))
    return [(message.SerializeToString(), kind)]


@st.composite
def stream_case(draw) -> tuple[list, str]:
    """(messages, ending): 1-25 random steps; ending "half-close" or "cancel"."""
    clock = [draw(st.sampled_from([0.0, 1.7e9, 12345.678]))]
    messages = []
    for _ in range(draw(st.integers(1, 25))):
        messages += draw(stream_step(clock))
    ending = draw(st.sampled_from(["half-close"] * 4 + ["cancel"]))
    return messages, ending


def recovery(last_t: float) -> list:
    """A good second after whatever came before: default settings, candidates, 16 observations after a gap."""
    start = last_t + 20.0
    out = [(pb.StreamRequest(settings=pb.StreamSettings(), candidate_set=good_candidates(2)).SerializeToString(),
            "recover settings")]
    out += [(observation(start + i / 15).SerializeToString(), "recover") for i in range(16)]
    return out


def run_stream(channel, tally: Tally, messages: list, ending: str, last_t: float) -> None:
    """Send ``messages`` on one stream; half-closed streams get the good second and must forecast it."""
    stream = channel.stream_stream("/interact.v1.ForecastService/StreamForecast")
    plan = list(messages)
    if ending == "half-close":
        plan += recovery(last_t)
    first_good = len(messages) + 1  # the index of the first recovery observation
    release = threading.Event()

    def requests():
        for data, _ in plan:
            yield data
        if ending == "cancel":
            release.wait(10)

    with tally.lock:
        tally.cases["stream messages sent"] += len(plan)
    call = stream(requests(), timeout=60)
    got_forecast_after = False
    try:
        for i, raw in enumerate(call):
            response = pb.StreamResponse.FromString(raw)
            code = pb.StreamStatusCode.Name(response.status.code)
            tally.count("stream", code)
            if response.status.code in STREAM_BAD:
                index = response.message_index
                kind = plan[index][1] if index < len(plan) else "?"
                tally.fail("stream", f"{code} for message {index} ({kind}): {response.status.message!r} "
                                     f"bytes {plan[index][0][:80]!r}" if index < len(plan) else code)
            if response.message_index >= len(plan):
                tally.fail("stream", f"answer for message {response.message_index} of {len(plan)}")
            if response.status.code == pb.STREAM_STATUS_OK:
                if response.message_index >= first_good:
                    got_forecast_after = True
                if len(response.forecast.forecasts) < 1:
                    tally.fail("stream", "an OK answer without forecasts")
            if ending == "cancel" and i >= len(messages) // 2:
                break
    except grpc.RpcError as error:
        tally.count("stream-call", error.code().name)
        if error.code() not in GRPC_FINE and error.code() != grpc.StatusCode.CANCELLED:
            tally.fail("stream", f"call ended {error.code().name} {error.details()!r}")
        elif ending == "half-close" and error.code() != grpc.StatusCode.CANCELLED:
            tally.fail("stream", f"a half-closed stream ended {error.code().name}: {error.details()!r}")
        return
    finally:
        if ending == "cancel":
            call.cancel()
            release.set()
    if ending == "cancel":
        tally.count("stream-call", "CANCELLED")
        return
    tally.count("stream-call", call.code().name)
    if call.code() != grpc.StatusCode.OK:
        tally.fail("stream", f"a half-closed stream ended {call.code().name}")
    elif not got_forecast_after:
        tally.fail("stream", f"no forecast for the good second after: {[k for _, k in messages]}")


# --- HTTP -----------------------------------------------------------------------------------------------

HTTP_PATHS = ["/v1/forecast"] * 5 + ["/v2/models/interact/infer"] * 3 + [
    "/v2/models/interact/versions/1/infer", "/v2/repository/index", "/v2/repository/models/interact/load"]


def _nest(depth: int, kind: str) -> bytes:
    if kind == "arrays":
        return b"[" * depth + b"]" * depth
    if kind == "objects":
        return b'{"a":' * depth + b"1" + b"}" * depth
    return b'[{"a":' * (depth // 2) + b"0" + b"}]" * (depth // 2)


@st.composite
def hostile_body(draw) -> tuple[bytes, str]:
    """A body outside the schema (bytes), and what it is."""
    valid = forecast_body(2)
    kind = draw(st.sampled_from(["deep", "deep inside", "number", "long string", "invalid utf-8", "duplicate keys",
                                 "escapes", "not json", "empty", "valid"]))
    if kind == "deep":
        return _nest(draw(st.sampled_from([31, 32, 33, 64, 1023, 1025, 100_000])),
                     draw(st.sampled_from(["arrays", "objects", "mixed"]))), kind
    if kind == "deep inside":
        where = draw(st.sampled_from([b'"human_history":', b'"keypoints":', b'"candidates":']))
        nested = _nest(draw(st.sampled_from([30, 40, 5000])), draw(st.sampled_from(["arrays", "objects", "mixed"])))
        return valid.replace(where, where + nested + b",\"x\":", 1), kind
    if kind == "number":
        number = draw(st.sampled_from([b"1e999", b"-1e999", b"1e-999", b"1E+400", b"9" * 5000, b"-" + b"9" * 400,
                                       b"18446744073709551616", b"0." + b"0" * 5000 + b"1", b"NaN", b"-Infinity",
                                       b"1" + b"0" * 309, b"-0", b"0e0"]))
        where = draw(st.sampled_from([b'"deadline_ms": ', b'[[[', b'"version": ']))
        if where == b"[[[":
            return valid.replace(b"[[[", b"[[[" + number + b",", 1), kind
        return valid[:-1] + b"," + where + number + b"}", kind
    if kind == "long string":
        n = draw(st.sampled_from([129, 10_000, 1_000_000]))
        return valid.replace(b'"c0"', b'"' + b"x" * n + b'"', 1), kind
    if kind == "invalid utf-8":
        junk = draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xf4\x90\x80\x80", b"\x80", b"\x00"]))
        return valid.replace(b'"c0"', b'"c' + junk + b'"', 1), kind
    if kind == "duplicate keys":
        return b'{"model": "interact", "model": 5, ' + valid[1:], kind
    if kind == "escapes":
        escape = draw(st.sampled_from([b"\\ud800", b"\\udc00", b"\\ud800\\udc00", b"\\u0000", b"\\x41", b"\\"]))
        return valid.replace(b'"c0"', b'"c' + escape + b'"', 1), kind
    if kind == "not json":
        return draw(st.binary(min_size=1, max_size=256)), kind
    if kind == "empty":
        return b"", kind
    return valid, kind


@st.composite
def http_case(draw) -> dict:
    """One request: path, body, content type, framing (length, chunked, truncated, slow)."""
    path = draw(st.sampled_from(HTTP_PATHS))
    body, what = draw(hostile_body())
    if path.endswith("/infer") and what == "valid":
        body = draw(st.sampled_from([kserve_binary_body(2)[0], b'{"inputs": []}']))
    content_type = draw(st.sampled_from(["application/json"] * 4 + [None, "text/plain", "application/octet-stream",
                                                                     "application/x-www-form-urlencoded",
                                                                     "multipart/form-data; boundary=x",
                                                                     "application/json; charset=latin-1"]))
    framing = draw(st.sampled_from(["length"] * 4 + ["chunked", "bad chunks", "truncated", "slow", "gzip lie"]))
    offer = draw(st.sampled_from([False] * 4 + [True]))  # to switch to HTTP/2, as Java's HttpClient does
    return {"path": path, "body": body, "what": what, "content_type": content_type, "framing": framing, "offer": offer}


def _head(method: str, path: str, headers: dict, offer: bool = False) -> bytes:
    connection = "close, Upgrade, HTTP2-Settings" if offer else "close"
    lines = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", f"Connection: {connection}"]
    if offer:
        lines += ["Upgrade: h2c", "HTTP2-Settings: AAMAAABkAARAAAAAAAIAAAAA"]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _read_status(sock: socket.socket) -> tuple[int | None, bytes]:
    """The status code and body of the answer (None if the server closed without one)."""
    data = b""
    while True:
        try:
            chunk = sock.recv(65536)
        except (ConnectionResetError, socket.timeout):
            break
        if not chunk:
            break
        data += chunk
    if not data.startswith(b"HTTP/1.1 "):
        return None, data
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head[9:12]), body


def send_http(port: int, case: dict) -> tuple[int | None, bytes]:
    """Send one case on its own connection, with the framing it names; (status, body)."""
    body, framing = case["body"], case["framing"]
    headers = {} if case["content_type"] is None else {"Content-Type": case["content_type"]}
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        try:
            _send_framed(sock, case, headers)
        except OSError:  # a broken pipe or reset, or the half-close of a socket the server already closed
            pass  # the server answered (or closed) before the whole body was sent: read what it said
        return _read_status(sock)


def _send_framed(sock: socket.socket, case: dict, headers: dict) -> None:
    body, framing = case["body"], case["framing"]

    def head() -> bytes:  # once the framing's headers are in
        return _head("POST", case["path"], headers, case.get("offer", False))

    if framing in ("chunked", "bad chunks"):
        headers["Transfer-Encoding"] = "chunked"
        sock.sendall(head())
        pieces = [body[i:i + 4096] for i in range(0, len(body), 4096)]
        for i, piece in enumerate(pieces):
            # bad chunks: sizes that are not hex, negative, past 64 bits, or one short of the data
            bad = (b"zz", b"-1", b"f" * 20, b"%x" % max(0, len(piece) - 1))[i % 4]
            sock.sendall((b"%x" % len(piece) if framing == "chunked" else bad) + b"\r\n" + piece + b"\r\n")
        sock.sendall(b"0\r\n\r\n")
    elif framing == "truncated":
        headers["Content-Length"] = str(len(body) + 100)
        sock.sendall(head() + body)
        sock.shutdown(socket.SHUT_WR)
    elif framing == "slow":
        headers["Content-Length"] = str(len(body))
        sock.sendall(head())
        step = max(1, len(body) // 8)
        for i in range(0, len(body), step):
            sock.sendall(body[i:i + step])
            time.sleep(0.02)
    else:
        headers["Content-Length"] = str(len(body))
        if framing == "gzip lie":
            headers["Content-Encoding"] = "gzip"
        sock.sendall(head() + body)


def _should_forecast(case: dict) -> bool:
    """A valid forecast body, sent as JSON and framed as HTTP/1.1 allows: it must be answered."""
    return (case["path"] == "/v1/forecast" and case["what"] == "valid" and case["content_type"] == "application/json"
            and case["framing"] in ("length", "chunked", "slow"))


def check_http(port: int, tally: Tally, case: dict) -> int | None:
    started = time.monotonic()
    status, body = send_http(port, case)
    took = time.monotonic() - started
    label = "closed" if status is None else status
    tally.count("http", label)
    offer = " offering h2c" if case.get("offer") else ""
    where = f"{case['path']} {case['what']} {case['framing']}{offer} {case['content_type']}: {case['body'][:60]!r}"
    tally.slowest("http", took, where)
    if status is None:
        if case["framing"] not in ("truncated", "bad chunks"):
            tally.fail("http", f"closed without an answer: {where}")
        return None
    if status not in HTTP_FINE:
        tally.fail("http", f"{status} {body[:200]!r} for {where}")
    elif status != 200 and _should_forecast(case):
        tally.fail("http", f"{status} {body[:200]!r} for a valid forecast request: {where}")
    elif 400 <= status < 500 and status not in (405, 408, 431) and not body.startswith(b'{"error"') and not (
            status == 400 and case["framing"] == "bad chunks"):  # uvicorn's own "Invalid HTTP request received."
        tally.fail("http", f"{status} without a JSON error body: {body[:120]!r} for {where}")
    return status


# --- the server's state before and after ---------------------------------------------------------------


@dataclass
class Baseline:
    threads: int
    rss_kb: int
    http_answer: list
    grpc_answer: bytes


def reference_answers(url: str, channel) -> tuple[list, bytes]:
    """A forecast of a fixed scene over HTTP (the forecasts, without timings) and gRPC (the tensors' bytes)."""
    import httpx

    document = httpx.post(url + "/v1/forecast", content=forecast_body(4), timeout=30,
                          headers={"content-type": "application/json"}).json()
    response = pb.ForecastResponse.FromString(
        channel.unary_unary("/interact.v1.ForecastService/Forecast")(grpc_request(4).SerializeToString(), timeout=30))
    tensors = b"".join(f.human_future.SerializeToString() + struct.pack("<dd", f.min_clearance_m,
                                                                          f.min_clearance_time_s)
                       for f in response.forecasts)
    return [document["forecasts"], document["ranking"]], tensors + "/".join(response.ranking).encode()


def baseline(pid: int, url: str, channel) -> Baseline:
    stats = proc_stats(pid)
    http_answer, grpc_answer = reference_answers(url, channel)
    return Baseline(stats["threads"], stats["rss_kb"], http_answer, grpc_answer)


def settle(pid: int, url: str, channel, before: Baseline, timeout: float = 20.0, rss_growth_kb: int = 96 * 1024) -> dict:
    """Wait for the server to be back at ``before``; the differences that remain (empty: all back)."""
    end = time.monotonic() + timeout
    while True:
        metrics = scrape(url)
        stats = proc_stats(pid)
        left = {}
        for name in ("interact_grpc_open_streams", "interact_inflight_requests", "interact_queue_depth"):
            if metric_sum(metrics, name) != 0:
                left[name] = metric_sum(metrics, name)
        if stats["threads"] > before.threads:
            left["threads"] = f"{before.threads} -> {stats['threads']}"
        if stats["rss_kb"] - before.rss_kb > rss_growth_kb:
            left["rss_kb"] = f"{before.rss_kb} -> {stats['rss_kb']}"
        if not left or time.monotonic() > end:
            break
        time.sleep(0.1)
    http_answer, grpc_answer = reference_answers(url, channel)
    if http_answer != before.http_answer:
        left["http forecast"] = "differs from the one before the campaign"
    if grpc_answer != before.grpc_answer:
        left["grpc forecast"] = "differs from the one before the campaign"
    left["_after"] = {"threads": stats["threads"], "rss_mb": round(stats["rss_kb"] / 1024, 1),
                      "rss_before_mb": round(before.rss_kb / 1024, 1), "threads_before": before.threads}
    return left


# --- running a campaign ---------------------------------------------------------------------------------


def _settings(examples: int, seed: int | None):
    # Failures are tallied, not raised: no shrinking to do, and a client-side error is shown as is.
    decorate = settings(max_examples=examples, deadline=None, database=None, print_blob=False,
                        phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))

    def wrap(test):
        test = decorate(test)
        return hypothesis_seed(seed)(test) if seed is not None else test

    return wrap


def campaign_grpc(channel, tally: Tally, examples: int, seed: int | None = 0) -> None:
    @_settings(examples, seed)
    @given(case=unary_case())
    def run(case):
        call_unary(channel, tally, *case)

    run()


def campaign_streams(channel, tally: Tally, examples: int, seed: int | None = 0) -> None:
    @_settings(examples, seed)
    @given(case=stream_case())
    def run(case):
        messages, ending = case
        clock = max([0.0] + [_time_of(data) for data, _ in messages])
        run_stream(channel, tally, messages, ending, clock)

    run()


def _time_of(data: bytes) -> float:
    try:
        message = pb.StreamRequest.FromString(data)
    except Exception:  # noqa: BLE001 - garbage has no time
        return 0.0
    times = [message.observation.t, *message.observations.t]
    return max((t for t in times if abs(t) <= MAX_TIME_S), default=0.0)  # the times a stream can take


def campaign_http(port: int, tally: Tally, examples: int, seed: int | None = 0) -> None:
    @_settings(examples, seed)
    @given(case=http_case())
    def run(case):
        check_http(port, tally, case)

    run()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=300, help="cases per surface (streams: a tenth)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--surfaces", default="grpc,stream,http")
    parser.add_argument("--rounds", type=int, default=1, help="the campaign again on the same server (seed + round)")
    args = parser.parse_args(argv)
    from benchmarks.reliability_harness import start_server

    tally = Tally()
    started = time.monotonic()
    with start_server() as server, \
            grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        url = f"http://127.0.0.1:{server.http_port}"
        reference_answers(url, channel)  # warm: lazily made threads exist before counting
        before = baseline(server.process.pid, url, channel)
        surfaces = args.surfaces.split(",")
        rss_mb = []
        for round_ in range(args.rounds):
            seed = args.seed + round_
            if "grpc" in surfaces:
                campaign_grpc(channel, tally, args.examples, seed)
            if "stream" in surfaces:
                campaign_streams(channel, tally, max(1, args.examples // 10), seed)
            if "http" in surfaces:
                campaign_http(server.http_port, tally, args.examples, seed)
            rss_mb.append(round(proc_stats(server.process.pid)["rss_kb"] / 1024, 1))
        left = settle(server.process.pid, url, channel, before)
        logs = server.log_path.read_text(errors="replace")
    after = left.pop("_after")
    summary = tally.summary() | {"after": after, "rss_mb after each round": rss_mb, "not back to baseline": left,
                                 "tracebacks in the log": logs.count("Traceback"),
                                 "seconds": round(time.monotonic() - started, 1)}
    print(json.dumps(summary, indent=1))
    return 1 if tally.failures or left or summary["tracebacks in the log"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
