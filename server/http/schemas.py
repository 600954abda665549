"""Typed schemas of the HTTP API, for the OpenAPI document and ``/docs`` only.

The routes do not validate through these models (that would build a Python object per float on the
hot path); ``server.http.codec`` and ``server.core.checks`` check requests into numpy and say which field
is wrong. Keep these in step with those checks: they are the published contract.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field

# The contract of the bundled models (15 frames at 15 Hz, 9 joints, 2 robot keypoints, 7 arm joints)
# and the server's default bounds (max_coordinate_m, max_candidates, the deadline limit).
HISTORY_FRAMES, HUMAN_JOINTS, ROBOT_KEYPOINTS, ARM_JOINTS = 15, 9, 2, 7
MAX_COORDINATE_M, MAX_CANDIDATES, MAX_DEADLINE_MS, MAX_SAFETY_MARGIN_M = 100.0, 256, 60_000.0, 10.0

Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Vector3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]  # an input point: bounded
Point3 = Annotated[list[float], Field(min_length=3, max_length=3)]  # an output point: forecasts may go past


def _example_request() -> dict[str, Any]:
    """A person standing 1 m in front of a still robot, and two candidate goals."""
    pose = [
        [1.0, 0.0, 1.45],
        [1.0, 0.18, 1.4],
        [1.0, -0.18, 1.4],
        [0.95, 0.25, 1.15],
        [0.95, -0.25, 1.15],
        [0.85, 0.25, 0.95],
        [0.85, -0.25, 0.95],
        [0.8, 0.25, 0.88],
        [0.8, -0.25, 0.88],
    ]
    keypoints = [[0.35, 0.0, 1.0], [0.49, 0.0, 1.0]]
    return {
        "model": "interact",
        "human_history": [pose] * 15,
        "robot_history": {"keypoints": [keypoints] * 15},
        "candidates": [
            {"id": "reach-left", "keypoints": [[0.5, 0.3, 1.0], [0.64, 0.3, 1.0]]},
            {"id": "home", "joint_positions": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]},
            {"id": "shelf", "ee_pose": {"position": [0.45, -0.2, 0.6], "quaternion": [1.0, 0.0, 0.0, 0.0]}},
        ],
        "deadline_ms": 50,
    }


EXAMPLE_FORECAST_REQUEST = _example_request()


class Pose(BaseModel):
    """A rigid pose: position in metres, unit quaternion in xyzw order (normalised by the server)."""

    model_config = ConfigDict(extra="forbid")
    position: Vector3 = Field(examples=[[0.0, 0.0, 0.0]])
    quaternion: list[float] = Field(
        min_length=4, max_length=4, description="x, y, z, w (not all zero)", examples=[[0.0, 0.0, 0.0, 1.0]]
    )


class RobotHistory(BaseModel):
    """The robot over the same 1 s as the human history: give exactly one of the two."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"minProperties": 1, "maxProperties": 1})
    keypoints: Annotated[
        list[Annotated[list[Vector3], Field(min_length=ROBOT_KEYPOINTS, max_length=ROBOT_KEYPOINTS)]],
        Field(min_length=HISTORY_FRAMES, max_length=HISTORY_FRAMES),
    ] = Field(None, description="15 frames x 2 keypoints (finger base, grasp point) x xyz, world frame, metres")
    joint_positions: Annotated[
        list[Annotated[list[float], Field(min_length=ARM_JOINTS, max_length=ARM_JOINTS)]],
        Field(min_length=HISTORY_FRAMES, max_length=HISTORY_FRAMES),
    ] = Field(None, description="15 frames x 7 Franka joint angles (rad), turned into keypoints by forward kinematics")


class Candidate(BaseModel):
    """A candidate robot action: where the end effector will be at t + 1 s. Give exactly one form."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"minProperties": 2, "maxProperties": 2})
    id: str = Field(min_length=1, max_length=128, description="unique within the request")
    keypoints: Annotated[list[Vector3], Field(min_length=ROBOT_KEYPOINTS, max_length=ROBOT_KEYPOINTS)] = Field(
        None, description="2 keypoints x xyz, world frame, metres"
    )
    joint_positions: Annotated[list[float], Field(min_length=ARM_JOINTS, max_length=ARM_JOINTS)] = Field(
        None, description="7 Franka joint angles (rad)"
    )
    ee_pose: Pose = Field(None, description="flange (panda_link8) pose in the robot base frame")


class ForecastRequest(BaseModel):
    """``POST /v1/forecast``: one scene, up to ``max_candidates`` candidate robot actions."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [EXAMPLE_FORECAST_REQUEST]})
    model: Optional[str] = Field(None, description="model name (default: the server's default model)")
    version: Optional[Union[int, str]] = Field(None, description='model version (default: latest ready; or "latest")')
    human_history: Annotated[
        list[Annotated[list[Vector3], Field(min_length=HUMAN_JOINTS, max_length=HUMAN_JOINTS)]],
        Field(min_length=HISTORY_FRAMES, max_length=HISTORY_FRAMES),
    ] = Field(description="15 frames (1 s at 15 Hz, oldest first) x 9 joints x xyz, world frame (z-up), metres")
    robot_history: RobotHistory
    robot_base_pose: Optional[Pose] = Field(
        None, description="robot base (panda_link0) in the world, for joint and pose inputs (default: server setting)"
    )
    candidates: list[Candidate] = Field(min_length=1, max_length=MAX_CANDIDATES, description="ids unique")
    deadline_ms: Optional[float] = Field(
        None, gt=0, le=MAX_DEADLINE_MS, description="answer within this many ms of receipt or not at all (504)"
    )
    robot: Optional[str] = Field(
        None, description="robot description for joint and pose inputs (GET /v1/robots; default: the server's)"
    )
    safety_margin_m: Optional[float] = Field(
        None, gt=0, le=MAX_SAFETY_MARGIN_M,
        description="forecasts whose clearance (the arm's where known, else the keypoints') is below it say unsafe",
    )


