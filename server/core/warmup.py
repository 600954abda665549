"""Warm-up: a few runs on a plausible scene before a model version takes requests."""

from __future__ import annotations

import logging
import time

import numpy as np

from server.core.robot import RobotKinematics
from server.errors import InvalidInput
from server.model_card import ModelCard
from server.model_store import LoadState, ModelVersion

log = logging.getLogger("server.warmup")


def warmup_feeds(card: ModelCard, candidates: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A plausible scene (a person 1 m in front of the robot), batch of one, in the card's layout."""
    rng = np.random.default_rng(seed)
    history, joints, keypoints = card.history_frames, len(card.human_joints), len(card.robot_keypoints)
    person = np.array([1.0, 0.0, 1.2]) + 0.2 * rng.standard_normal((1, joints, 3))
    human = person + 0.01 * np.cumsum(rng.standard_normal((history, joints, 3)), axis=0)
    robot = np.array([0.4, 0.0, 1.0]) + 0.05 * np.cumsum(rng.standard_normal((history, keypoints, 3)), axis=0)
    goals = robot[-1] + 0.2 * rng.standard_normal((candidates, keypoints, 3))
    return {
        "human_history": human[None].astype(np.float32),
        "robot_history": robot[None].astype(np.float32),
        "candidates": goals[None].astype(np.float32),
    }


def warm_up(entry: ModelVersion, max_candidates: int, runs: int, robot: RobotKinematics) -> bool:
    """Runs at K=1 and K=max so first requests do not pay for allocations and kernel choice, and the
    arm model for joint and pose inputs built now; a version whose runs fail is marked FAILED."""
    started = time.perf_counter()
    try:
        for k in sorted({1, max_candidates}):
            feeds = warmup_feeds(entry.card, k)
            for _ in range(runs):
                entry.run(feeds)
    except Exception as error:
        log.error("model %s version %d failed its warm-up: %s", entry.name, entry.version, error)
        entry.set_state(LoadState.FAILED, f"warm-up failed: {error}")
        return False
    try:
        robot.for_card(entry.card, "robot_history")
    except InvalidInput as error:
        log.warning("joint and pose inputs unavailable for %s: %s", entry.name, error.reason)
    log.info("model %s version %d warmed up in %.0f ms", entry.name, entry.version, (time.perf_counter() - started) * 1e3)
    return True
