"""Forward kinematics of the Franka arms, from joint states or flange poses to the model's keypoints.

The model sees the robot as two points on the end effector's approach axis, in the world frame.
Clients may send joint states (the arm's own telemetry, or a planner's joint-space candidates) or a
flange pose (a Cartesian planner's output); both are turned into the same keypoints here, so the
server only ever hands the model points.

The arm is described by a bundled URDF (``fr3.urdf`` / ``panda.urdf``) loaded once into a
Pinocchio model; each instance owns one model and one data buffer and reuses them for every call.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from server.errors import InvalidInput
from server.validation import overflow_scale

# Must match ROBOT_KEYPOINT_OFFSETS_M of the model card's contract: distances past the flange
# along the flange's z axis of the finger base and of the grasp point.
ROBOT_KEYPOINT_OFFSETS_M = (0.0584, 0.1984)

ROBOTS = ("fr3", "panda")
N_ARM_JOINTS = 7
JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, N_ARM_JOINTS + 1))
LINK_NAMES = tuple(f"panda_link{i}" for i in range(0, 9))  # panda_link8 is the flange
FLANGE_FRAME = "panda_link8"

# Joint states from float32 telemetry can land a hair outside a limit that is itself a rounded
# number; such values are accepted.
LIMIT_TOLERANCE_RAD = 1e-6
# Below this norm a quaternion carries no usable direction.
MIN_QUATERNION_NORM = 1e-6

_URDF_DIR = Path(__file__).resolve().parent


def urdf_path(robot: str) -> Path:
    """The bundled URDF of ``robot`` ("fr3" or "panda")."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; supported: {', '.join(ROBOTS)}")
    return _URDF_DIR / f"{robot}.urdf"


# --- small numpy helpers -------------------------------------------------------------------------


def quaternions_to_matrices(quaternions: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] from unit quaternions [N, 4] in xyzw order."""
    x, y, z, w = (quaternions[..., k] for k in range(4))
    out = np.empty(quaternions.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrices_to_quaternions(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions [N, 4] (xyzw, w >= 0) from rotation matrices [N, 3, 3]."""
    out = np.empty(rotations.shape[:-2] + (4,))
    for i, rotation in enumerate(rotations.reshape(-1, 3, 3)):
        q = pin.Quaternion(rotation).coeffs()  # Eigen's coefficient order is xyzw
        out.reshape(-1, 4)[i] = q if q[3] >= 0 else -q
    return out


def _row_field(field: str, row: int | None) -> str:
    """The path of one row of a batch: a "{i}" in ``field`` takes the row index, else "[i]" is appended."""
    if "{i}" in field:
        return field.replace("{i}", str(row or 0))
    if row is None:
        return field
    return f"{field}[{row}]"


