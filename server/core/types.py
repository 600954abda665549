"""The core's values: what an adapter decodes a request into, and what the core answers.

Adapters fill the *given* types (``ForecastQuery`` and its parts) from their wire format without
checking values; ``server.core.checks`` turns them into the checked ``ForecastRequest`` (float32
arrays in the model card's layout) or raises ``InvalidInput`` naming the field by its request path.
Array-like fields may hold numpy arrays or nested lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from server.model_store import ModelVersion

ROBOT_HISTORY_KINDS = ("keypoints", "joint_positions")
CANDIDATE_KINDS = ("keypoints", "joint_positions", "ee_pose")


class PoseGiven(NamedTuple):
    """A pose as sent: position [3] and quaternion [4] (xyzw), not yet checked."""

    position: Any
    quaternion: Any


class RobotHistoryGiven(NamedTuple):
    """The robot's last second as sent: ``kind`` is one of ``ROBOT_HISTORY_KINDS`` (None: none given)."""

    kind: str | None
    values: Any


class CandidatesGiven(NamedTuple):
    """The candidate robot actions as sent, as parallel lists with one entry per candidate: ``ids``,
    ``kinds`` (one of ``CANDIDATE_KINDS``; None: none given) and ``values`` (an array, or a
    ``PoseGiven`` for ``ee_pose``). Columns, so that decoding builds no object per candidate."""

    ids: list
    kinds: list
    values: list


@dataclass
class ForecastQuery:
    """A forecast request as an adapter decoded it (None: the field was not given)."""

    human_history: Any
    robot_history: RobotHistoryGiven | None
    candidates: CandidatesGiven | None
    model: str | None = None
    version: int | str | None = None
    robot_base_pose: PoseGiven | None = None
    deadline_ms: Any = None  # None: the server's default
    robot: Any = None  # a robot description's name; None: the server's default
    safety_margin_m: Any = None  # None: no margin, nothing is marked unsafe


BasePose = tuple  # (position [3], quaternion [4]) float64, checked; None: the world origin


@dataclass(frozen=True)
class ArmGoals:
    """What each checked candidate says of the arm's joints: given joint angles, or a flange pose that
    inverse kinematics turns into them once the arm's last joints are known (its seed)."""

    joints: np.ndarray  # [K, D] float64 checked joint angles; NaN rows: not given as joints
    pose_rows: list[int]  # candidates given as flange poses
    positions: np.ndarray  # [len(pose_rows), 3] float64, base frame
    quaternions: np.ndarray  # [len(pose_rows), 4] float64 xyzw


@dataclass(frozen=True)
class CandidateSet:
    """Checked candidates: ids in request order and where each puts the robot's keypoints."""

    ids: list[str]
    keypoints: np.ndarray  # [K, P, 3] float32, world frame
    goals: ArmGoals | None = None


@dataclass(frozen=True)
class ArmState:
    """The arm where its joints are known: last observed joints and each candidate's goal joints."""

    robot: str
    kinematics: Any  # server.kinematics.ArmKinematics
    world: tuple  # the base in the world: rotation [3, 3] and translation [3] (``base_transform``)
    last: np.ndarray  # [D] float64
    goals: np.ndarray  # [K, D] float64; NaN rows: the arm is unknown for that candidate (keypoints given)


@dataclass
class ForecastRequest:
    """A checked forecast request: world-frame float32 arrays in the model card's layout."""

    model: ModelVersion
    human_history: np.ndarray  # [T, J, 3]
    robot_history: np.ndarray  # [T, P, 3] keypoints
    candidates: np.ndarray  # [K, P, 3] keypoints at t + horizon
    candidate_ids: list[str]
    deadline: float | None  # time.monotonic() seconds
    arm: ArmState | None = None  # None: the arm's joints are unknown (keypoint history)
    safety_margin_m: float | None = None
    robot: str | None = None  # the robot description used for joint and pose inputs
    filled_points: int = 0  # points of the histories that the tracker lost and ``lost_points`` filled

    def feeds(self) -> dict[str, np.ndarray]:
        """The graph's inputs, batch of one."""
        return {
            "human_history": self.human_history[None],
            "robot_history": self.robot_history[None],
            "candidates": self.candidates[None],
        }


@dataclass
class Timing:
    queue_ms: float
    compute_ms: float
    total_ms: float


@dataclass
class ForecastResult:
    """Forecasts per candidate, in request order, with their clearances and the ranking."""

    model: str
    version: int
    rate_hz: float
    joints: list[str]
    candidate_ids: list[str]
    human_future: np.ndarray  # [K, H, J, 3] float32
    min_clearance_m: np.ndarray  # [K]
    min_clearance_time_s: np.ndarray  # [K]
    ranking: list[str]  # candidate ids, safest first (the arm's clearance where known, else the keypoints')
    timing: Timing = field(default_factory=lambda: Timing(0.0, 0.0, 0.0))
    # The whole arm's clearance, where its joints are known (NaN and None elsewhere)
    arm_min_clearance_m: np.ndarray | None = None  # [K]
    arm_min_clearance_time_s: np.ndarray | None = None  # [K]
    arm_closest_link: list | None = None  # [K] link names or None
    unsafe: np.ndarray | None = None  # [K] bool; None: no safety margin was asked for
    robot: str | None = None
    filled_points: int = 0  # lost points of the histories, filled before the model ran

    def arm_known(self, k: int) -> bool:
        return self.arm_min_clearance_m is not None and not np.isnan(self.arm_min_clearance_m[k])
