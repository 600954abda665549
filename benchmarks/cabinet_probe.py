"""What the bundled models do on the recorded cabinet scene, against generated H-R scenes and slowed copies.

    python benchmarks/cabinet_probe.py     # ~1 min on 2 cores; writes benchmarks/results/cabinet_probe.{md,json}

Two questions about the conditional model's loss to zero velocity on the CoMaD cabinet snapshot:

- *Where do its forecast hands go?* The mean distance the wrists and hands travel in the forecast second
  and in the recording, and the median cosine between each and the way to the robot's keypoints at
  t + 1 s, on the snapshot and on generated H-R scenes (whose robot stands about half as far away).
- *Is it the person's speed?* The snapshot resampled 1.5x, 2x and 3x slower (linear interpolation at
  the capture rate, then the usual 15 Hz windows), so the same movement arrives at generated speeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from interact import contract as C, real  # noqa: E402
from interact.checkpoint import load_checkpoint  # noqa: E402
from interact.data import comad, generate, windows as W  # noqa: E402
from interact.metrics import per_window_errors, zero_velocity  # noqa: E402

T = C.HISTORY_FRAMES
HANDS = list(C.WRIST_HAND_JOINTS)
MODELS = {"InteRACT, bundled": "interact-1.pt", "Marginal, bundled": "interact-marginal-1.pt"}
SLOWER = (1.0, 1.5, 2.0, 3.0)


def slowed(episode: comad.Episode, factor: float) -> comad.Episode:
    """The episode played ``factor`` times slower, resampled at its own rate."""
    times = np.arange(0, len(episode.human) - 1, 1.0 / factor)
    low = np.floor(times).astype(int)
    weight = (times - low)[:, None, None]

    def resample(x):
        x = np.asarray(x, np.float64)
        return ((1 - weight) * x[low] + weight * x[low + 1]).astype(np.float32)

    teleop = None if episode.teleop is None else resample(episode.teleop)
    return dataclasses.replace(episode, human=resample(episode.human), other=resample(episode.other),
                               teleop=teleop, markers=None)


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.median((a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-9)))


def hands(forecast, windows: W.Windows) -> dict:
    """How far and which way the forecast and the recorded hands move in the forecast second."""
    human, other = np.asarray(windows.human), np.asarray(windows.other)
    last = human[:, T - 1, HANDS]
    forecast_motion = real.forecasts(forecast, windows)[:, -1, HANDS] - last
    true_motion = human[:, -1, HANDS] - last
    to_robot = other[:, -1].mean(axis=1)[:, None] - last
    return {"windows": len(human), "forecast_travel_m": float(np.linalg.norm(forecast_motion, axis=-1).mean()),
            "true_travel_m": float(np.linalg.norm(true_motion, axis=-1).mean()),
            "forecast_towards_robot_cos": _cosine(forecast_motion, to_robot),
            "true_towards_robot_cos": _cosine(true_motion, to_robot),
            "robot_distance_m": float(np.linalg.norm(to_robot, axis=-1).mean())}


def fde_ratio(forecast, windows: W.Windows) -> float:
    human = np.asarray(windows.human)
    truth = human[:, T:]
    fde = per_window_errors(real.forecasts(forecast, windows), truth)["fde_mm"].mean()
    return float(fde / per_window_errors(zero_velocity(human[:, :T]), truth)["fde_mm"].mean())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    episode = comad.load_episode(real.SNAPSHOT)
    generated = W.make_windows(generate.generate_episodes("HR", n_per_task=2, seed=1234))
    report = {}
    for name, file in MODELS.items():
        model, _ = load_checkpoint(REPO / "checkpoints" / file)
        forecast = real.torch_forecaster(model)
        slow = {"as recorded" if factor == 1 else f"{factor:g}x slower":
                W.make_windows([slowed(episode, factor)], phases=range(C.CAPTURE_STRIDE)) for factor in SLOWER}
        report[name] = {
            "hands": {"CoMaD cabinet H-R": hands(forecast, slow["as recorded"]), "generated H-R": hands(forecast, generated)},
            "slowed": {label: {"fde_over_zero_velocity": fde_ratio(forecast, w), **hands(forecast, w)}
                       for label, w in slow.items()},
        }
    lines = ["# The cabinet snapshot: where the forecast hands go, and whether speed is the cause", "",
             "Command: `python benchmarks/cabinet_probe.py`. Wrists and hands, the forecast second: mean travel (m) "
             "and the median cosine with the way to the robot's keypoints at t + 1 s.", "",
             "| model | scenes | forecast travel | recorded travel | forecast towards the robot | recorded towards the robot | robot distance (m) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for name, entry in report.items():
        for scenes, h in entry["hands"].items():
            lines.append(f"| {name} | {scenes} | {h['forecast_travel_m']:.3f} | {h['true_travel_m']:.3f} | "
                         f"{h['forecast_towards_robot_cos']:+.2f} | {h['true_towards_robot_cos']:+.2f} | {h['robot_distance_m']:.2f} |")
    lines += ["", "The snapshot played slower (FDE at 1 s over zero velocity's on the same slowed windows):", "",
              "| model | played | windows | FDE / zero velocity | forecast travel | recorded travel |", "|---|---|---:|---:|---:|---:|"]
    for name, entry in report.items():
        for label, s in entry["slowed"].items():
            lines.append(f"| {name} | {label} | {s['windows']} | {s['fde_over_zero_velocity']:.3f} | "
                         f"{s['forecast_travel_m']:.3f} | {s['true_travel_m']:.3f} |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cabinet_probe.md").write_text("\n".join(lines) + "\n")
    (args.out / "cabinet_probe.json").write_text(json.dumps(report, indent=1) + "\n")
    print(args.out / "cabinet_probe.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
