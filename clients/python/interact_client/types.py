"""The client's vocabulary: candidates going in, forecasts coming out, as plain dataclasses.

Both transports (HTTP and gRPC) turn their wire formats into these, so planner code never depends on
which one it talks to.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RATE_HZ = 15.0
HISTORY_FRAMES = 15
HORIZON_FRAMES = 15
HUMAN_JOINTS = (
    "BackTop", "LShoulderBack", "RShoulderBack", "LElbowOut", "RElbowOut",
    "LWristOut", "RWristOut", "LHandOut", "RHandOut",
)
ROBOT_KEYPOINTS = ("finger_base", "grasp_point")


def as_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """`value` as a float64 array of exactly `shape`, or a ValueError that names the field."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {list(shape)}, got {list(array.shape)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: values must be finite")
    return array


@dataclass(frozen=True)
class Pose:
    """A rigid pose in the world frame: position [x, y, z] in metres, quaternion [x, y, z, w]."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @classmethod
    def of(cls, value, name: str = "pose") -> "Pose":
        """Accept a Pose, a {"position", "quaternion"} mapping or 7 numbers x,y,z,qx,qy,qz,qw."""
        if isinstance(value, Pose):
            return value
        if isinstance(value, dict):
            position = as_array(value.get("position"), (3,), f"{name}.position")
            quaternion = as_array(value.get("quaternion", (0, 0, 0, 1)), (4,), f"{name}.quaternion")
        else:
            flat = as_array(value, (7,), name)
            position, quaternion = flat[:3], flat[3:]
        return cls(tuple(map(float, position)), tuple(map(float, quaternion)))

    def to_json(self) -> dict:
        return {"position": list(self.position), "quaternion": list(self.quaternion)}


@dataclass(frozen=True)
class Candidate:
    """A planned robot action: where the end effector should be at t + 1 s. Use a subclass."""

    id: str


@dataclass(frozen=True)
class KeypointCandidate(Candidate):
    """The two end-effector keypoints [2, 3] (finger base, grasp point), world frame."""

    keypoints: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "keypoints", as_array(self.keypoints, (2, 3), f"candidates[{self.id}].keypoints"))


@dataclass(frozen=True)
class JointCandidate(Candidate):
    """The robot's joint angles in radians (7 for the Franka arms; as many as the robot description
    the request names has); the server's kinematics give the keypoints and the whole arm's clearance."""

    joint_positions: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        name = f"candidates[{self.id}].joint_positions"
        object.__setattr__(self, "joint_positions", as_array(self.joint_positions, (np.size(self.joint_positions),), name))


@dataclass(frozen=True)
class PoseCandidate(Candidate):
    """A flange pose in the world frame; the server's kinematics give the keypoints."""

    ee_pose: Pose = None

    def __post_init__(self):
        object.__setattr__(self, "ee_pose", Pose.of(self.ee_pose, f"candidates[{self.id}].ee_pose"))


def candidate(id: str, value) -> Candidate:
    """One candidate from a bare value: [2, 3] keypoints, [7] joint angles, or a Pose / pose mapping."""
    if isinstance(value, Candidate):
        return value
    if isinstance(value, (Pose, dict)):
        return PoseCandidate(str(id), value)
    shape = np.shape(value)
    if shape == (2, 3):
        return KeypointCandidate(str(id), value)
    if shape == (7,):
        return JointCandidate(str(id), value)
    raise ValueError(
        f"candidates[{id}]: expected keypoints [2, 3], joint positions [7] or a Pose, got shape {list(shape)}"
    )


def candidate_list(candidates) -> list[Candidate]:
    """Candidates from a mapping id -> value, or a sequence of Candidate objects; ids must be unique."""
    if isinstance(candidates, dict):
        out = [candidate(k, v) for k, v in candidates.items()]
    else:
        out = [c if isinstance(c, Candidate) else _typed_error(c) for c in candidates]
    if not out:
        raise ValueError("candidates: at least one candidate is needed")
    ids = [c.id for c in out]
    if len(set(ids)) != len(ids):
        raise ValueError(f"candidates: ids must be unique, got {ids}")
    return out


def _typed_error(value):
    raise ValueError(f"candidates: a list must hold Candidate objects, got {type(value).__name__}")


@dataclass(frozen=True)
class RobotHistory:
    """The robot's last second: keypoints [15, 2, 3] or joint angles [15, D] (D = 7 for the Franka arms)."""

    kind: str  # "keypoints" | "joint_positions"
    values: np.ndarray = field(repr=False)

    @classmethod
    def of(cls, value) -> "RobotHistory":
        if isinstance(value, RobotHistory):
            return value
        if isinstance(value, dict):
            if len(value) != 1 or next(iter(value)) not in ("keypoints", "joint_positions"):
                raise ValueError('robot_history: give exactly one of "keypoints" or "joint_positions"')
            kind, raw = next(iter(value.items()))
        else:
            kind = "joint_positions" if np.ndim(value) == 2 else "keypoints"
            raw = value
        shape = (HISTORY_FRAMES, 2, 3) if kind == "keypoints" else (HISTORY_FRAMES, np.shape(raw)[-1] if np.ndim(raw) == 2 else 7)
        return cls(kind, as_array(raw, shape, f"robot_history.{kind}"))


