"""Whole-arm clearance: how close every link of the arm comes to the forecast person.

The arm moves in joint space, linearly from its last observed joints to each candidate's, reaching
them at the last forecast frame (frame h, 1-based, is h / rate_hz seconds from now, as for the
keypoints' clearance). Each link is a capsule (a segment plus a radius, from the robot description);
the clearance is the smallest distance between any forecast joint and any capsule's surface over
the horizon, negative when a joint is inside a capsule.
"""

from __future__ import annotations

import numpy as np

# A capsule whose two ends coincide is a sphere: its segment has no direction to project on.
_MIN_SQUARED_LENGTH = 1e-18


def arm_path(last: np.ndarray, goals: np.ndarray, horizon: int) -> np.ndarray:
    """Joint states [K, H, D] from ``last`` [D] to each of ``goals`` [K, D], the goal at frame H."""
    fraction = np.arange(1, horizon + 1, dtype=np.float64) / horizon
    return last + fraction[None, :, None] * (goals - last)[:, None, :]


def capsule_distances(human: np.ndarray, ends: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distances [J, L, N] from points to capsule surfaces.

    ``human`` [3, J, N] (coordinate-major: J points in each of N configurations), ``ends`` [L, 2, 3, N]
    (each capsule's segment ends per configuration), ``radii`` [L]. With a the segment's start, d its
    direction and t = clip((p - a).d / d.d, 0, 1), the squared distance |p - a - t d|^2 expands to
    |p|^2 - 2 p.a + |a|^2 - t (2 (p - a).d - t d.d). Every operation is on whole [J, L, N] arrays with
    the N configurations on the contiguous axis (numpy's inner loops are long; no per-pair Python).
    """
    start, stop = ends[:, 0], ends[:, 1]  # [L, 3, N]
    axis = stop - start
    a_d = (start * axis).sum(axis=1)  # [L, N]
    a_a = (start * start).sum(axis=1)
    d_d = np.maximum((axis * axis).sum(axis=1), _MIN_SQUARED_LENGTH)
    h = human[:, :, None, :]  # [3, J, 1, N]
    p_a = h[0] * start[:, 0]
    p_a += h[1] * start[:, 1]
    p_a += h[2] * start[:, 2]
    along = h[0] * axis[:, 0]
    along += h[1] * axis[:, 1]
    along += h[2] * axis[:, 2]
    along -= a_d  # (p - a).d
    t = along / d_d
    np.clip(t, 0.0, 1.0, out=t)
    squared = p_a
    squared *= -2.0
    squared += a_a
    squared += (human * human).sum(axis=0)[:, None, :]
    along *= 2.0
    along -= t * d_d
    along *= t
    squared -= along
    np.maximum(squared, 0.0, out=squared)
    np.sqrt(squared, out=squared)
    squared -= radii[:, None]
    return squared


def arm_clearance(
    human_future: np.ndarray, kinematics, last: np.ndarray, goals: np.ndarray, world: tuple, rate_hz: float
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Smallest link-to-person distance per candidate, when it happens and which link.

    ``human_future`` [K, H, J, 3] world frame; ``last`` [D] the arm's last observed joints; ``goals``
    [K, D] each candidate's joints (checked); ``kinematics`` an ``ArmKinematics``; ``world`` the base's
    (rotation, translation) in the world (``base_transform``). Returns (metres [K], seconds [K], link
    names [K]).

    The distances are computed in float32 about the person's first joint in each frame (so the
    expanded squares stay small and exact to a few micrometres), which halves the memory traffic of
    the frames x links x joints arrays.
    """
    k, horizon, joints = human_future.shape[:3]
    q = arm_path(last, goals, horizon).reshape(k * horizon, -1)
    ends = kinematics.capsule_ends(q, world=world)  # [L, 2, 3, K*H] float64
    links = ends.shape[0]
    human = np.moveaxis(human_future.reshape(k * horizon, joints, 3), (2, 1), (0, 1))  # [3, J, K*H] view
    centre = human[:, 0].astype(np.float64)  # [3, K*H]: the first joint of each frame
    human = (human - centre[:, None]).astype(np.float32, order="C")
    ends = (ends - centre).astype(np.float32)
    distance = capsule_distances(human, ends, kinematics.capsule_radii.astype(np.float32))
    per_candidate = distance.reshape(joints * links, k, horizon)  # [J*L, K, H]
    nearest = per_candidate.min(axis=0)  # [K, H]
    frame = nearest.argmin(axis=1)
    rows = np.arange(k)
    pair = per_candidate[:, rows, frame].argmin(axis=0)  # the (joint, link) of each minimum
    names = kinematics.capsule_links
    distances = nearest[rows, frame].astype(np.float64)
    return distances, (frame + 1) / float(rate_hz), [names[i % links] for i in pair]
