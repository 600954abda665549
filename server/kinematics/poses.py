"""Poses as requests give them: checked arrays of positions and quaternions, rotations between the two
forms, and a robot base's placement in the world. Every error names the request's field."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from server.errors import InvalidInput
from server.validation import overflow_scale

# Below this norm a quaternion carries no usable direction.
MIN_QUATERNION_NORM = 1e-6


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


def row_field(field: str, row: int | None) -> str:
    """The path of one row of a batch: a "{i}" in ``field`` takes the row index, else "[i]" is appended."""
    if "{i}" in field:
        return field.replace("{i}", str(row or 0))
    if row is None:
        return field
    return f"{field}[{row}]"


def as_float_array(value, field: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except OverflowError:
        raise InvalidInput(field, "a number is beyond the float range") from None
    except (TypeError, ValueError):
        raise InvalidInput(field, "must be an array of numbers") from None
    return array


def as_batch(value, width: int, field: str, what: str) -> tuple[np.ndarray, bool]:
    """[N, width] float64 from [N, width] or [width]; the flag says whether the input was a batch."""
    array = as_float_array(value, field)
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
            f"{row_field(field, row if batched else None)}[{col}]", f"must be finite, got {array[row, col]}"
        )
    return array, batched


def normalised_quaternions(quaternions: np.ndarray, batched: bool, field: str) -> np.ndarray:
    quaternions = quaternions / overflow_scale(quaternions)[:, None]
    norms = np.linalg.norm(quaternions, axis=1)
    small = norms < MIN_QUATERNION_NORM
    if small.any():
        row = int(np.argmax(small))
        raise InvalidInput(
            row_field(field, row if batched else None),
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
        position = as_float_array(base_pose[0], f"{field}.position")
        quaternion = as_float_array(base_pose[1], f"{field}.quaternion")
        if position.shape != (3,):
            raise InvalidInput(f"{field}.position", f"expected 3 numbers (x, y, z), got shape {position.shape}")
        if quaternion.shape != (4,):
            raise InvalidInput(f"{field}.quaternion", f"expected 4 numbers (x, y, z, w), got shape {quaternion.shape}")
        pose = np.concatenate([position, quaternion])
        names = [f"{field}.position[{k}]" for k in range(3)] + [f"{field}.quaternion[{k}]" for k in range(4)]
        quaternion_field = f"{field}.quaternion"
    else:
        pose = as_float_array(base_pose, field)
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