class CandidateForecast(BaseModel):
    id: str
    human_future: list[list[Point3]] = Field(description="15 future frames x 9 joints x xyz, world frame, metres")
    min_clearance_m: float = Field(description="smallest distance from any forecast joint to the robot's keypoints")
    min_clearance_time_s: float = Field(description="when that distance occurs, seconds from now")
    arm_min_clearance_m: Optional[float] = Field(
        description="smallest distance from any forecast joint to any link's capsule surface, the arm moving in joint "
        "space from its last observed joints to the candidate's; null where the arm's joints are unknown "
        "(keypoint history or keypoint candidate)"
    )
    arm_min_clearance_time_s: Optional[float] = Field(description="when that distance occurs, seconds from now")
    arm_closest_link: Optional[str] = Field(description="the link that comes closest")
    unsafe: Optional[bool] = Field(
        description="clearance (the arm's where known, else the keypoints') below safety_margin_m; null without a margin"
    )


class TimingMs(BaseModel):
    queue: float
    compute: float
    total: float


class ForecastResponse(BaseModel):
    model: str
    version: int
    rate_hz: float
    joints: list[str]
    robot: Optional[str] = Field(None, description="the robot description used for joint and pose inputs")
    forecasts: list[CandidateForecast] = Field(description="in request order")
    ranking: list[str] = Field(
        description="candidate ids, safest (largest clearance: the arm's where known, else the keypoints') first"
    )
    timing_ms: TimingMs
    filled_points: int = Field(
        0, description="points of the histories sent as [0, 0, 0], a tracker's mark of a lost marker, that were "
        "filled from the same point's tracked frames before the model ran"
    )


class ErrorBody(BaseModel):
    error: str = Field(description="what went wrong; for a bad field, '<field>: <reason>'")
    code: str = Field(
        description="invalid_input, malformed_body, model_not_found, payload_too_large, overloaded, "
        "not_ready, deadline_exceeded, internal"
    )
    field: Optional[str] = Field(None, description="path of the offending field, e.g. candidates[1].keypoints[0][2]")
    reason: Optional[str] = None
    retry_after_ms: Optional[float] = None


class ReadyFlag(BaseModel):
    """A readiness answer: the status code is the answer (200 ready, 400 not), the body repeats it."""

    ready: bool


class LiveFlag(BaseModel):
    live: bool


class ModelVersionListing(BaseModel):
    version: int
    state: Literal["loading", "warming", "ready", "failed", "unavailable"]
    reason: Optional[str] = Field(None, description="why a version is not serving (or a refused reload)")
    card: Optional[dict[str, Any]] = Field(None, description="the model card (no file names)")


class ModelListing(BaseModel):
    name: str
    latest: Optional[int] = Field(description="highest ready version; null when none is ready")
    default: bool
    versions: list[ModelVersionListing]


class ModelsResponse(BaseModel):
    default_model: str
    models: list[ModelListing]


class RobotCapsule(BaseModel):
    link: str = Field(description="the link it bounds (what arm_closest_link reports)")
    frame: str = Field(description="the URDF frame the segment is fixed in")
    from_: list[float] = Field(alias="from", description="segment start, metres, in the frame")
    to: list[float] = Field(description="segment end, metres, in the frame")
    radius_m: float


class RobotKeypoints(BaseModel):
    names: list[str]
    axis: list[float] = Field(description="the approach axis in the flange frame")
    offsets_m: list[float] = Field(description="each keypoint's distance past the flange along that axis")


class RobotListing(BaseModel):
    name: str
    title: str
    default: bool
    base_frame: str
    flange_frame: str
    joints: list[str] = Field(description="in the order of joint_positions")
    joint_limits_rad: Optional[list[list[float]]] = Field(description="[lower, upper] per joint, from the URDF")
    keypoints: RobotKeypoints
    capsules: list[RobotCapsule]
    sources: dict[str, str] = Field(description="where each part of the description comes from")
    chain: Optional[dict[str, Any]] = Field(
        description="for drawing: each joint's parent (0: the base) and constant placement (4 x 4 row-major, "
        "then a turn about z), and each capsule's segment in its joint's frame"
    )


