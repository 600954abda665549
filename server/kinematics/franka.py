"""The Franka arms (FR3 and Panda): their bundled descriptions, and their forward kinematics by name.

The model sees the robot as two points on the end effector's approach axis, in the world frame.
Clients may send joint states (the arm's own telemetry, or a planner's joint-space candidates) or a
flange pose (a Cartesian planner's output); both are turned into the same keypoints, so the server
only ever hands the model points. The arms are described by the bundled folders
``server/robots/fr3`` and ``server/robots/panda`` (``robot.json`` + URDF); any other arm is a folder
of the same form, loaded through ``ArmKinematics``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from server.kinematics.arm import ArmKinematics
from server.kinematics.poses import base_transform
from server.robots import BUNDLED_DIR, load_description

# Must match ROBOT_KEYPOINT_OFFSETS_M of the model card's contract (and the bundled descriptions):
# distances past the flange along the flange's z axis of the finger base and of the grasp point.
ROBOT_KEYPOINT_OFFSETS_M = (0.0584, 0.1984)

ROBOTS = ("fr3", "panda")
N_ARM_JOINTS = 7
JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, N_ARM_JOINTS + 1))
LINK_NAMES = tuple(f"panda_link{i}" for i in range(0, 9))  # panda_link8 is the flange
FLANGE_FRAME = "panda_link8"


def urdf_path(robot: str) -> Path:
    """The bundled URDF of ``robot`` ("fr3" or "panda")."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; supported: {', '.join(ROBOTS)}")
    return BUNDLED_DIR / robot / f"{robot}.urdf"


class FrankaKinematics(ArmKinematics):
    """Forward kinematics of one Franka arm (FR3 or Panda), built once and reused.

    Joint states are the 7 arm joints in radians, panda_joint1 first. Points and poses are returned
    in the world frame (z-up, metres) given by ``base_pose``, the pose of panda_link0 in the world.
    """

    def __init__(self, robot: str = "fr3", keypoint_offsets_m: Sequence[float] = ROBOT_KEYPOINT_OFFSETS_M):
        description = load_description(urdf_path(robot).parent)
        super().__init__(description, keypoint_offsets_m)
        if self.dof != N_ARM_JOINTS or self.joint_names != JOINT_NAMES:
            raise RuntimeError(f"{description.urdf} does not describe the 7 Franka arm joints in order")
        self._link_ids = [self.model.getFrameId(name) for name in LINK_NAMES]

    def link_origins_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ):
        """Origins [N, 9, 3] of panda_link0 .. panda_link8 in the world frame (for drawing and checks)."""
        q = self.check_joints(joint_positions, field)
        rotation, translation = base_transform(base_pose, base_field)
        local = self._placements(q, self._link_ids)[:, :, :3, 3]
        return local @ rotation.T + translation
