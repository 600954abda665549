"""Forecast errors in the paper's terms: FDE at 1 s and ADE, in millimetres, with standard errors.

Arrays are numpy or torch with a trailing [..., F, 9, 3]; errors are per window, so callers can
average over any subset (a task, moving windows only) and get an honest standard error.
"""

from __future__ import annotations

import numpy as np

from interact import contract as C

# a person "moves" in a window when a wrist or hand travels more than this over the horizon; the
# partner "acts" when its keypoints do
MOVE_M = 0.10


def per_window_errors(pred: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """pred, truth [N, F, 9, 3] in metres -> per-window errors [N] in millimetres."""
    dist = np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(truth, np.float64), axis=-1)  # [N,F,9]
    wrists = list(C.WRIST_HAND_JOINTS)
    return {
        "fde_mm": dist[:, -1].mean(-1) * 1000.0,
        "fde_wrist_mm": dist[:, -1, wrists].mean(-1) * 1000.0,
        "ade_mm": dist.mean((-1, -2)) * 1000.0,
    }


def summarise(errors: dict[str, np.ndarray], mask: np.ndarray | None = None) -> dict[str, float]:
    """Mean and standard error over windows (optionally a subset)."""
    out: dict[str, float] = {}
    for name, values in errors.items():
        v = values if mask is None else values[mask]
        out[name] = float(v.mean()) if len(v) else float("nan")
        out[name + "_se"] = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")
    out["windows"] = int(len(next(iter(errors.values()))) if mask is None else int(mask.sum()))
    return out


def zero_velocity(history: np.ndarray, horizon: int = C.HORIZON_FRAMES) -> np.ndarray:
    """The person stays where they are: [N, T, 9, 3] -> [N, F, 9, 3]."""
    return np.repeat(history[:, -1:], horizon, axis=1)


def constant_velocity(history: np.ndarray, horizon: int = C.HORIZON_FRAMES) -> np.ndarray:
    """The person keeps the last frame-to-frame velocity: [N, T, 9, 3] -> [N, F, 9, 3]."""
    v = history[:, -1] - history[:, -2]  # [N, 9, 3]
    steps = np.arange(1, horizon + 1, dtype=history.dtype)[None, :, None, None]
    return history[:, -1:] + steps * v[:, None]
