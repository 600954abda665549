"""The one validator of forecast requests: given values in, checked float32 arrays out.

Every check raises ``InvalidInput`` with the path of the first offending value, the way a client
indexes its own request (``candidates[1].joint_positions[3]``); ``field`` arguments let a stream put
its candidates under ``candidate_set.candidates``. Pure: nothing here changes state.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from server import validation as v
from server.config import Settings
from server.core import lost_points
from server.core.robot import RobotKinematics
from server.core.types import (
    CANDIDATE_KINDS,
    ArmGoals,
    ArmState,
    CandidatesGiven,
    CandidateSet,
    ForecastQuery,
    ForecastRequest,
    PoseGiven,
    RobotHistoryGiven,
)
from server.errors import InvalidInput
from server.model_card import ModelCard
from server.model_store import ModelVersion

N_ARM_JOINTS = 7  # the bundled Franka arms'; a request's robot description says its own
MAX_DEADLINE_MS = 60_000.0
MAX_SAFETY_MARGIN_M = 10.0
# Inverse kinematics of a request's flange-pose candidates runs on the event loop: past this much of
# it, the remaining pose candidates keep an unknown arm (their arm fields are null) rather than stall.
IK_BUDGET_S = 0.05
COORDINATES = "coordinates (x, y, z)"


class RequestChecks:
    """The checks under one server's limits (coordinate bound, candidate count, default base pose)."""

    def __init__(self, settings: Settings, robot: RobotKinematics):
        self.bound = settings.max_coordinate_m
        self.max_candidates = settings.max_candidates
        self.default_deadline_s = settings.default_deadline_s
        self.robot = robot
        self.default_base_pose = None
        if settings.robot_base_pose is not None:
            pose = np.asarray(settings.robot_base_pose, dtype=np.float64)
            self.default_base_pose = (pose[:3], pose[3:])

    def request(self, query: ForecastQuery, model: ModelVersion, received: float) -> ForecastRequest:
        """A whole forecast request, checked against ``model``'s card."""
        for name in ("human_history", "robot_history", "candidates"):
            if getattr(query, name) is None:
                raise InvalidInput(name, "is required")
        card = model.card
        if query.deadline_ms is None:
            deadline_s = self.default_deadline_s
        else:
            deadline_s = v.positive_number(query.deadline_ms, "deadline_ms", maximum=MAX_DEADLINE_MS) / 1000.0
        human = v.array(
            query.human_history,
            (card.history_frames, len(card.human_joints), 3),
            "human_history",
            names=("frames", "joints", COORDINATES),
            bound=self.bound,
        )
        human, filled = lost_points.fill(human, "human_history", card.human_joints)
        robot_name = self.robot_name(query.robot)
        margin = None
        if query.safety_margin_m is not None:
            margin = v.positive_number(query.safety_margin_m, "safety_margin_m", maximum=MAX_SAFETY_MARGIN_M)
        base_pose = self.base_pose(query.robot_base_pose)
        robot, last_joints = self.robot_history_and_joints(query.robot_history, card, base_pose, robot_name)
        if last_joints is None:  # keypoints as a tracker saw them; joint states are never lost this way
            robot, filled_robot = lost_points.fill(robot, "robot_history.keypoints", card.robot_keypoints, required=False)
            filled += filled_robot
        candidates = self.candidate_set(query.candidates, card, base_pose, robot=robot_name)
        return ForecastRequest(
            model=model,
            human_history=human,
            robot_history=robot,
            candidates=candidates.keypoints,
            candidate_ids=candidates.ids,
            deadline=None if deadline_s is None else received + deadline_s,
            arm=self.arm_state(card, last_joints, candidates.goals, base_pose, robot_name),
            safety_margin_m=margin,
            robot=robot_name,
            filled_points=filled,
        )

    def robot_name(self, given, field: str = "robot") -> str:
        """The robot a request names (a known description), or the server's default."""
        if given is None or given == "":
            return self.robot.robot
        if not isinstance(given, str):
            raise InvalidInput(field, f"must be a robot's name (a string), got {v.describe(given)}")
        return self.robot.description(given, field).name

    def arm_state(
        self, card: ModelCard, last_joints: np.ndarray | None, goals: ArmGoals | None, base_pose, robot: str,
        field: str = "candidates",
    ) -> ArmState | None:
        """The arm for the whole-arm clearance: None unless its last joints are known; flange-pose
        candidates are solved by inverse kinematics seeded from those joints (InvalidInput naming the
        candidate when a pose is out of reach), within ``IK_BUDGET_S`` per request."""
        if last_joints is None or goals is None:
            return None
        if not goals.pose_rows and np.isnan(goals.joints[:, 0]).all():
            return None
        kinematics = self.robot.for_card(card, "robot_history.joint_positions", robot)
        from server.kinematics.poses import base_transform  # importable once for_card built the arm

        joints = goals.joints.copy()
        started = time.perf_counter()
        for row, i in enumerate(goals.pose_rows):
            if time.perf_counter() - started > IK_BUDGET_S:
                break
            joints[i] = kinematics.joints_for_flange_pose(
                goals.positions[row], goals.quaternions[row], last_joints, field=f"{field}[{i}].ee_pose"
            )
        world = base_transform(base_pose, "robot_base_pose")
        return ArmState(robot, kinematics, world, np.asarray(last_joints, dtype=np.float64), joints)

    def base_pose(self, given: PoseGiven | None, field: str = "robot_base_pose"):
        """(position, quaternion) float64, or the server's default when none is given."""
        if given is None:
            return self.default_base_pose
        return v.pose_arrays(given.position, given.quaternion, field, bound=self.bound)

    def robot_history(self, given: RobotHistoryGiven, card: ModelCard, base_pose, robot: str | None = None) -> np.ndarray:
        """[T, P, 3] keypoints from keypoints or joint positions."""
        return self.robot_history_and_joints(given, card, base_pose, robot)[0]

    def robot_history_and_joints(
        self, given: RobotHistoryGiven, card: ModelCard, base_pose, robot: str | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """[T, P, 3] keypoints, and the last observed joint positions [D] when they were given."""
        if given.kind is None:
            raise InvalidInput("robot_history", "give exactly one of keypoints, joint_positions (got none)")
        field = f"robot_history.{given.kind}"
        if given.kind == "keypoints":
            return v.array(
                given.values,
                (card.history_frames, len(card.robot_keypoints), 3),
                field,
                names=("frames", "keypoints", COORDINATES),
                bound=self.bound,
            ), None
        q = v.array(
            given.values,
            (card.history_frames, self.robot.description(robot).dof),
            field,
            names=("frames", "joint positions (rad)"),
            dtype=np.float64,
        )
        return self.robot.from_joints(q, card, base_pose, field, robot=robot), q[-1]

    def candidate_set(
        self,
        given: CandidatesGiven,
        card: ModelCard,
        base_pose,
        field: str = "candidates",
        base_field: str = "robot_base_pose",
        robot: str | None = None,
    ) -> CandidateSet:
        """Candidate ids, their keypoints [K, P, 3] float32 (each kind checked in one batch), and what
        each says of the arm's joints (``ArmGoals``)."""
        ids, kinds, values = given
        count = len(ids)
        if not count:
            raise InvalidInput(field, "must hold at least one candidate")
        if count > self.max_candidates:
            raise InvalidInput(field, f"holds {count} candidates; this server takes at most {self.max_candidates}")
        usual = all(type(c) is str and 0 < len(c) <= v.MAX_ID_LENGTH for c in ids)
        if not (usual and len(set(ids)) == count and None not in kinds):
            _first_bad_candidate(given, field)
        if kinds.count("keypoints") == count:
            groups = {"keypoints": list(range(count)), "joint_positions": [], "ee_pose": []}
        else:
            groups = {kind: [] for kind in CANDIDATE_KINDS}
            for i, kind in enumerate(kinds):
                groups[kind].append(i)

        keypoints = len(card.robot_keypoints)
        out = np.empty((count, keypoints, 3), dtype=np.float32)
        if rows := groups["keypoints"]:
            out[rows] = _all_or_first_error(
                lambda: v.array([values[i] for i in rows], (len(rows), keypoints, 3), "", bound=self.bound),
                rows,
                lambda i: v.array(
                    values[i], (keypoints, 3), f"{field}[{i}].keypoints",
                    names=("keypoints", COORDINATES), bound=self.bound,
                ),
            )
        if groups["keypoints"] and not (groups["joint_positions"] or groups["ee_pose"]):
            return CandidateSet(list(ids), out)
        dof = self.robot.description(robot).dof
        joints = np.full((count, dof), np.nan)
        if rows := groups["joint_positions"]:
            kinematics = self.robot.for_card(card, f"{field}[{rows[0]}].joint_positions", robot)

            def one(i: int) -> np.ndarray:
                where = f"{field}[{i}].joint_positions"
                q = v.array(values[i], (dof,), where, names=("joint positions (rad)",), dtype=np.float64)
                return self.robot.from_joints(q, card, base_pose, where, base_field, robot=robot)[0]

            def batch() -> np.ndarray:
                q = v.array([values[i] for i in rows], (len(rows), dof), "", dtype=np.float64)
                return self.robot.bounded(kinematics.keypoints_from_joints(q, base_pose), "")

            out[rows] = _all_or_first_error(batch, rows, one)
            joints[rows] = np.asarray([values[i] for i in rows], dtype=np.float64)
        positions = quaternions = np.empty((0, 3))
        if rows := groups["ee_pose"]:
            self.robot.for_card(card, f"{field}[{rows[0]}].ee_pose", robot)
            poses = [self._pose_of(values[i], f"{field}[{i}].ee_pose") for i in rows]
            positions, quaternions = np.stack([p for p, _ in poses]), np.stack([q for _, q in poses])
            points = self.robot.from_poses(
                positions, quaternions, card, base_pose, f"{field}.ee_pose", base_field, robot=robot,
            )
            for row, i in enumerate(rows):
                out[i] = self.robot.bounded(points[row], f"{field}[{i}].ee_pose")
        return CandidateSet(list(ids), out, ArmGoals(joints, list(groups["ee_pose"]), positions, quaternions))

    def _pose_of(self, pose, field: str):
        if not isinstance(pose, PoseGiven):
            raise InvalidInput(field, f"must be an object, got {v.describe(pose)}")
        return v.pose_arrays(pose.position, pose.quaternion, field, bound=self.bound)


def _first_bad_candidate(given: CandidatesGiven, field: str) -> None:
    """The error of the first candidate whose id is bad or repeated, or which gives no action."""
    seen: dict[str, int] = {}
    for i, (cid, kind) in enumerate(zip(given.ids, given.kinds)):
        cid = v.identifier(cid, f"{field}[{i}].id")
        if cid in seen:
            raise InvalidInput(f"{field}[{i}].id", f"duplicate id {cid!r} (also candidates[{seen[cid]}].id)")
        seen[cid] = i
        if kind is None:
            raise InvalidInput(f"{field}[{i}]", f"give exactly one of {', '.join(CANDIDATE_KINDS)} (got none)")


def _all_or_first_error(batch: Callable[[], np.ndarray], rows: Sequence[int], one: Callable[[int], np.ndarray]):
    """Check a group of candidates in one vectorised call; on failure, find the first bad one by itself."""
    try:
        return batch()
    except InvalidInput:
        for i in rows:
            one(i)
        raise
