"""Points a motion-capture system lost, filled in before the model sees them.

Trackers write a marker the cameras did not see as [0, 0, 0] (CoMaD's recordings do, and so do most
mocap exports). To the model that is a wrist at the world's origin, metres from the person: a
forecast built on it, and every clearance computed from it, is nonsense, and a lost point in the
last frame moves the forecast's starting pose there too. So each lost point of a history takes the
same point's position from the frames where it was tracked, linearly in time between two of them
and held before the first and after the last: what the window would have shown had the marker stayed
in view. A stream does this on its observations at the sensor's rate, before resampling, so that no
model frame blends a lost point with a tracked one. A person's joint lost in every frame cannot be
filled: the request names it and is refused. A robot keypoint at [0, 0, 0] in every frame is a robot
standing at the origin and is kept.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from server.errors import InvalidInput


def lost(points: np.ndarray) -> np.ndarray:
    """[T, P] True where a point of ``points`` [T, P, 3] is exactly [0, 0, 0]."""
    return ~points.any(axis=-1)


def interpolate(points: np.ndarray, times: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """``points`` [T, P, 3] with each point lost in some of its frames filled from the frames where it
    was tracked (at ``times``, default 0..T-1), and how many were filled; the array itself when none
    are lost. Points lost in every frame stay [0, 0, 0]."""
    if points.all():  # no coordinate is exactly 0, as in nearly every window: one reduction
        return points, 0
    return _filled(points, lost(points), times)


def fill(points: np.ndarray, field: str, names: Sequence[str], frames: str = "frame of the history",
         required: bool = True) -> tuple[np.ndarray, int]:
    """A history [T, P, 3] with its lost points filled (``interpolate``) and how many were; a point
    lost in every frame is an InvalidInput naming ``field`` if ``required``, else kept as sent."""
    if points.all():
        return points, 0
    missing = lost(points)
    if required:
        never = missing.all(axis=0)
        if never.any():
            p = int(np.flatnonzero(never)[0])
            name = f" ({names[p]})" if p < len(names) else ""
            raise InvalidInput(field, f"point {p}{name} is lost ([0, 0, 0]) in every {frames}; it must be tracked in at least one")
    return _filled(points, missing, None)


def _filled(points: np.ndarray, missing: np.ndarray, times: np.ndarray | None) -> tuple[np.ndarray, int]:
    partly = missing.any(axis=0) & ~missing.all(axis=0)
    if not partly.any():
        return points, 0
    out = np.array(points, copy=True)
    times = np.arange(len(points), dtype=np.float64) if times is None else times
    for p in np.flatnonzero(partly):
        tracked = ~missing[:, p]
        for c in range(points.shape[-1]):
            out[:, p, c] = np.interp(times, times[tracked], points[tracked, p, c])
    return out, int(missing[:, partly].sum())
