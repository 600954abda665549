"""Kinematics as its own step: joint angles and flange poses into the model's robot keypoints.

One ``FrankaKinematics`` per (robot, keypoint offsets), built on first use (or at warm-up) and shared by
every request; its outputs obey the same coordinate bound as keypoints given directly.
"""

from __future__ import annotations

import threading

import numpy as np

from server.errors import InvalidInput
from server.model_card import ModelCard


class RobotKinematics:
    def __init__(self, robot: str, bound_m: float):
        self.robot = robot
        self.bound_m = bound_m
        self._built: dict[tuple, object] = {}
        self._lock = threading.Lock()

    def for_card(self, card: ModelCard, field: str):
        """The arm's forward kinematics for this card's keypoints; InvalidInput (on ``field``) if unavailable."""
        offsets = card.keypoint_offsets_m
        key = (self.robot, offsets)
        with self._lock:
            kinematics = self._built.get(key)
            if kinematics is None:
                try:
                    from server.kinematics import FrankaKinematics
                except ImportError as error:  # pinocchio missing: keypoint inputs still work
                    raise InvalidInput(field, f"not supported by this server (no kinematics: {error})") from None
                if len(card.robot_keypoints) != 2 or offsets is None:
                    raise InvalidInput(
                        field, f"not supported for model {card.name!r}: its card gives no keypoint offsets"
                    )
                kinematics = FrankaKinematics(self.robot, keypoint_offsets_m=offsets)
                self._built[key] = kinematics
        return kinematics

    def bounded(self, keypoints: np.ndarray, field: str) -> np.ndarray:
        if not np.all(np.abs(keypoints) <= self.bound_m):
            raise InvalidInput(
                field, f"puts the robot beyond the {self.bound_m:g} m bound on coordinates (check robot_base_pose)"
            )
        return np.ascontiguousarray(keypoints, dtype=np.float32)

    def from_joints(
        self, q: np.ndarray, card: ModelCard, base_pose, field: str, base_field: str = "robot_base_pose"
    ) -> np.ndarray:
        """[N, 7] checked joint positions -> [N, P, 3] world-frame keypoints, bounded."""
        points = self.for_card(card, field).keypoints_from_joints(q, base_pose, field=field, base_field=base_field)
        return self.bounded(points, field)

    def from_poses(
        self, position: np.ndarray, quaternion: np.ndarray, card: ModelCard, base_pose, field: str,
        base_field: str = "robot_base_pose",
    ) -> np.ndarray:
        """[N, 3] flange positions and [N, 4] quaternions -> [N, P, 3] world-frame keypoints (not bounded)."""
        return self.for_card(card, field).keypoints_from_ee_pose(
            position, quaternion, base_pose, field=field, base_field=base_field
        )