def _as_float_array(value, field: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except OverflowError:
        raise InvalidInput(field, "a number is beyond the float range") from None
    except (TypeError, ValueError):
        raise InvalidInput(field, "must be an array of numbers") from None
    return array


def _as_batch(value, width: int, field: str, what: str) -> tuple[np.ndarray, bool]:
    """[N, width] float64 from [N, width] or [width]; the flag says whether the input was a batch."""
    array = _as_float_array(value, field)
    if array.ndim not in (1, 2) or array.shape[-1] != width:
        got = "a scalar" if array.ndim == 0 else "shape [" + ", ".join(str(n) for n in array.shape) + "]"
        raise InvalidInput(field, f"expected {width} {what} per row ([N, {width}] or [{width}]), got {got}")
    batched = array.ndim == 2
    if not batched:
        array = array[None]
    bad = ~np.isfinite(array)
    if bad.any():
        row, col = (int(k) for k in np.argwhere(bad)[0])
        raise InvalidInput(
            f"{_row_field(field, row if batched else None)}[{col}]", f"must be finite, got {array[row, col]}"
        )
    return array, batched


def _normalised_quaternions(quaternions: np.ndarray, batched: bool, field: str) -> np.ndarray:
    quaternions = quaternions / overflow_scale(quaternions)[:, None]
    norms = np.linalg.norm(quaternions, axis=1)
    small = norms < MIN_QUATERNION_NORM
    if small.any():
        row = int(np.argmax(small))
        raise InvalidInput(
            _row_field(field, row if batched else None),
            f"quaternion (xyzw) has norm {norms[row]:.3g}; a rotation needs a non-zero quaternion",
        )
    return quaternions / norms[:, None]


def base_transform(base_pose, field: str = "base_pose") -> tuple[np.ndarray, np.ndarray]:
    """Rotation [3, 3] and translation [3] of the robot base in the world frame.

    ``base_pose`` is None (the base is the world origin), 7 numbers (x, y, z, qx, qy, qz, qw), or a
    pair (position [3], quaternion [4] xyzw). The quaternion is normalised.
    """
    if base_pose is None:
        return np.eye(3), np.zeros(3)
    if isinstance(base_pose, (tuple, list)) and len(base_pose) == 2:
        position = _as_float_array(base_pose[0], f"{field}.position")
        quaternion = _as_float_array(base_pose[1], f"{field}.quaternion")
        if position.shape != (3,):
            raise InvalidInput(f"{field}.position", f"expected 3 numbers (x, y, z), got shape {position.shape}")
        if quaternion.shape != (4,):
            raise InvalidInput(f"{field}.quaternion", f"expected 4 numbers (x, y, z, w), got shape {quaternion.shape}")
        pose = np.concatenate([position, quaternion])
        names = [f"{field}.position[{k}]" for k in range(3)] + [f"{field}.quaternion[{k}]" for k in range(4)]
        quaternion_field = f"{field}.quaternion"
    else:
        pose = _as_float_array(base_pose, field)
        if pose.shape != (7,):
            raise InvalidInput(field, f"expected 7 numbers (x, y, z, qx, qy, qz, qw), got shape {pose.shape}")
        names = [f"{field}[{k}]" for k in range(7)]
        quaternion_field = field
    bad = ~np.isfinite(pose)
    if bad.any():
        k = int(np.argmax(bad))
        raise InvalidInput(names[k], f"must be finite, got {pose[k]}")
    quaternion = pose[3:] / overflow_scale(pose[3:])
    norm = float(np.linalg.norm(quaternion))
    if norm < MIN_QUATERNION_NORM:
        raise InvalidInput(
            quaternion_field, f"quaternion (xyzw) has norm {norm:.3g}; a rotation needs a non-zero quaternion"
        )
    x, y, z, w = (float(c) / norm for c in quaternion)
    # One rotation: plain floats are several times faster here than numpy's per-element overhead.
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return rotation, pose[:3].copy()


# --- the arm ---------------------------------------------------------------------------------------


class FrankaKinematics:
    """Forward kinematics of one Franka arm (FR3 or Panda), built once and reused.

    Joint states are the 7 arm joints in radians, panda_joint1 first. Points and poses are returned
    in the world frame (z-up, metres) given by ``base_pose``, the pose of panda_link0 in the world.
    Instances are safe to share between threads (calls on one instance are serialised; each takes
    microseconds).
    """

    def __init__(self, robot: str = "fr3", keypoint_offsets_m: Sequence[float] = ROBOT_KEYPOINT_OFFSETS_M):
        self.robot = robot
        self.model = pin.buildModelFromUrdf(str(urdf_path(robot)))
        self.data = self.model.createData()
        if self.model.nq != N_ARM_JOINTS or tuple(self.model.names[1:]) != JOINT_NAMES:
            raise RuntimeError(f"{urdf_path(robot)} does not describe the 7 Franka arm joints in order")
        self.lower = np.array(self.model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(self.model.upperPositionLimit, dtype=np.float64)
        self.keypoint_offsets_m = np.asarray(keypoint_offsets_m, dtype=np.float64)
        self._flange_id = self.model.getFrameId(FLANGE_FRAME)
        self._link_ids = [self.model.getFrameId(name) for name in LINK_NAMES]
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"FrankaKinematics(robot={self.robot!r})"

    # --- validation --------------------------------------------------------------------------------

    def check_joints(self, joint_positions, field: str = "joint_positions") -> np.ndarray:
        """Joint states as float64 [N, 7], or InvalidInput naming the first bad value.

        ``field`` names the request field in errors; for a batch, the row index is appended
        ("joint_positions[2][3]") or put where ``field`` has "{i}" ("candidates[{i}].joint_positions").
        """
        q, batched = _as_batch(joint_positions, N_ARM_JOINTS, field, "joint positions")
        outside = (q < self.lower - LIMIT_TOLERANCE_RAD) | (q > self.upper + LIMIT_TOLERANCE_RAD)
        if outside.any():
            row, j = (int(k) for k in np.argwhere(outside)[0])
            raise InvalidInput(
                f"{_row_field(field, row if batched else None)}[{j}]",
                f"{JOINT_NAMES[j]} = {q[row, j]:.6g} rad is outside the {self.robot.upper()} limits "
                f"[{self.lower[j]:.4f}, {self.upper[j]:.4f}] rad",
            )
        return q

    # --- joint space -------------------------------------------------------------------------------

    def _placements(self, q: np.ndarray, frame_ids: Sequence[int]) -> np.ndarray:
        """Homogeneous placements [N, len(frame_ids), 4, 4] of frames in the base frame."""
        out = np.empty((len(q), len(frame_ids), 4, 4))
        model, data = self.model, self.data
        with self._lock:
            for n in range(len(q)):
                pin.forwardKinematics(model, data, q[n])
                for k, frame_id in enumerate(frame_ids):
                    out[n, k] = pin.updateFramePlacement(model, data, frame_id).homogeneous
        return out

    def flange_transforms_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> np.ndarray:
        """Flange placements as homogeneous matrices [N, 4, 4] in the world frame."""
        q = self.check_joints(joint_positions, field)
        rotation, translation = base_transform(base_pose, base_field)
        local = self._placements(q, [self._flange_id])[:, 0]
        world = np.empty_like(local)
        world[:, :3, :3] = rotation @ local[:, :3, :3]
        world[:, :3, 3] = local[:, :3, 3] @ rotation.T + translation
        world[:, 3] = (0.0, 0.0, 0.0, 1.0)
        return world

    def flange_pose_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Flange pose in the world frame: position [N, 3] and quaternion [N, 4] (xyzw, w >= 0).

        With the default base pose this is the flange pose in the base frame, the form that
        ``keypoints_from_ee_pose`` takes.
        """
        world = self.flange_transforms_from_joints(joint_positions, base_pose, field=field, base_field=base_field)
        return world[:, :3, 3].copy(), matrices_to_quaternions(world[:, :3, :3])

    def keypoints_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> np.ndarray:
        """The model's two robot keypoints [N, 2, 3] (float64, world frame) from joint states [N, 7]."""
        world = self.flange_transforms_from_joints(joint_positions, base_pose, field=field, base_field=base_field)
        return self._keypoints(world[:, :3, 3], world[:, :3, 2])

    def link_origins_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> np.ndarray:
        """Origins [N, 9, 3] of panda_link0 .. panda_link8 in the world frame (for drawing and checks)."""
        q = self.check_joints(joint_positions, field)
        rotation, translation = base_transform(base_pose, base_field)
        local = self._placements(q, self._link_ids)[:, :, :3, 3]
        return local @ rotation.T + translation

    # --- Cartesian space ---------------------------------------------------------------------------

    def keypoints_from_ee_pose(
        self, position, quaternion, base_pose=None, *, field: str = "ee_pose", base_field: str = "base_pose"
    ) -> np.ndarray:
        """Keypoints [N, 2, 3] (world frame) from flange poses given in the robot base frame.

        ``position`` [N, 3] (metres) and ``quaternion`` [N, 4] (xyzw, normalised here) are the pose of
        panda_link8 relative to panda_link0, as a Cartesian planner or the arm's O_T_EE (with no end
        effector configured) reports it. Errors name "{field}.position" / "{field}.quaternion".
        """
        positions, batched_p = _as_batch(position, 3, f"{field}.position", "coordinates (x, y, z)")
        quaternions, batched_q = _as_batch(quaternion, 4, f"{field}.quaternion", "quaternion components (x, y, z, w)")
        if len(positions) != len(quaternions):
            raise InvalidInput(
                field, f"position has {len(positions)} rows but quaternion has {len(quaternions)}; they must match"
            )
        quaternions = _normalised_quaternions(quaternions, batched_q, f"{field}.quaternion")
        rotation, translation = base_transform(base_pose, base_field)
        approach = quaternions_to_matrices(quaternions)[:, :, 2] @ rotation.T
        return self._keypoints(positions @ rotation.T + translation, approach)

    def _keypoints(self, flange_positions: np.ndarray, approach_axes: np.ndarray) -> np.ndarray:
        return flange_positions[:, None, :] + self.keypoint_offsets_m[None, :, None] * approach_axes[:, None, :]
