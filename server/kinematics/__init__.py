"""Franka forward kinematics: joint states or flange poses to the model's robot keypoints."""

from server.kinematics.franka import (
    FLANGE_FRAME,
    JOINT_NAMES,
    LINK_NAMES,
    ROBOT_KEYPOINT_OFFSETS_M,
    ROBOTS,
    FrankaKinematics,
    base_transform,
    urdf_path,
)

__all__ = [
    "FLANGE_FRAME",
    "JOINT_NAMES",
    "LINK_NAMES",
    "ROBOT_KEYPOINT_OFFSETS_M",
    "ROBOTS",
    "FrankaKinematics",
    "base_transform",
    "urdf_path",
]
