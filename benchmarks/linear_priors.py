"""What each training source teaches, read off the simplest learned forecaster: a linear map from the
last second to the next, fitted in closed form to one source at a time and judged on recorded motion.

    python benchmarks/linear_priors.py      # ~1 min on 2 cores; writes benchmarks/results/linear_priors.{md,json}

The model (``fit_linear``): ridge regression from the history (every joint relative to the last pose,
15 frames) to the next 15 frames. *Equivariant*: one map for the two horizontal axes and one for the
vertical, shared by x and y, so a scene turned about the vertical gives the same forecast turned; it
cannot learn which way people face in the scenes it was fitted on. *Person's frame*: the scene first
turned to the person's facing (as ``InteRACT.frame`` does), one map for all 27 coordinates, so it can.

The sources: generated H-R and H-H scenes (``interact.data.generate``, seed 0), the mocap training clips
of ``interact.real``, and generated H-R with the mocap clips together. The last row blends the maps
fitted on generated H-R and on the mocap clips by a classifier of which of the two a history resembles
(``RegimeGate``: logistic regression on features that do not depend on the heading, the clips stalled as
recordings stall so that held frames tell nothing); its mean weight on each set is in the text.

No number here was fitted on a report set, but the rows were chosen after the first look at them; they
are a diagnosis of the data, not a model to ship.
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

T, F, J = C.HISTORY_FRAMES, C.HORIZON_FRAMES, C.N_JOINTS
LAMBDAS = (1.0, 100.0)
TEXT = ("Closed-form linear forecasts, each fitted to one training source: FDE at 1 s in mm, the ratio to zero "
        "velocity in brackets (below 1: better than holding the last pose). For comparison, from `accuracy.md`: the "
        "bundled InteRACT, trained on generated scenes and the mocap clips together, scores 1.00x on the cabinet and "
        "0.85x on the held-out clips, and 0.98x on generated H-R test scenes.")


# --- the linear map ----------------------------------------------------------------------------------

def _heading_turn(human: np.ndarray) -> np.ndarray:
    """[N, 3, 3]: the turn about the vertical that takes each window's last shoulder line to +y."""
    d = human[:, T - 1, 1, :2] - human[:, T - 1, 2, :2]
    angle = np.pi / 2 - np.arctan2(d[:, 1], d[:, 0])
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((len(human), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _relative(human: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Each window relative to its last observed pose [N, L, J, 3] (turned, in the person's frame), and
    the turn [N, 3, 3] that was applied."""
    human = np.asarray(human, np.float64)
    R = _heading_turn(human) if frame == "person" else np.broadcast_to(np.eye(3), (len(human), 3, 3))
    return np.einsum("nij,nlkj->nlki", R, human - human[:, T - 1 : T]), R


def _rows(rel: np.ndarray, frame: str) -> list[np.ndarray]:
    """The regression's samples: per axis group, [samples, L * J] (equivariant: x and y stacked)."""
    n, L = rel.shape[:2]
    if frame == "person":
        return [rel.reshape(n, L, J * 3).reshape(n, -1)]
    return [np.concatenate([rel[..., 0], rel[..., 1]]).reshape(2 * n, -1), rel[..., 2].reshape(n, -1)]


def fit_linear(sources: list[np.ndarray], lam: float, frame: str = "equivariant") -> list[np.ndarray]:
    """Ridge weights per axis group, mapping the history's frames to the forecast's, from windows
    [N, T + F, J, 3] of every source (each source weighted by its windows)."""
    per_source = [_rows(_relative(human, frame)[0], frame) for human in sources]
    weights = []
    for group in zip(*per_source):  # one axis group, every source's samples
        rows = np.concatenate(group)
        width = rows.shape[1] // (T + F) * T
        x, y = rows[:, :width], rows[:, width:]
        weights.append(np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T @ y))
    return weights


def linear_forecaster(weights: list[np.ndarray], frame: str = "equivariant"):
    def forecast(human, robot, candidates):
        human = np.asarray(human, np.float64)
        n = len(human)
        padded = np.concatenate([human, np.repeat(human[:, -1:], F, axis=1)], axis=1)  # the future is not read
        rel, R = _relative(padded, frame)
        history = rel[:, :T]
        if frame == "person":
            motion = (history.reshape(n, -1) @ weights[0]).reshape(n, F, J, 3)
        else:
            horizontal, vertical = weights
            motion = np.stack([(history[..., a].reshape(n, -1) @ (horizontal if a < 2 else vertical)).reshape(n, F, J)
                               for a in range(3)], axis=-1)
        future = np.einsum("nji,nlkj->nlki", R, motion) + human[:, -1:]
        return np.repeat(future[:, None], candidates.shape[1], axis=1)

    return forecast


# --- which source a history resembles ---------------------------------------------------------------------

def regime_features(human: np.ndarray) -> np.ndarray:
    """[N, 26], none of them depending on the heading: the back's height and horizontal offset a second
    ago, each wrist and hand's height and horizontal reach (last, mean, spread) and path length, all
    relative to the last BackTop, and the wrists' distance apart (mean and spread)."""
    h = np.asarray(human, np.float64)[:, :T]
    rel = h - h[:, -1:, :1]
    hands = rel[:, :, list(C.WRIST_HAND_JOINTS)]
    height, reach = hands[..., 2], np.linalg.norm(hands[..., :2], axis=-1)  # [N, T, 4]
    apart = np.linalg.norm(h[:, :, C.WRIST_HAND_JOINTS[0]] - h[:, :, C.WRIST_HAND_JOINTS[1]], axis=-1)
    path = np.linalg.norm(np.diff(hands, axis=1), axis=-1).sum(1)
    back = rel[:, 0, 0]
    return np.concatenate([back[:, 2:], np.linalg.norm(back[:, :2], axis=-1, keepdims=True),
                           height[:, -1], reach[:, -1], height.mean(1), reach.mean(1), height.std(1), reach.std(1),
                           path, apart.mean(1, keepdims=True), apart.std(1, keepdims=True)], axis=1)


class RegimeGate:
    """Logistic regression: the probability that a history is of the ``inside`` source, each source
    weighted to half, a small L2 penalty on standardised features, plain gradient descent."""

    def __init__(self, inside: np.ndarray, outside: np.ndarray, steps: int = 400, rate: float = 2.0, l2: float = 1e-3):
        a, b = regime_features(inside), regime_features(outside)
        x = np.concatenate([a, b])
        label = np.concatenate([np.ones(len(a)), np.zeros(len(b))])
        self.mean, self.scale = x.mean(0), x.std(0) + 1e-6
        z = self._design(x)
        share = np.where(label == 1, 0.5 / len(a), 0.5 / len(b))
        self.weight = np.zeros(z.shape[1])
        for _ in range(steps):
            gradient = z.T @ (share * (self._sigmoid(z @ self.weight) - label))
            gradient[:-1] += l2 * self.weight[:-1]
            self.weight -= rate * gradient

    @staticmethod
    def _sigmoid(v: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-v))

    def _design(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate([(x - self.mean) / self.scale, np.ones((len(x), 1))], axis=1)

    def __call__(self, human: np.ndarray) -> np.ndarray:
        return self._sigmoid(self._design(regime_features(human)) @ self.weight)


def stalled(human: np.ndarray, seed: int = 0) -> np.ndarray:
    """Every window with frames held at random, as CoMaD's recorder holds them (``interact.train.stall``)."""
    import torch

    from interact.train import stall

    held = stall({"human": torch.from_numpy(np.ascontiguousarray(human))}, torch.Generator().manual_seed(seed), 1.0)
    return held["human"].numpy()


def blended(gate: RegimeGate, inside, outside):
    def forecast(human, robot, candidates):
        p = gate(human)[:, None, None, None, None]
        return p * inside(human, robot, candidates) + (1.0 - p) * outside(human, robot, candidates)

    return forecast


# --- the run ---------------------------------------------------------------------------------------------

def sources(episodes: int) -> dict[str, np.ndarray]:
    out = {f"generated {k[0]}-{k[1]}": np.asarray(W.make_windows(generate.generate_episodes(k, n_per_task=episodes, seed=0),
                                                                  phases=[0]).human) for k in ("HR", "HH")}
    out["mocap training clips"] = np.asarray(real.sequence_windows(real.mocap_clips("train")).human)
    return out


def sets(episodes: int) -> dict[str, W.Windows]:
    out = real.real_sets()
    out[real.selection_name()] = real.selection_windows()
    out["generated H-R validation"] = W.make_windows(generate.generate_episodes("HR", n_per_task=max(episodes // 5, 1), seed=5),
                                                      phases=[0])
    return out


def forecasters(data: dict[str, np.ndarray]) -> tuple[dict, RegimeGate]:
    hr, hh, mocap = data["generated H-R"], data["generated H-H"], data["mocap training clips"]
    models = {}
    for lam in LAMBDAS:
        for name, fitted_on in (("generated H-R", [hr]), ("generated H-H", [hh]), ("mocap training clips", [mocap]),
                                ("generated H-R and the mocap clips", [hr, mocap])):
            models[f"equivariant, on {name}, lambda = {lam:g}"] = linear_forecaster(fit_linear(fitted_on, lam))
        models[f"person's frame, on generated H-R, lambda = {lam:g}"] = linear_forecaster(fit_linear([hr], lam, "person"), "person")
    gate = RegimeGate(hr, stalled(mocap))
    inside = linear_forecaster(fit_linear([hr], LAMBDAS[-1]))
    outside = linear_forecaster(fit_linear([mocap], LAMBDAS[-1]))
    models[f"blend by the regime gate (generated H-R against the mocap clips), lambda = {LAMBDAS[-1]:g}"] = blended(gate, inside, outside)
    return models, gate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="generated episodes per task to fit on")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if not real.mocap_available():
        raise SystemExit("needs holosoma-retargeting (pip install --no-deps holosoma-retargeting==0.1.0)")
    started = time.time()
    models, gate = forecasters(sources(args.episodes))
    windows = sets(args.episodes)
    report = real.evaluate(models, windows)
    weights = {name: round(float(gate(np.asarray(w.human)).mean()), 2) for name, w in windows.items()}
    text = TEXT + (" The regime gate's mean weight on the generated H-R map, per set: " +
                   ", ".join(f"{name} {p:.2f}" for name, p in weights.items()) + ".")
    write_table(report, ["zero velocity", "constant velocity", *models], windows, ("all",), "linear forecast, fitted",
                "What each training source teaches a linear forecaster, judged on recorded motion", "linear_priors",
                False, (time.time() - started) / 60, text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
