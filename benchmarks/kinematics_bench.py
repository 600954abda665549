"""Cost of turning joint states into the model's robot keypoints, and of the whole-arm clearance.

A request carries 15 history frames and up to 64 candidates, 79 configurations in all; their
kinematics must stay a small part of the request's latency budget. Prints a markdown table of the
median wall time per call of ``FrankaKinematics.keypoints_from_joints`` (validation, FK and the base
transform included), then one of the arm step of scoring (``server.core.scoring.whole_arm``: the
joint-space path of every candidate over the 15 forecast frames, the capsules of every link, and
the distances of all frames x links x joints), with the inverse kinematics of a flange-pose
candidate, first solved and then from the cache.

    .venv/bin/python benchmarks/kinematics_bench.py
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.core.scoring import whole_arm  # noqa: E402
from server.core.types import ArmState  # noqa: E402
from server.kinematics import FrankaKinematics, base_transform  # noqa: E402

SIZES = (1, 15, 79, 256)
BASE_POSE = [-0.75, 1.41, 0.81, 0.0, 0.0, 0.0, 1.0]


ARM_SIZES = (1, 8, 64)
READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


def seconds(fn, repeats: int) -> np.ndarray:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return np.asarray(times)


def median_seconds(fn, repeats: int) -> float:
    return float(np.median(seconds(fn, repeats)))


def arm_rows(kin: FrankaKinematics, rng: np.random.Generator) -> None:
    """The arm step per request: K candidates given as joints, the person 0.8 m in front."""
    print()
    print("| K | arm step, median (µs) | p10 (µs) | min (µs) | IK of one flange pose, solved (µs) | from the cache (µs) |")
    print("|---:|---:|---:|---:|---:|---:|")
    world = base_transform(BASE_POSE)
    for k in ARM_SIZES:
        goals = np.clip(READY + rng.uniform(-0.8, 0.8, size=(k, 7)), kin.lower, kin.upper)
        future = (np.array([0.0, 1.41, 1.2]) + 0.25 * rng.standard_normal((k, 15, 9, 3))).astype(np.float32)
        arm = ArmState("fr3", kin, world, READY, goals)
        step = seconds(lambda: whole_arm(arm, future, 15.0), max(200, 4000 // k)) * 1e6
        position, quaternion = kin.flange_pose_from_joints(goals[0])
        seeds = np.clip(READY + rng.uniform(-0.3, 0.3, size=(20, 7)), kin.lower, kin.upper)
        first, cached = [], []
        for seed in seeds:  # each seed new to the cache, then again
            start = time.perf_counter()
            kin.joints_for_flange_pose(position, quaternion, seed)
            first.append(time.perf_counter() - start)
            start = time.perf_counter()
            kin.joints_for_flange_pose(position, quaternion, seed)
            cached.append(time.perf_counter() - start)
        print(f"| {k} | {np.median(step):.0f} | {np.percentile(step, 10):.0f} | {step.min():.0f} "
              f"| {np.median(first) * 1e6:.0f} | {np.median(cached) * 1e6:.1f} |")


def main() -> None:
    kin = FrankaKinematics("fr3")
    rng = np.random.default_rng(0)
    print(f"robot: fr3; CPU cores: {os.cpu_count()}; {platform.processor() or platform.machine()}; "
          f"Python {platform.python_version()}; numpy {np.__version__}")
    print()
    print("| N | joints -> keypoints, total (µs) | per config (µs) | flange pose -> keypoints, total (µs) |")
    print("|---:|---:|---:|---:|")
    for n in SIZES:
        q = rng.uniform(kin.lower, kin.upper, size=(n, 7))
        position, quaternion = kin.flange_pose_from_joints(q)
        repeats = max(200, 20000 // n)
        joints = median_seconds(lambda: kin.keypoints_from_joints(q, BASE_POSE), repeats)
        poses = median_seconds(lambda: kin.keypoints_from_ee_pose(position, quaternion, BASE_POSE), repeats)
        print(f"| {n} | {joints * 1e6:.1f} | {joints * 1e6 / n:.2f} | {poses * 1e6:.1f} |")
    arm_rows(kin, rng)


if __name__ == "__main__":
    main()
