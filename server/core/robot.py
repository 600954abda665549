"""Kinematics as its own step: the robots the server knows, and joint angles and flange poses into the
model's robot keypoints.

The robots are description folders (``server.robots``): the bundled ones, then those of the
``robot_paths`` setting. One ``ArmKinematics`` per (robot, keypoint offsets) is built on first use
(or at warm-up) and shared by every request; its outputs obey the same coordinate bound as keypoints
given directly. A request names its robot or gets the server's ``robot`` setting.
"""

from __future__ import annotations

import threading
from typing import Iterable

import numpy as np

from server.errors import InvalidInput
from server.model_card import ModelCard
from server.robots import RobotDescription, bundled, discover


def _folders(paths: str | Iterable) -> list[str]:
    if isinstance(paths, str):
        return [p.strip() for p in paths.split(",") if p.strip()]
    return [str(p) for p in paths]


class RobotKinematics:
    def __init__(self, robot: str, bound_m: float, paths: str | Iterable = ""):
        self.descriptions: dict[str, RobotDescription] = {**bundled(), **discover(_folders(paths))}
        if robot not in self.descriptions:
            raise ValueError(f"robot: unknown robot {robot!r}; known: {', '.join(self.descriptions)}")
        self.robot = robot
        self.bound_m = bound_m
        self._built: dict[tuple, object] = {}
        self._lock = threading.Lock()

    def names(self) -> list[str]:
        return list(self.descriptions)

    def description(self, robot: str | None = None, field: str = "robot") -> RobotDescription:
        """The named robot's description (None: the server's default); InvalidInput on ``field`` if unknown."""
        name = self.robot if robot is None else robot
        found = self.descriptions.get(name) if isinstance(name, str) else None
        if found is None:
            raise InvalidInput(field, f"unknown robot {name!r}; this server knows: {', '.join(self.descriptions)}")
        return found

    def drawing(self, robot: str) -> dict | None:
        """What ``GET /v1/robots`` adds from the URDF: joint limits ([[lower, upper], ...] radians) and
        the chain (``ArmKinematics.chain``); None without kinematics."""
        try:
            from server.kinematics import ArmKinematics
        except ImportError:
            return None
        key = ("drawing", robot)
        with self._lock:
            if key not in self._built:
                arm = ArmKinematics(self.description(robot))
                limits = [[float(a), float(b)] for a, b in zip(arm.lower, arm.upper)]
                self._built[key] = {"joint_limits_rad": limits, "chain": arm.chain()}
            return self._built[key]

    def listing(self) -> dict:
        """Every description with its limits and chain, and the default: the one answer ``GET /v1/robots``
        and gRPC ``ListRobots`` both encode, so the two protocols cannot disagree."""
        listed = []
        for name in self.names():
            entry = self.description(name).public()
            entry["default"] = name == self.robot
            entry.update(self.drawing(name) or {"joint_limits_rad": None, "chain": None})
            listed.append(entry)
        return {"default_robot": self.robot, "robots": listed}

    def for_card(self, card: ModelCard, field: str, robot: str | None = None):
        """The arm's kinematics for this card's keypoints; InvalidInput (on ``field``) if unavailable."""
        description = self.description(robot)
        offsets = description.keypoint_offsets_m
        key = (description.name, offsets)
        with self._lock:
            kinematics = self._built.get(key)
            if kinematics is None:
                try:
                    from server.kinematics import ArmKinematics
                except ImportError as error:  # pinocchio missing: keypoint inputs still work
                    raise InvalidInput(field, f"not supported by this server (no kinematics: {error})") from None
                if card.keypoint_offsets_m is None or len(card.robot_keypoints) != len(offsets):
                    raise InvalidInput(
                        field,
                        f"not supported for model {card.name!r} with robot {description.name!r}: the card's "
                        f"{len(card.robot_keypoints)} keypoints are not the robot's {len(offsets)} on its approach axis",
                    )
                kinematics = ArmKinematics(description, keypoint_offsets_m=offsets)
                self._built[key] = kinematics
        return kinematics

    def bounded(self, keypoints: np.ndarray, field: str) -> np.ndarray:
        if not np.all(np.abs(keypoints) <= self.bound_m):
            raise InvalidInput(
                field, f"puts the robot beyond the {self.bound_m:g} m bound on coordinates (check robot_base_pose)"
            )
        return np.ascontiguousarray(keypoints, dtype=np.float32)

    def from_joints(
        self, q: np.ndarray, card: ModelCard, base_pose, field: str, base_field: str = "robot_base_pose",
        robot: str | None = None,
    ) -> np.ndarray:
        """[N, dof] checked joint positions -> [N, P, 3] world-frame keypoints, bounded."""
        kinematics = self.for_card(card, field, robot)
        points = kinematics.keypoints_from_joints(q, base_pose, field=field, base_field=base_field)
        return self.bounded(points, field)

    def from_poses(
        self, position: np.ndarray, quaternion: np.ndarray, card: ModelCard, base_pose, field: str,
        base_field: str = "robot_base_pose", robot: str | None = None,
    ) -> np.ndarray:
        """[N, 3] flange positions and [N, 4] quaternions -> [N, P, 3] world-frame keypoints (not bounded)."""
        return self.for_card(card, field, robot).keypoints_from_ee_pose(
            position, quaternion, base_pose, field=field, base_field=base_field
        )
