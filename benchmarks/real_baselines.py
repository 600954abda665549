"""Which fixed motion prior each recording rewards: simple forecasters on every recorded and generated set.

    python benchmarks/real_baselines.py     # under a minute on 2 cores; writes benchmarks/results/real_baselines.{md,json}

No training: each row is a closed-form forecast from the history alone, measured like the models in
``interact.real`` (FDE at 1 s, paired against zero velocity). Two families, each at a few strengths:

- *damped velocity*: the hands and body keep their recent velocity (over the last ``m`` frames), fading
  with time constant ``tau``: what a person carrying on with a movement does;
- *back toward the history's mean*: every joint moves a fraction ``a`` of the way to its mean position over
  the last second: what a person coming back from a reach does;
- *a reach that stops*: damped velocity, except that a joint slowing down comes to rest where the
  deceleration it shows stops it, if that is sooner: where a reach ends.

The sets are the report sets (the CoMaD cabinet snapshot and the held-out mocap clips), the selection
clip, the training clips, and generated H-R and H-H windows. A recording that rewards one family and
punishes the other says what a model trained or selected on it learns to do; that is the point of the
table, not the best row (nothing here is fitted to the report sets).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.sim_to_real import write_table  # noqa: E402
from interact import contract as C, real  # noqa: E402
from interact.data import generate, windows as W  # noqa: E402

H = C.HORIZON_FRAMES
DAMPED = [(3, 0.1), (3, 0.2), (5, 0.33)]  # (frames the velocity is taken over, time constant in s)
TOWARD_MEAN = [0.25, 0.5, 1.0]  # the fraction of the way to the history's mean
STOPPING = [(2, 0.1), (2, 0.2)]  # (frames each of the two velocities is taken over, tau where not slowing)
TEXT = ("Closed-form forecasts from the history alone, no training: FDE at 1 s in mm, the ratio to zero velocity "
        "in brackets (below 1: better than holding the last pose). The cabinet snapshot is one 3 s recording: its "
        "128 windows are 16 starts at each of 8 capture phases, so its standard errors count one movement many "
        "times over.")


def damped_velocity(frames: int, tau_s: float):
    steps = np.arange(1, H + 1)[None, :, None, None]
    fade = tau_s * C.RATE_HZ * (1.0 - np.exp(-steps / (tau_s * C.RATE_HZ)))  # frames travelled at unit velocity

    def forecast(human, robot, candidates):
        human = np.asarray(human, np.float64)
        velocity = (human[:, -1:] - human[:, -1 - frames : -frames]) / frames  # [N, 1, J, 3] per frame
        future = human[:, -1:] + velocity * fade
        return np.repeat(future[:, None], candidates.shape[1], axis=1)

    return forecast


def toward_mean(fraction: float):
    def forecast(human, robot, candidates):
        human = np.asarray(human, np.float64)
        last = human[:, -1:]
        future = np.broadcast_to(last + fraction * (human.mean(axis=1, keepdims=True) - last), (len(human), H, *last.shape[2:]))
        return np.repeat(future[:, None], candidates.shape[1], axis=1)

    return forecast


def stopping_reach(frames: int, tau_s: float):
    steps = np.arange(1, H + 1)[None, :, None, None]  # [1, H, 1, 1] frames ahead
    fade = tau_s * C.RATE_HZ * (1.0 - np.exp(-steps / (tau_s * C.RATE_HZ)))

    def forecast(human, robot, candidates):
        human = np.asarray(human, np.float64)
        velocity = (human[:, -1] - human[:, -1 - frames]) / frames  # [N, J, 3] per frame
        before = (human[:, -1 - frames] - human[:, -1 - 2 * frames]) / frames
        speed = np.linalg.norm(velocity, axis=-1, keepdims=True)  # [N, J, 1]
        heading = velocity / np.maximum(speed, 1e-9)
        slowing = -np.sum((velocity - before) / frames * heading, axis=-1, keepdims=True)  # per frame^2
        stops = slowing > 0
        until = np.minimum(steps, np.where(stops, speed / np.where(stops, slowing, 1.0), 0.0)[:, None])
        damped = speed[:, None] * fade  # [N, H, J, 1]
        travel = np.where(stops[:, None], np.minimum(damped, speed[:, None] * until - 0.5 * slowing[:, None] * until**2), damped)
        future = human[:, -1:] + heading[:, None] * travel
        return np.repeat(future[:, None], candidates.shape[1], axis=1)

    return forecast


def forecasters() -> dict:
    out = {f"damped velocity, m = {m}, tau = {tau:g} s": damped_velocity(m, tau) for m, tau in DAMPED}
    out.update({f"back toward the history's mean, a = {a:g}": toward_mean(a) for a in TOWARD_MEAN})
    out.update({f"a reach that stops, m = {m}, tau = {tau:g} s": stopping_reach(m, tau) for m, tau in STOPPING})
    return out


def sets(episodes: int) -> dict[str, W.Windows]:
    out = real.real_sets()
    if real.mocap_available():
        out[real.selection_name()] = real.selection_windows()
        out["training clips"] = real.sequence_windows(real.mocap_clips("train"))
    for kind in ("HR", "HH"):
        out[f"generated {kind[0]}-{kind[1]}"] = W.make_windows(generate.generate_episodes(kind, n_per_task=episodes, seed=7))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2, help="generated episodes per task")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    started = time.time()
    models = forecasters()
    windows = sets(args.episodes)
    report = real.evaluate(models, windows)
    write_table(report, ["zero velocity", "constant velocity", *models], windows, ("all",), "forecast",
                "Which fixed motion prior each recording rewards", "real_baselines", False,
                (time.time() - started) / 60, TEXT, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
