"""Arm kinematics: joint states or flange poses to the model's robot keypoints, link capsules, IK;
poses and base placements as requests give them (poses.py)."""

from server.kinematics.arm import ArmKinematics
from server.kinematics.franka import (
    FLANGE_FRAME,
    JOINT_NAMES,
    LINK_NAMES,
    ROBOT_KEYPOINT_OFFSETS_M,
    ROBOTS,
    FrankaKinematics,
    urdf_path,
)
from server.kinematics.poses import base_transform

__all__ = [
    "ArmKinematics",
    "FLANGE_FRAME",
    "JOINT_NAMES",
    "LINK_NAMES",
    "ROBOT_KEYPOINT_OFFSETS_M",
    "ROBOTS",
    "FrankaKinematics",
    "base_transform",
    "urdf_path",
]
