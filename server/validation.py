"""Request checks that turn loosely typed input (parsed JSON, protobuf fields, arrays) into numpy.

Every check raises ``InvalidInput(field, reason)`` with the path of the first offending value, written
the way a client would index its own request: ``human_history[3][2][1]``, ``candidates[1].keypoints``.
The fast path is a single ``np.array`` call per field; the slow walk that pins down exactly where a
nested list went wrong runs only once a field is already known to be bad.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Sequence

import numpy as np

from server.errors import InvalidInput

MAX_ID_LENGTH = 128
# Far above any model input (rank 4, well under a million values), far below what numpy refuses
# (64 axes, sizes past 64 bits): a client's shape is checked against these before any array is made.
MAX_TENSOR_RANK = 16
MAX_TENSOR_VALUES = 1 << 22
_FLOAT_MAX = float(np.finfo(np.float64).max)


def index_path(field: str, index: Sequence[int]) -> str:
    return field + "".join(f"[{int(i)}]" for i in index)


def describe(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if value is None:
        return "null"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    return type(value).__name__


def tensor_size(shape: Sequence[int], field: str) -> int:
    """The number of values a client's tensor ``shape`` declares (exact, never wrapping at 64 bits);
    InvalidInput naming ``field`` for a negative axis, more than MAX_TENSOR_RANK axes, or an axis or
    a size past MAX_TENSOR_VALUES."""
    if len(shape) > MAX_TENSOR_RANK:
        raise InvalidInput(field, f"has {len(shape)} axes; at most {MAX_TENSOR_RANK}")
    if shape and min(shape) < 0:
        raise InvalidInput(field, f"must not be negative, got {list(shape)}")
    size = math.prod(shape)  # exact Python ints; np.prod costs ~3 us a call
    if size > MAX_TENSOR_VALUES or (shape and max(shape) > MAX_TENSOR_VALUES):
        raise InvalidInput(field, f"{list(shape)} is too large: at most {MAX_TENSOR_VALUES} values")
    return size


def _explain_layout(value: Any, shape: Sequence[int], field: str, names: Sequence[str]) -> InvalidInput:
    """Walk a nested list and say where it departs from ``shape`` (error path only)."""

    def walk(node: Any, depth: int, path: str) -> InvalidInput | None:
        if isinstance(node, np.ndarray) and (node.dtype.kind in "biuf" or not node.size):
            return _explain_array_layout(node, shape, depth, path, names)
        if depth == len(shape):
            if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, float, np.number)):
                return InvalidInput(path, f"must be a number, got {describe(node)}")
            if isinstance(node, int) and abs(node) > _FLOAT_MAX:
                return InvalidInput(path, f"is too large a number (at most {_FLOAT_MAX:.4g})")
            return None
        what = names[depth] if depth < len(names) else "values"
        if isinstance(node, np.ndarray):
            node = node.tolist()
        if not isinstance(node, (list, tuple)):
            return InvalidInput(path, f"expected a list of {shape[depth]} {what}, got {describe(node)}")
        if len(node) != shape[depth]:
            return InvalidInput(path, f"expected {shape[depth]} {what}, got {len(node)}")
        for i, child in enumerate(node):
            error = walk(child, depth + 1, f"{path}[{i}]")
            if error is not None:
                return error
        return None

    error = walk(value, 0, field)
    expected = "x".join(str(n) for n in shape)
    return error or InvalidInput(field, f"expected an array of shape {expected}")


def _explain_array_layout(
    node: np.ndarray, shape: Sequence[int], depth: int, path: str, names: Sequence[str]
) -> InvalidInput | None:
    """`_explain_layout` for a numeric or an empty array, read off its shape: every row of an array has
    the same layout, so the first row at each axis stands for all. Walking its values instead would
    build a Python list per row, hundreds of millions of them for an empty tensor that declares large
    axes."""
    for axis in range(depth, max(len(shape), depth + node.ndim)):
        got = node.shape[axis - depth] if axis - depth < node.ndim else None
        if axis == len(shape):  # an axis more than expected: a list where a number belongs
            return InvalidInput(path, f"must be a number, got a list of {got}")
        what = names[axis] if axis < len(names) else "values"
        if got is None:  # an axis fewer: a number where a list belongs
            number = "a boolean" if node.dtype.kind == "b" else ("float" if node.dtype.kind == "f" else "int")
            return InvalidInput(path, f"expected a list of {shape[axis]} {what}, got {number}")
        if got != shape[axis]:
            return InvalidInput(path, f"expected {shape[axis]} {what}, got {got}")
        if got == 0:
            return None
        path += "[0]"
    if node.dtype.kind == "b" and node.size:
        return InvalidInput(path, "must be a number, got a boolean")
    return None


def array(
    value: Any,
    shape: Sequence[int],
    field: str,
    *,
    names: Sequence[str] = (),
    bound: float | None = None,
    dtype=np.float32,
) -> np.ndarray:
    """``value`` as a C-contiguous array of ``shape``, every entry a finite number within ``bound``.

    ``names`` names each axis in errors ("frames", "joints", "coordinates"). Checks run on float64
    so that a huge number is reported as out of bounds rather than silently becoming inf in float32.
    """
    shape = tuple(shape)
    if value is None:
        raise InvalidInput(field, f"is required (an array of shape {'x'.join(map(str, shape))})")
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError, OverflowError):
        raise _explain_layout(value, shape, field, names) from None
    if raw.shape == shape and raw.dtype == object:
        raw = _integers_as_floats(value, shape, field, names)  # ints past 64 bits make an object array
    if raw.shape != shape or raw.dtype.kind not in "fiu":
        raise _explain_layout(value, shape, field, names)
    values = raw.astype(np.float64, copy=False)
    if not isinstance(value, np.ndarray) and _may_hold_booleans(values) and _holds_boolean(value):
        raise _explain_layout(value, shape, field, names)  # numpy would have read true/false as 1/0
    if bound is not None and values.size and np.abs(values).max() <= bound:
        # one reduction answers both checks (NaN compares false); the slow path below only names the
        # offending entry
        out = np.ascontiguousarray(values, dtype=dtype)
        return out if out.shape == shape else out.reshape(shape)
    finite = np.isfinite(values)
    if not finite.all():
        where = tuple(np.argwhere(~finite)[0])
        raise InvalidInput(index_path(field, where), f"must be a finite number, got {values[where]}")
    if bound is not None:
        outside = np.abs(values) > bound
        if outside.any():
            where = tuple(np.argwhere(outside)[0])
            raise InvalidInput(
                index_path(field, where), f"{values[where]:.6g} is beyond the {bound:g} m bound on coordinates"
            )
    out = np.ascontiguousarray(values, dtype=dtype)
    return out if out.shape == shape else out.reshape(shape)  # ascontiguousarray makes 0-d arrays 1-d


def _integers_as_floats(value: Any, shape: Sequence[int], field: str, names: Sequence[str]) -> np.ndarray:
    """Nested numbers where some ints do not fit 64 bits: as float64, or the error naming the bad one."""
    error = _explain_layout(value, shape, field, names)
    if error.field != field or "shape" not in error.reason:
        raise error  # a non-number, or an int too large for any float
    return np.asarray(value, dtype=np.float64)


def _may_hold_booleans(values: np.ndarray) -> bool:
    """Whether parsed JSON could have had a true/false here: numpy turns them into exact 1 and 0.

    Real coordinates are rarely exactly 0 or 1, so the walk that looks for booleans (tens of
    microseconds for a history) runs only when there are such values."""
    return bool(np.any((values == 0.0) | (values == 1.0)))


def _holds_boolean(node: Any) -> bool:
    if isinstance(node, bool):
        return True
    if isinstance(node, (list, tuple)):
        return any(_holds_boolean(child) for child in node)
    return False


def obj(value: Any, field: str, *, allowed: Sequence[str], required: Sequence[str] = ()) -> Mapping[str, Any]:
    """``value`` as a JSON object with only ``allowed`` keys and all ``required`` ones."""
    if type(value) is not dict and not isinstance(value, Mapping):  # parsed JSON is a dict: skip the ABC check
        raise InvalidInput(field, f"must be an object, got {describe(value)}")
    for key in value:
        if key not in allowed:
            raise InvalidInput(_join(field, str(key)), f"unknown field; allowed: {', '.join(allowed)}")
    for key in required:
        if value.get(key) is None:
            raise InvalidInput(_join(field, key), "is required")
    return value


def one_of(value: Mapping[str, Any], field: str, choices: Sequence[str]) -> str:
    """The single key of ``choices`` present in ``value``."""
    present = [key for key in choices if value.get(key) is not None]
    if len(present) == 1:
        return present[0]
    got = f"got {', '.join(present)}" if present else "got none"
    raise InvalidInput(field, f"give exactly one of {', '.join(choices)} ({got})")


def identifier(value: Any, field: str) -> str:
    if not isinstance(value, str) or not value:
        raise InvalidInput(field, f"must be a non-empty string, got {describe(value)}")
    if len(value) > MAX_ID_LENGTH:
        raise InvalidInput(field, f"is {len(value)} characters long; at most {MAX_ID_LENGTH}")
    return value


def positive_number(value: Any, field: str, *, maximum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInput(field, f"must be a positive number, got {describe(value)}")
    try:
        number = float(value)  # a JSON integer may be too large for any float
    except OverflowError:
        raise InvalidInput(field, f"must be a positive number, got an integer of {len(str(abs(value)))} digits") from None
    if not math.isfinite(number) or number <= 0:
        shown = repr(value) if isinstance(value, float) else f"{number:g}"
        raise InvalidInput(field, f"must be a positive number, got {shown}")
    if maximum is not None and number > maximum:
        raise InvalidInput(field, f"must be at most {maximum:g}, got {number:g}")
    return number


def pose(value: Any, field: str, *, bound: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``{"position": [x, y, z], "quaternion": [x, y, z, w]}`` as float64 arrays (quaternion unnormalised)."""
    obj(value, field, allowed=("position", "quaternion"), required=("position", "quaternion"))
    return pose_arrays(value["position"], value["quaternion"], field, bound=bound)


def pose_arrays(position: Any, quaternion: Any, field: str, *, bound: float | None) -> tuple[np.ndarray, np.ndarray]:
    """A position [3] and a quaternion [4] (xyzw) as float64 arrays; the quaternion must not be zero."""
    position = array(position, (3,), f"{field}.position", names=("coordinates",), bound=bound, dtype=np.float64)
    quaternion = array(
        quaternion, (4,), f"{field}.quaternion", names=("components (x, y, z, w)",), dtype=np.float64
    )
    quaternion = quaternion / overflow_scale(quaternion)
    if np.linalg.norm(quaternion) < 1e-6:
        raise InvalidInput(f"{field}.quaternion", "has zero norm; a rotation needs a non-zero quaternion (xyzw)")
    return position, quaternion


def overflow_scale(quaternions: np.ndarray) -> np.ndarray:
    """Per quaternion (the last axis), what to divide it by so that its norm does not overflow: 1 for
    any usual one, the largest component for finite ones whose squares would be inf. The same rotation."""
    largest = np.abs(quaternions).max(axis=-1)
    return np.where(largest > 1e100, largest, 1.0)


def _join(field: str, key: str) -> str:
    return key if not field else f"{field}.{key}"
