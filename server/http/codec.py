"""``/v1/forecast`` JSON <-> the core's types.

Decoding checks the document's structure (objects, their keys, which kind of robot input each part
gives) and hands the values on unchecked; ``server.core.checks`` checks the values, with the same
field paths for every protocol. Encoding keeps arrays as numpy (``wire.dumps`` writes them); the
compact answer carries the forecasts as raw float32 bytes after a JSON header instead.
"""

from __future__ import annotations

import time
from typing import Any, Mapping

from fastapi.responses import Response

from server import validation as v
from server.core.types import (
    CANDIDATE_KINDS,
    ROBOT_HISTORY_KINDS,
    CandidatesGiven,
    ForecastQuery,
    ForecastRequest,
    ForecastResult,
    PoseGiven,
    RobotHistoryGiven,
    Timing,
)
from server.errors import InvalidInput
from server.http.tensors import HEADER_LENGTH
from server.http.wire import OCTET_STREAM, dumps

REQUEST_FIELDS = (
    "model", "version", "human_history", "robot_history", "robot_base_pose", "candidates", "deadline_ms", "robot",
    "safety_margin_m",
)
POSE_FIELDS = ("position", "quaternion")


def model_of(document: Any) -> tuple[str | None, int | str | None]:
    """The model name and version a request document names (None: the defaults)."""
    if not isinstance(document, Mapping):
        raise InvalidInput("body", f"must be a JSON object, got {v.describe(document)}")
    name, version = document.get("model"), document.get("version")
    if name is not None and not isinstance(name, str):
        raise InvalidInput("model", f"must be a model name (a string), got {v.describe(name)}")
    if version is not None and not (
        (isinstance(version, int) and not isinstance(version, bool) and version >= 1)
        or (isinstance(version, str) and (version.isdigit() or version == "latest"))
    ):
        raise InvalidInput("version", f'must be a positive integer or "latest", got {version!r}')
    return name, version


def query_of(document: Any) -> ForecastQuery:
    """A request document as the core's query; InvalidInput for a wrong structure."""
    name, version = model_of(document)
    v.obj(document, "", allowed=REQUEST_FIELDS, required=("human_history", "robot_history", "candidates"))
    robot = document["robot_history"]
    v.obj(robot, "robot_history", allowed=ROBOT_HISTORY_KINDS)
    kind = v.one_of(robot, "robot_history", ROBOT_HISTORY_KINDS)
    base_pose = document.get("robot_base_pose")
    return ForecastQuery(
        human_history=document["human_history"],
        robot_history=RobotHistoryGiven(kind, robot[kind]),
        candidates=_candidates(document["candidates"]),
        model=name,
        version=version,
        robot_base_pose=None if base_pose is None else pose_of(base_pose, "robot_base_pose"),
        deadline_ms=document.get("deadline_ms"),
        robot=document.get("robot"),
        safety_margin_m=document.get("safety_margin_m"),
    )


def checked_request(service, document: Any, received: float | None = None) -> ForecastRequest:
    """A request document resolved and checked as ``POST /v1/forecast`` does it, without running it."""
    model = service.resolve(*model_of(document))
    query = query_of(document)
    return service.checks.request(query, model, time.monotonic() if received is None else received)


def pose_of(value: Any, field: str) -> PoseGiven:
    v.obj(value, field, allowed=POSE_FIELDS, required=POSE_FIELDS)
    return PoseGiven(value["position"], value["quaternion"])


def _candidates(value: Any) -> CandidatesGiven:
    if not isinstance(value, (list, tuple)):
        raise InvalidInput("candidates", f"must be a list of candidate objects, got {v.describe(value)}")
    ids, kinds, values = [], [], []
    for i, candidate in enumerate(value):
        if type(candidate) is dict and len(candidate) == 2 and "id" in candidate and candidate.get("keypoints") is not None:
            kind, given = "keypoints", candidate["keypoints"]  # the usual shape: nothing more to look at
        else:
            field = f"candidates[{i}]"
            v.obj(candidate, field, allowed=("id", *CANDIDATE_KINDS), required=("id",))
            kind = v.one_of(candidate, field, CANDIDATE_KINDS)
            given = pose_of(candidate[kind], f"{field}.ee_pose") if kind == "ee_pose" else candidate[kind]
        ids.append(candidate["id"])
        kinds.append(kind)
        values.append(given)
    return CandidatesGiven(ids, kinds, values)


def timing_document(timing: Timing) -> dict[str, float]:
    return {"queue": round(timing.queue_ms, 3), "compute": round(timing.compute_ms, 3), "total": round(timing.total_ms, 3)}


def result_document(result: ForecastResult) -> dict[str, Any]:
    """The ``/v1/forecast`` response; arrays stay numpy. The arm's fields are null where its joints are
    unknown; ``unsafe`` is null when no safety margin was asked for."""
    clearance = result.min_clearance_m.tolist()
    when = result.min_clearance_time_s.tolist()
    arm = _nullable(result.arm_min_clearance_m, len(clearance))
    arm_when = _nullable(result.arm_min_clearance_time_s, len(clearance))
    links = result.arm_closest_link or [None] * len(clearance)
    unsafe = [None] * len(clearance) if result.unsafe is None else result.unsafe.tolist()
    return {
        "model": result.model,
        "version": result.version,
        "rate_hz": result.rate_hz,
        "joints": result.joints,
        "robot": result.robot,
        "forecasts": [
            {
                "id": cid,
                "human_future": result.human_future[k],
                "min_clearance_m": clearance[k],
                "min_clearance_time_s": when[k],
                "arm_min_clearance_m": arm[k],
                "arm_min_clearance_time_s": arm_when[k],
                "arm_closest_link": links[k],
                "unsafe": unsafe[k],
            }
            for k, cid in enumerate(result.candidate_ids)
        ],
        "ranking": result.ranking,
        "timing_ms": timing_document(result.timing),
        "filled_points": result.filled_points,
    }


def compact_document(result: ForecastResult) -> dict[str, Any]:
    """The compact answer's JSON header: the usual document with every forecast's ``human_future``
    moved to the bytes after it, and their layout under a top-level ``human_future``."""
    document = result_document(result)
    for forecast in document["forecasts"]:
        del forecast["human_future"]
    document["human_future"] = {"shape": list(result.human_future.shape), "datatype": "FP32"}
    return document


def compact_response(result: ForecastResult) -> Response:
    """The answer for ``Accept: application/octet-stream``: the JSON header (its length in
    ``Inference-Header-Content-Length``, as in the KServe binary extension), then the forecasts
    [K, H, J, 3] as little-endian float32, in one copy: writing ~26,000 floats as JSON text at K = 64
    costs more than the model."""
    header = dumps(compact_document(result))
    futures = result.human_future.astype("<f4", copy=False).tobytes()
    return Response(header + futures, media_type=OCTET_STREAM, headers={HEADER_LENGTH: str(len(header))})


def _nullable(values, count: int) -> list:
    """Floats with NaN as None (JSON null); all None when there are no values."""
    if values is None:
        return [None] * count
    return [None if x != x else x for x in values.tolist()]
