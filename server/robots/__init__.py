"""Robot descriptions as data: one folder per arm (``robot.json`` + its URDF), bundled or configured."""

from server.robots.description import (
    BUNDLED_DIR,
    Capsule,
    DescriptionError,
    RobotDescription,
    bundled,
    discover,
    load_description,
)

__all__ = ["BUNDLED_DIR", "Capsule", "DescriptionError", "RobotDescription", "bundled", "discover", "load_description"]
