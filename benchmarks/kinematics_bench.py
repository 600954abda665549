"""Cost of turning joint states into the model's robot keypoints.

A request carries 15 history frames and up to 64 candidates, 79 configurations in all; their
kinematics must stay a small part of the request's latency budget. Prints a markdown table of the
median wall time per call of ``FrankaKinematics.keypoints_from_joints`` (validation, FK and the base
transform included).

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

from server.kinematics import FrankaKinematics  # noqa: E402

SIZES = (1, 15, 79, 256)
BASE_POSE = [-0.75, 1.41, 0.81, 0.0, 0.0, 0.0, 1.0]


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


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


if __name__ == "__main__":
    main()
