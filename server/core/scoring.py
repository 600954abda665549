"""Scoring: how close each candidate brings the robot to the forecast person, and the ranking."""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from server.core.arm import arm_clearance
from server.core.types import ArmState, ForecastRequest, ForecastResult, Timing


def clearance(
    human_future: np.ndarray, robot_last: np.ndarray, candidates: np.ndarray, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Smallest human-robot distance per candidate over the horizon, and when it happens.

    The robot moves linearly from its last observed keypoints ``robot_last`` [P, 3] to each candidate's
    keypoints [K, P, 3], reaching them at the last forecast frame; frame h (1-based) is h / rate_hz
    seconds from now. Distances are between every forecast joint and every robot keypoint.
    Returns (metres [K], seconds [K]).
    """
    k, horizon, joints = human_future.shape[:3]
    # Coordinate-major float32 with the candidates' frames on the last axis: every step, the nearest
    # joint included, is a pass over contiguous rows of K*H values rather than a reduction over a short
    # trailing axis (float32 is exact to ~1e-7 m at these distances).
    human = np.ascontiguousarray(human_future.astype(np.float32, copy=False).transpose(3, 2, 0, 1))
    human = human.reshape(3, 1, joints, k * horizon)  # [3, 1, J, K*H]
    start = robot_last.astype(np.float32)  # [P, 3]
    step = candidates.astype(np.float32) - start  # [K, P, 3]
    fraction = np.arange(1, horizon + 1, dtype=np.float32) / horizon  # [H]
    robot = start.T[:, :, None, None] + step.transpose(2, 1, 0)[:, :, :, None] * fraction  # [3, P, K, H]
    gaps = human - robot.reshape(3, -1, 1, k * horizon)  # [3, P, J, K*H]
    gaps *= gaps
    squared = gaps.sum(axis=0).reshape(-1, k * horizon).min(axis=0)  # [K*H]: nearest joint-keypoint pair
    squared = squared.reshape(k, horizon)
    frame = squared.argmin(axis=1)
    return np.sqrt(squared[np.arange(k), frame].astype(np.float64)), (frame + 1) / float(rate_hz)


def ranking(ids: Sequence[str], clearance_m: np.ndarray) -> list[str]:
    """Ids by clearance, largest first; ties keep request order."""
    order = np.argsort(-clearance_m, kind="stable")
    return [ids[i] for i in order]


def whole_arm(
    arm: ArmState, future: np.ndarray, rate_hz: float
) -> tuple[np.ndarray, np.ndarray, list]:
    """The arm's clearance per candidate ([K] metres, [K] seconds, [K] link names), NaN and None for
    candidates whose joints are unknown."""
    count = len(future)
    distance, when, links = np.full(count, np.nan), np.full(count, np.nan), [None] * count
    known = np.flatnonzero(~np.isnan(arm.goals[:, 0]))
    if len(known):
        d, t, names = arm_clearance(future[known], arm.kinematics, arm.last, arm.goals[known], arm.world, rate_hz)
        distance[known], when[known] = d, t
        for i, name in zip(known, names):
            links[i] = name
    return distance, when, links


def score(request: ForecastRequest, future: np.ndarray, queue_s: float, compute_s: float, received: float) -> ForecastResult:
    """The result of one request from the model's forecasts ``future`` [K, H, J, 3]."""
    card = request.model.card
    distance, when = clearance(future, request.robot_history[-1], request.candidates, card.rate_hz)
    arm_distance = arm_when = arm_links = None
    safest = distance
    if request.arm is not None:
        arm_distance, arm_when, arm_links = whole_arm(request.arm, future, card.rate_hz)
        safest = np.where(np.isnan(arm_distance), distance, arm_distance)
    unsafe = None if request.safety_margin_m is None else safest < request.safety_margin_m
    return ForecastResult(
        model=request.model.name,
        version=request.model.version,
        rate_hz=card.rate_hz,
        joints=card.human_joints,
        candidate_ids=request.candidate_ids,
        human_future=np.ascontiguousarray(future),
        min_clearance_m=distance,
        min_clearance_time_s=when,
        ranking=ranking(request.candidate_ids, safest),
        timing=Timing(queue_s * 1e3, compute_s * 1e3, (time.monotonic() - received) * 1e3),
        arm_min_clearance_m=arm_distance,
        arm_min_clearance_time_s=arm_when,
        arm_closest_link=arm_links,
        unsafe=unsafe,
        robot=request.robot,
        filled_points=request.filled_points,
    )