@dataclass(frozen=True)
class ForecastRequest:
    """A validated request, independent of the wire format."""

    human_history: np.ndarray
    robot_history: RobotHistory
    candidates: list[Candidate]
    model: str | None = None
    version: int | None = None
    robot_base_pose: Pose | None = None
    robot: str | None = None  # a robot description the server knows (None: the server's default)
    safety_margin_m: float | None = None  # forecasts with less clearance say unsafe

    @classmethod
    def build(cls, human_history, robot_history, candidates, *, model=None, version=None, robot_base_pose=None,
              robot=None, safety_margin_m=None):
        if safety_margin_m is not None and not (np.isfinite(safety_margin_m) and safety_margin_m > 0):
            raise ValueError(f"safety_margin_m: must be a positive number, got {safety_margin_m!r}")
        return cls(
            human_history=as_array(human_history, (HISTORY_FRAMES, len(HUMAN_JOINTS), 3), "human_history"),
            robot_history=RobotHistory.of(robot_history),
            candidates=candidate_list(candidates),
            model=model or None,
            version=int(version) if version else None,
            robot_base_pose=None if robot_base_pose is None else Pose.of(robot_base_pose, "robot_base_pose"),
            robot=robot or None,
            safety_margin_m=None if safety_margin_m is None else float(safety_margin_m),
        )


@dataclass(frozen=True)
class Timing:
    """Server-side time spent waiting for a worker, computing, and in all (milliseconds)."""

    queue_ms: float
    compute_ms: float
    total_ms: float


@dataclass(frozen=True)
class CandidateForecast:
    """The person's forecast [15, 9, 3] (15 Hz, from 1/15 s after the last history frame) for one
    candidate, and how close they come to it: to the end effector's keypoints, and (where the server
    knows the arm's joints) to every link of the arm; ``unsafe`` against the request's safety margin."""

    id: str
    human_future: np.ndarray = field(repr=False)
    min_clearance_m: float
    min_clearance_time_s: float
    arm_min_clearance_m: float | None = None  # None: the arm's joints are unknown (keypoint input)
    arm_min_clearance_time_s: float | None = None
    arm_closest_link: str | None = None
    unsafe: bool | None = None  # None: no safety margin was asked for

    @property
    def clearance_m(self) -> float:
        """The clearance the server ranks by: the arm's where known, else the keypoints'."""
        return self.min_clearance_m if self.arm_min_clearance_m is None else self.arm_min_clearance_m


@dataclass(frozen=True)
class ForecastResult:
    """One answer: a forecast per candidate (request order) and the ids ranked safest first."""

    model: str
    version: int
    rate_hz: float
    joints: tuple[str, ...]
    forecasts: tuple[CandidateForecast, ...]
    ranking: tuple[str, ...]
    timing: Timing
    round_trip_ms: float = 0.0  # measured by the client, retries included
    attempts: int = 1
    robot: str | None = None  # the robot description the server used for joint and pose inputs
    filled_points: int = 0  # history points sent as [0, 0, 0] (lost markers) that the server filled

    def __getitem__(self, candidate_id: str) -> CandidateForecast:
        for forecast in self.forecasts:
            if forecast.id == candidate_id:
                return forecast
        raise KeyError(candidate_id)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(f.id for f in self.forecasts)

    @property
    def safest(self) -> CandidateForecast:
        return self[self.ranking[0]]

    def futures(self) -> np.ndarray:
        """All forecasts stacked, [K, 15, 9, 3], in request order."""
        return np.stack([f.human_future for f in self.forecasts])

    def clearances(self) -> dict[str, float]:
        return {f.id: f.min_clearance_m for f in self.forecasts}

    def arm_clearances(self) -> dict[str, float | None]:
        return {f.id: f.arm_min_clearance_m for f in self.forecasts}

    @property
    def unsafe(self) -> tuple[str, ...]:
        """Ids of the candidates below the request's safety margin."""
        return tuple(f.id for f in self.forecasts if f.unsafe)


@dataclass(frozen=True)
class ModelInfo:
    """What the server says about one loaded model."""

    name: str
    version: int
    versions: tuple[int, ...]
    conditional: bool
    ready: bool
    description: str = ""
    rate_hz: float = RATE_HZ
    history_frames: int = HISTORY_FRAMES
    horizon_frames: int = HORIZON_FRAMES
    human_joints: tuple[str, ...] = HUMAN_JOINTS
    robot_keypoints: tuple[str, ...] = ROBOT_KEYPOINTS


@dataclass(frozen=True)
class Health:
    """Liveness (the process answers) and readiness (models loaded and warmed up)."""

    live: bool
    ready: bool
    detail: str = ""  # why not, when either is false
