"""What the bundled models do on the recorded cabinet scene, against generated H-R scenes and slowed copies.

    python benchmarks/cabinet_probe.py     # ~2 min on 2 cores; writes benchmarks/results/cabinet_probe.{md,json}

Four questions about the conditional model's loss to zero velocity on the CoMaD cabinet snapshot, and about its figures:

- *Where do its forecast hands go?* The mean distance the wrists and hands travel in the forecast second
  and in the recording, and the median cosine between each and the way to the robot's keypoints at
  t + 1 s, on the snapshot and on generated H-R scenes (whose robot stands about half as far away).
- *Is it the person's speed?* The snapshot resampled 1.5x, 2x and 3x slower (linear interpolation at
  the capture rate, then the usual 15 Hz windows), so the same movement arrives at generated speeds.
- *Does it fade with the robot's distance?* The snapshot's robot (its whole window) moved horizontally
  towards or away from the person, along the line from the person's last ``BackTop`` to the robot's last
  keypoints, as the training's placement augmentation (``interact.train.robot_away``) moves it. The
  person's recorded motion no longer answers such a scene, so only the forecast is reported.
- *Does the mocap figure lean on its still robot?* The held-out mocap windows come with a robot that
  stands still 1.2 m in front (``interact.real.static_robot``), as do the mocap windows rehearsed in
  training. The same windows with that robot moving as generated H-R robots move (each window takes
  the motion of a generated window whose robot travels more than 10 cm, turned to the person's
  heading, around the still robot's place): a model that has learnt "a still robot means a person
  on their own" forecasts differently there.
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
MOVED_M = (-0.75, -0.5, 0.0, 0.5, 1.0)  # negative: towards the person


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


def _table(report: dict, part: str, columns: str, cells) -> list[str]:
    """One markdown table: a row per model and entry of ``report[model][part]``; ``columns`` names the
    columns after the model's, the entry's key first, ``cells(entry)`` writes the rest."""
    count = columns.count("|") + 1
    lines = [f"| model | {columns} |", "|---|---|" + "---:|" * (count - 1)]
    for name, entry in report.items():
        lines += [f"| {name} | {key} | {cells(values)} |" for key, values in entry[part].items()]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    episode = comad.load_episode(real.SNAPSHOT)
    generated = W.make_windows(generate.generate_episodes("HR", n_per_task=2, seed=1234))
    mocap = real.sequence_windows(real.mocap_clips("report")) if real.mocap_available() else None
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
            "robot_moved": {f"{m:+.2f}": hands(forecast, real.robot_moved(slow["as recorded"], m)) for m in MOVED_M},
        }
        if mocap is not None:
            report[name]["mocap_robot"] = {
                robot: {"windows": len(w.human), "fde_over_zero_velocity": fde_ratio(forecast, w), **hands(forecast, w)}
                for robot, w in (("still (as reported)", mocap), ("moving", real.robot_moving(mocap, generated)))}
    lines = ["# The cabinet snapshot: where the forecast hands go, and whether speed is the cause", "",
             "Command: `python benchmarks/cabinet_probe.py`. Wrists and hands, the forecast second: mean travel (m) "
             "and the median cosine with the way to the robot's keypoints at t + 1 s.", ""]
    lines += _table(report, "hands", "scenes | forecast travel | recorded travel | forecast towards the robot | "
                    "recorded towards the robot | robot distance (m)",
                    lambda h: f"{h['forecast_travel_m']:.3f} | {h['true_travel_m']:.3f} | {h['forecast_towards_robot_cos']:+.2f} | "
                              f"{h['true_towards_robot_cos']:+.2f} | {h['robot_distance_m']:.2f}")
    lines += ["", "The snapshot played slower (FDE at 1 s over zero velocity's on the same slowed windows):", ""]
    lines += _table(report, "slowed", "played | windows | FDE / zero velocity | forecast travel | recorded travel",
                    lambda s: f"{s['windows']} | {s['fde_over_zero_velocity']:.3f} | {s['forecast_travel_m']:.3f} | "
                              f"{s['true_travel_m']:.3f}")
    lines += ["", "The snapshot's robot moved towards (-) or away from (+) the person (the forecast only: the "
              "recorded person did not see that scene):", ""]
    lines += _table(report, "robot_moved", "robot moved (m) | robot distance (m) | forecast travel | forecast towards the robot",
                    lambda h: f"{h['robot_distance_m']:.2f} | {h['forecast_travel_m']:.3f} | {h['forecast_towards_robot_cos']:+.2f}")
    if mocap is not None:
        lines += ["", "The held-out mocap windows with their robot still (as `accuracy.md` reports them) and moving as "
                  "generated H-R robots move:", ""]
        lines += _table(report, "mocap_robot", "robot | windows | FDE / zero velocity | forecast travel | recorded travel",
                        lambda s: f"{s['windows']} | {s['fde_over_zero_velocity']:.3f} | {s['forecast_travel_m']:.3f} | "
                                  f"{s['true_travel_m']:.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cabinet_probe.md").write_text("\n".join(lines) + "\n")
    (args.out / "cabinet_probe.json").write_text(json.dumps(report, indent=1) + "\n")
    print(args.out / "cabinet_probe.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