class RobotsResponse(BaseModel):
    default_robot: str
    robots: list[RobotListing]


# --- KServe v2 ---------------------------------------------------------------------------------------


class TensorMetadata(BaseModel):
    name: str
    datatype: str
    shape: list[int] = Field(description="-1 marks a dynamic axis")


class ServerMetadata(BaseModel):
    name: str
    version: str
    extensions: list[str]


class ModelMetadata(BaseModel):
    name: str
    versions: list[str]
    platform: str
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata]


class InferInputTensor(BaseModel):
    name: str
    shape: list[int]
    datatype: Literal["FP32"]
    parameters: Optional[dict[str, Any]] = Field(None, description='{"binary_data_size": n} for binary data')
    data: Optional[list[Any]] = Field(None, description="row-major values, flat or nested")


class InferRequestedOutput(BaseModel):
    name: str
    parameters: Optional[dict[str, Any]] = Field(None, description='{"binary_data": true} for binary data')


class InferRequest(BaseModel):
    """KServe v2 inference request. Binary tensors follow the JSON header; its length goes in the
    ``Inference-Header-Content-Length`` header."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "1",
                    "inputs": [
                        {"name": "human_history", "shape": [1, 15, 9, 3], "datatype": "FP32", "data": [0.0] * 405},
                        {"name": "robot_history", "shape": [1, 15, 2, 3], "datatype": "FP32", "data": [0.0] * 90},
                        {"name": "candidates", "shape": [1, 2, 2, 3], "datatype": "FP32", "data": [0.0] * 12},
                    ],
                }
            ]
        }
    )
    id: Optional[str] = None
    parameters: Optional[dict[str, Any]] = Field(None, description="timeout (µs), binary_data_output (bool)")
    inputs: list[InferInputTensor]
    outputs: Optional[list[InferRequestedOutput]] = None


class InferOutputTensor(BaseModel):
    name: str
    shape: list[int]
    datatype: str
    parameters: Optional[dict[str, Any]] = None
    data: Optional[list[float]] = None


class InferResponse(BaseModel):
    model_name: str
    model_version: str
    id: Optional[str] = None
    parameters: Optional[dict[str, Any]] = None
    outputs: list[InferOutputTensor]


# --- model repository (Triton's extension) -------------------------------------------------------


class RepositoryIndexEntry(BaseModel):
    name: str
    version: str
    state: Literal["READY", "LOADING", "UNAVAILABLE"]
    reason: Optional[str] = None


class RepositoryVersionResult(BaseModel):
    name: str
    version: int
    result: Literal["ok", "unchanged", "failed", "loading", "unloaded", "forgotten"]
    state: str
    reason: Optional[str] = None


class RepositoryLoadResponse(BaseModel):
    name: str
    versions: list[RepositoryVersionResult]


class RepositoryLoadError(ErrorBody):
    name: Optional[str] = None
    versions: Optional[list[RepositoryVersionResult]] = None


REQUEST_SCHEMAS = (ForecastRequest, InferRequest)

# Answers the routes give that their decorators do not declare, added to the OpenAPI document by
# ``server.http.app`` so that every documented response is the one sent: {(method, path): {status:
# (model, description)}}.
_READY = {200: (ReadyFlag, "Ready"), 400: (ReadyFlag, "Not ready (still loading, failed or shutting down)")}
RESPONSE_OVERRIDES = {
    ("get", "/v2/health/live"): {200: (LiveFlag, "Live"), 400: (LiveFlag, "Not live")},
    ("get", "/v2/health/ready"): _READY,
    ("get", "/v2/models/{name}/ready"): _READY,
    ("get", "/v2/models/{name}/versions/{version}/ready"): _READY,
    ("get", "/v1/models"): {200: (ModelsResponse, "Every model, its versions and their states")},
    ("get", "/v1/models/{name}"): {200: (ModelListing, "One model, its versions and their states")},
    ("get", "/v1/robots"): {200: (RobotsResponse, "Every robot description the server knows")},
}
# Every route may answer these (authentication on; the early refusal of the HTTP middleware).
COMMON_RESPONSES = {
    401: (ErrorBody, "No valid bearer token (authentication is on)"),
}
INFERENCE_RESPONSES = {
    413: (ErrorBody, "Body over the size limit"),
    415: (ErrorBody, "A Content-Encoding other than gzip, deflate or identity"),
    503: (ErrorBody, "Queue full or not ready; see Retry-After"),
}
RESPONSE_MODELS = (
    ReadyFlag, LiveFlag, ModelsResponse, ModelListing, RobotsResponse, ErrorBody, RepositoryLoadError
)
