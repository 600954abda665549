"""The HTTP API's JSON bodies, to and from the client's dataclasses, and the compact forecast answer
(a JSON header, then the forecasts as raw float32 bytes)."""

from __future__ import annotations

import json

import numpy as np

from .types import (
    CandidateForecast, ForecastRequest, ForecastResult, JointCandidate, KeypointCandidate,
    ModelInfo, PoseCandidate, Timing, HUMAN_JOINTS, ROBOT_KEYPOINTS, RATE_HZ, HISTORY_FRAMES, HORIZON_FRAMES,
)


def _candidate(c) -> dict:
    if isinstance(c, KeypointCandidate):
        return {"id": c.id, "keypoints": c.keypoints.tolist()}
    if isinstance(c, JointCandidate):
        return {"id": c.id, "joint_positions": c.joint_positions.tolist()}
    if isinstance(c, PoseCandidate):
        return {"id": c.id, "ee_pose": c.ee_pose.to_json()}
    raise TypeError(f"unknown candidate type {type(c).__name__}")


def request_body(request: ForecastRequest) -> dict:
    body = {
        "human_history": request.human_history.tolist(),
        "robot_history": {request.robot_history.kind: request.robot_history.values.tolist()},
        "candidates": [_candidate(c) for c in request.candidates],
    }
    if request.model:
        body["model"] = request.model
    if request.version:
        body["version"] = request.version
    if request.robot_base_pose is not None:
        body["robot_base_pose"] = request.robot_base_pose.to_json()
    if request.robot:
        body["robot"] = request.robot
    if request.safety_margin_m is not None:
        body["safety_margin_m"] = request.safety_margin_m
    return body


def _number(value) -> float | None:
    return None if value is None else float(value)


def forecast_result(body: dict, round_trip_ms: float = 0.0, attempts: int = 1,
                    futures: np.ndarray | None = None) -> ForecastResult:
    """The typed answer of a JSON body, or of a compact answer's header with its ``futures`` [K, H, J, 3]."""
    timing = body.get("timing_ms") or {}
    if futures is None:
        futures = [np.asarray(f["human_future"], dtype=np.float64) for f in body["forecasts"]]
    return ForecastResult(
        model=body["model"],
        version=int(body["version"]),
        rate_hz=float(body.get("rate_hz", RATE_HZ)),
        joints=tuple(body.get("joints", HUMAN_JOINTS)),
        forecasts=tuple(
            CandidateForecast(
                id=str(f["id"]),
                human_future=future,
                min_clearance_m=float(f["min_clearance_m"]),
                min_clearance_time_s=float(f["min_clearance_time_s"]),
                arm_min_clearance_m=_number(f.get("arm_min_clearance_m")),
                arm_min_clearance_time_s=_number(f.get("arm_min_clearance_time_s")),
                arm_closest_link=f.get("arm_closest_link"),
                unsafe=f.get("unsafe"),
            )
            for f, future in zip(body["forecasts"], futures)
        ),
        ranking=tuple(map(str, body.get("ranking", ()))),
        timing=Timing(
            queue_ms=float(timing.get("queue", 0.0)),
            compute_ms=float(timing.get("compute", 0.0)),
            total_ms=float(timing.get("total", 0.0)),
        ),
        round_trip_ms=round_trip_ms,
        attempts=attempts,
        robot=body.get("robot"),
        filled_points=int(body.get("filled_points", 0)),
    )


def compact_forecast_result(body: bytes, header_length: int) -> ForecastResult:
    """The typed answer of ``Accept: application/octet-stream``: the JSON header's fields, and the
    bytes after it as float32 forecasts in the shape the header gives (no per-value parsing)."""
    if not 0 < header_length <= len(body):
        raise ValueError(f"the answer's header length {header_length} does not fit its {len(body)} bytes")
    header = json.loads(body[:header_length])
    layout = header["human_future"]
    if layout.get("datatype") != "FP32":
        raise ValueError(f"the forecasts are {layout.get('datatype')!r}, not FP32")
    shape = tuple(int(n) for n in layout["shape"])
    futures = np.frombuffer(body, dtype="<f4", offset=header_length).astype(np.float32).reshape(shape)
    return forecast_result(header, futures=futures)


def model_info(m: dict) -> ModelInfo:
    """One entry of `GET /v1/models`: a model with its versions, their load states and cards."""
    entries = m.get("versions") or []
    ready = [e["version"] for e in entries if e.get("state") == "ready"]
    latest = m.get("latest") or (ready[-1] if ready else (entries[-1]["version"] if entries else 0))
    card = next((e.get("card") for e in entries if e["version"] == latest and e.get("card")), None) or {}
    contract = card.get("contract", {})
    return ModelInfo(
        name=m["name"],
        version=int(latest),
        versions=tuple(int(e["version"]) for e in entries),
        conditional=bool(card.get("conditional", True)),
        ready=bool(ready),
        description=str(card.get("description", "")),
        rate_hz=float(contract.get("rate_hz", RATE_HZ)),
        history_frames=int(contract.get("history_frames", HISTORY_FRAMES)),
        horizon_frames=int(contract.get("horizon_frames", HORIZON_FRAMES)),
        human_joints=tuple(contract.get("human_joints", HUMAN_JOINTS)),
        robot_keypoints=tuple(contract.get("robot_keypoints", ROBOT_KEYPOINTS)),
    )


def models(body) -> list[ModelInfo]:
    items = body.get("models", []) if isinstance(body, dict) else body
    return [model_info(m) for m in items]
