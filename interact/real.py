"""Recorded motion as the yardstick: every model is measured on real people, not only on generated ones.

The recordings the project has, and what each is used for (kept apart, so no figure it reports was
tuned on the data it is reported on):

- ``report``: the CoMaD cabinet H-R snapshot (``../shared/data/comad_snapshot``, one real person
  beside a real FR3, 3 s at 120 Hz, all 8 decimation phases: 128 windows) and two held-out
  motion-capture clips of ``holosoma-retargeting`` (climbing ``seq_4`` and OMOMO ``sub10``);
- ``select``: the climbing clip ``seq_3``, on which the shrink factors are fitted (``calibrate_shrink``)
  and the shipped stage is chosen;
- ``train``: the other three climbing clips and OMOMO ``sub3``, used in single-person pre-training and
  rehearsal.

``SELECT_TAIL`` > 0 moves the end of every climbing training clip into the selection set (no frame in
both), so that selection sees every climbing session, not one. It is 0: with a quarter moved, the
selection set still preferred the longer budget that the held-out clips reject, and the cabinet got
worse (``python benchmarks/budget.py --select-tail 0.25``, ``benchmarks/results/budget-select-tail.md``).

Mocap clips have one person and no robot: a model that takes a robot is given one that stands still
1.2 m in front of the person (the same keypoints over the history and as the candidate), so it is
measured on the person's own motion, the marginal task.

A forecaster here is any function ``(human_history [N,15,9,3], robot_history [N,15,2,3],
candidates [N,K,2,3]) -> [N,K,15,9,3]``: a torch model (``torch_forecaster``) or an exported graph
run by ONNX Runtime (``onnx_forecaster``), so the bundled models are measured as they are served.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Callable

import numpy as np

from interact import contract as C
from interact.data import amass, comad, windows as W
from interact.metrics import MOVE_M, constant_velocity, per_window_errors, zero_velocity

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR"
T = C.HISTORY_FRAMES
ROBOT_MOVES_M = MOVE_M  # the conditioning gain is measured where the robot travels more than this

# which holosoma clip serves which purpose (by name prefix)
MOCAP_ROLES = {
    "train": ("mocap_climb_seq_0", "mocap_climb_seq_1", "mocap_climb_seq_2", "sub3_largebox"),
    "select": ("mocap_climb_seq_3",),
    "report": ("mocap_climb_seq_4", "sub10_largebox"),
}
SELECT_TAIL = 0.0  # the share of every climbing training clip, at its end, that is selection data instead

Forecaster = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


# --- the recordings ----------------------------------------------------------------------------------

def mocap_available() -> bool:
    return amass.holosoma_demo_dir() is not None


def mocap_clips(role: str) -> list[amass.Sequence]:
    """The recorded motion of one role ("train", "select", "report"), each clip at its own rate: whole
    clips, and with ``SELECT_TAIL`` the head of a training clip in "train" and its tail in "select"."""
    clips = amass.load_holosoma_clips()
    named = {r: [c for c in clips if c.name.startswith(prefixes)] for r, prefixes in MOCAP_ROLES.items()}
    if role == "report":
        return named["report"]
    cuts = [(c, _tail_start(c)) for c in named["train"]]
    if role == "train":
        return [amass.Sequence(c.joints[:cut], c.rate_hz, c.name, c.source) for c, cut in cuts]
    if role == "select":
        return named["select"] + [amass.Sequence(c.joints[cut:], c.rate_hz, f"{c.name} (last {SELECT_TAIL:.0%})", c.source)
                                  for c, cut in cuts if cut < len(c)]
    raise ValueError(f"role must be one of {sorted(MOCAP_ROLES)}, got {role!r}")


def _tail_start(clip: amass.Sequence) -> int:
    """Where a training clip's selection tail starts: ``len(clip)`` (no tail) where the tail would not
    hold one window (the 6.5 s OMOMO clip), so that no training frame is given up for nothing."""
    cut = int(round(len(clip) * (1.0 - SELECT_TAIL)))
    window = int(np.ceil(C.WINDOW_FRAMES * clip.rate_hz / C.RATE_HZ))
    return cut if SELECT_TAIL > 0 and len(clip) - cut >= window else len(clip)


def selection_name() -> str:
    """How reports name the selection set."""
    if not SELECT_TAIL:
        return "selection clip (" + ", ".join(MOCAP_ROLES["select"]) + ")"
    return ("selection set (" + ", ".join(MOCAP_ROLES["select"]) +
            f" and the last {SELECT_TAIL:.0%} of each climbing training clip)")


def selection_windows() -> W.Windows:
    """The selection set's windows (``sequence_windows`` of the "select" role), read once per process
    and ``SELECT_TAIL`` (a few seconds each time otherwise); shared, so not to be changed by callers."""
    return _selection_windows(SELECT_TAIL)


@functools.lru_cache(maxsize=2)
def _selection_windows(tail: float) -> W.Windows:
    return sequence_windows(mocap_clips("select"))


def static_robot(human: np.ndarray) -> np.ndarray:
    """Robot keypoints [N, L, 2, 3] that stand still 1.2 m in front of each window's person (facing
    from the last observed shoulder line), at chest height, the approach axis pointing down."""
    last = human[:, T - 1]  # [N, 9, 3]
    d = last[:, 1, :2] - last[:, 2, :2]  # left minus right shoulder
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-6)
    forward = np.stack([-d[:, 1], d[:, 0]], -1)  # the left-hand normal of the shoulder line
    first = np.concatenate([last[:, 0, :2] + 1.2 * forward, last[:, 0, 2:] - 0.35], -1)  # [N, 3]
    second = first - np.array([0.0, 0.0, 0.14], np.float32)
    keypoints = np.stack([first, second], 1).astype(np.float32)  # [N, 2, 3]
    return np.repeat(keypoints[:, None], human.shape[1], axis=1)


# --- the robot in recorded scenes, moved --------------------------------------------------------------

def _way_to_robot(human: np.ndarray, other: np.ndarray) -> np.ndarray:
    """[N, 3]: from each window's last BackTop to its robot's last keypoints, horizontal."""
    way = other[:, T - 1].mean(axis=1) - human[:, T - 1, 0]
    way[:, 2] = 0.0
    return way


def _heading(human: np.ndarray, other: np.ndarray) -> np.ndarray:
    """[N]: the horizontal angle of ``_way_to_robot``."""
    way = _way_to_robot(human, other)
    return np.arctan2(way[:, 1], way[:, 0])


def robot_moved(windows: W.Windows, metres: float) -> W.Windows:
    """Every window with its robot (its whole window) moved ``metres`` farther from the person,
    horizontally (closer if negative); the person's motion stays as it was."""
    human, other = np.asarray(windows.human), np.asarray(windows.other)
    away = _way_to_robot(human, other)
    away /= np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-6)
    return dataclasses.replace(windows, other=(other + metres * away[:, None, None, :]).astype(np.float32))


def robot_moving(windows: W.Windows, donors: W.Windows, rng: np.random.Generator | None = None) -> W.Windows:
    """``windows`` with the robot motion of ``donors`` whose robot travels more than 10 cm (in turn, or
    drawn with ``rng``) added around each window's robot, turned to the window's way to the robot: a
    scene whose robot moves as generated H-R robots move, the person's motion unchanged."""
    human, other = np.asarray(windows.human), np.asarray(windows.other)
    d_human, d_other = np.asarray(donors.human), np.asarray(donors.other)
    travel = np.linalg.norm(d_other[:, -1] - d_other[:, 0], axis=-1).max(axis=-1)
    keep = np.flatnonzero(travel > ROBOT_MOVES_M)
    pick = keep[np.arange(len(human)) % len(keep)] if rng is None else rng.choice(keep, size=len(human))
    motion = d_other[pick] - d_other[pick, T - 1].mean(axis=1)[:, None, None]  # [N, 30, 2, 3], 0 at "now"
    turn = _heading(human, other) - _heading(d_human[pick], d_other[pick])
    c, s = np.cos(turn)[:, None, None], np.sin(turn)[:, None, None]
    turned = np.stack([c * motion[..., 0] - s * motion[..., 1], s * motion[..., 0] + c * motion[..., 1],
                       motion[..., 2]], axis=-1)
    return dataclasses.replace(windows, other=(other + turned).astype(np.float32))


def sequence_windows(clips: list[amass.Sequence], task: str = "mocap") -> W.Windows:
    """Every 15 Hz window of single-person clips (every decimation phase), with a still robot."""
    parts = []
    for clip in clips:
        stride = int(round(clip.rate_hz / C.RATE_HZ))
        for phase in range(max(stride, 1)):
            joints = amass.resample(clip.joints, clip.rate_hz, C.RATE_HZ, phase=phase)
            n = len(joints) - C.WINDOW_FRAMES + 1
            if n <= 0:
                continue
            human = np.stack([joints[i : i + C.WINDOW_FRAMES] for i in range(n)]).astype(np.float32)
            keep = ~np.all(human == 0, axis=-1).any(axis=(1, 2))
            human = human[keep]
            k = len(human)
            parts.append(W.Windows(
                human=human, other=static_robot(human),
                teleop=np.zeros((k, C.WINDOW_FRAMES, 2, 3), np.float32), has_teleop=np.zeros(k, bool),
                other_is_robot=np.ones(k, bool), task=np.zeros(k, np.int16), episode=np.zeros(k, np.int32),
                start=np.flatnonzero(keep).astype(np.int32), phase=np.full(k, phase, np.int8),
                task_names=(task,), episode_names=(clip.name,),
            ))
    return W.concat(parts)


def snapshot_windows(path: Path = SNAPSHOT) -> W.Windows:
    """The CoMaD cabinet H-R snapshot: every window of all 8 decimation phases (128)."""
    return W.make_windows([comad.load_episode(path)], phases=range(C.CAPTURE_STRIDE))


def real_sets(path: Path = SNAPSHOT) -> dict[str, W.Windows]:
    """The report sets, by name. Mocap clips only where holosoma-retargeting is installed."""
    sets = {"CoMaD cabinet H-R": snapshot_windows(path)}
    if mocap_available():
        sets["mocap, held-out clips"] = sequence_windows(mocap_clips("report"))
    return sets


# --- forecasters ---------------------------------------------------------------------------------------

def torch_forecaster(model, partner: str = "robot", batch_size: int = 512) -> Forecaster:
    import torch

    model.eval()

    def forecast(human, robot, candidates):
        out = []
        with torch.no_grad():
            for s in range(0, len(human), batch_size):
                h, r, c = (torch.from_numpy(np.ascontiguousarray(a[s : s + batch_size], np.float32))
                           for a in (human, robot, candidates))
                out.append(model(h, r, c, partner=partner).numpy())
        return np.concatenate(out)

    return forecast


def onnx_forecaster(graph: Path, batch_size: int = 512) -> Forecaster:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])

    def forecast(human, robot, candidates):
        out = []
        for s in range(0, len(human), batch_size):
            feeds = {C.INPUT_HUMAN_HISTORY: np.ascontiguousarray(human[s : s + batch_size], np.float32),
                     C.INPUT_ROBOT_HISTORY: np.ascontiguousarray(robot[s : s + batch_size], np.float32),
                     C.INPUT_CANDIDATES: np.ascontiguousarray(candidates[s : s + batch_size], np.float32)}
            out.append(session.run([C.OUTPUT_HUMAN_FUTURE], feeds)[0])
        return np.concatenate(out)

    return forecast


def forecasts(forecast: Forecaster, windows: W.Windows, robot_stays: bool = False) -> np.ndarray:
    """[N, F, 9, 3]: one forecast per window, the candidate being the robot's recorded keypoints at
    t + 1 s (or, ``robot_stays``, its last observed keypoints)."""
    human, other = np.asarray(windows.human), np.asarray(windows.other)
    query = other[:, T - 1 : T] if robot_stays else other[:, -1:]
    return forecast(human[:, :T], other[:, :T], query)[:, 0]


# --- calibration on the selection recording --------------------------------------------------------------

def fit_shrink(motion: np.ndarray, truth_motion: np.ndarray, grid: int = 41) -> np.ndarray:
    """Per forecast frame, the factor in [0, 1] on the model's motion that minimises the mean joint
    error on the given windows (a grid search: the error is a distance, not a square).

    motion, truth_motion [N, F, 9, 3]: forecast and true positions relative to the last observed pose.
    Factor 0 is "hold the last pose", so the fitted forecast is never worse than that on these windows.
    """
    factors = np.linspace(0.0, 1.0, grid)
    out = np.empty(motion.shape[1])
    for f in range(motion.shape[1]):
        err = [np.linalg.norm(a * motion[:, f] - truth_motion[:, f], axis=-1).mean() for a in factors]
        out[f] = factors[int(np.argmin(err))]
    return out


def calibrate_shrink(model, windows: W.Windows, partner: str = "robot") -> np.ndarray:
    """Fit ``model.shrink`` on ``windows`` (the selection recording) and store it in the model."""
    import torch

    with torch.no_grad():
        model.shrink.fill_(1.0)
    pred = forecasts(torch_forecaster(model, partner), windows)
    last = np.asarray(windows.human[:, T - 1 : T])
    factors = fit_shrink(pred - last, np.asarray(windows.human[:, T:]) - last)
    with torch.no_grad():
        model.shrink.copy_(torch.from_numpy(factors.astype(np.float32)))
    return factors


# --- the report ------------------------------------------------------------------------------------------

def _stat(values: np.ndarray) -> dict:
    n = len(values)
    return {"mean": float(values.mean()) if n else float("nan"),
            "se": float(values.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"), "n": int(n)}


def subsets(windows: W.Windows) -> dict[str, np.ndarray]:
    human, other = np.asarray(windows.human), np.asarray(windows.other)
    hands = list(C.WRIST_HAND_JOINTS)
    travel = np.linalg.norm(human[:, -1, hands] - human[:, T - 1, hands], axis=-1).max(-1)
    robot_travel = np.linalg.norm(other[:, -1] - other[:, T - 1], axis=-1).max(-1)
    moving = travel > MOVE_M
    return {"all": np.ones(len(human), bool), "moving": moving, "still": ~moving,
            "robot moves": robot_travel > ROBOT_MOVES_M}


def evaluate(models: dict[str, Forecaster], sets: dict[str, W.Windows], conditional: set[str] = frozenset()) -> dict:
    """FDE/ADE of every model and both velocity baselines on every set and subset, each paired
    against zero velocity; for ``conditional`` models, the gain from the robot's true next keypoints
    over "the robot stays" on the windows where the robot moves."""
    report: dict = {}
    for set_name, windows in sets.items():
        human = np.asarray(windows.human)
        truth, history = human[:, T:], human[:, :T]
        preds = {"zero velocity": zero_velocity(history), "constant velocity": constant_velocity(history)}
        for name, fn in models.items():
            preds[name] = forecasts(fn, windows)
        errors = {name: per_window_errors(p, truth) for name, p in preds.items()}
        zv = errors["zero velocity"]["fde_mm"]
        masks = subsets(windows)
        entry: dict = {"windows": len(human), "subsets": {k: int(m.sum()) for k, m in masks.items()}, "methods": {}}
        for name, e in errors.items():
            row = {}
            for sub, mask in masks.items():
                if sub == "robot moves" or not mask.any():
                    continue
                diff = e["fde_mm"][mask] - zv[mask]
                row[sub] = {"fde_mm": _stat(e["fde_mm"][mask]), "ade_mm": _stat(e["ade_mm"][mask]),
                            "vs_zero_velocity_mm": _stat(diff),
                            "ratio_to_zero_velocity": float(e["fde_mm"][mask].mean() / max(zv[mask].mean(), 1e-9))}
            entry["methods"][name] = row
        gains = {}
        acts = masks["robot moves"]
        for name in conditional & set(models):
            if not acts.any():
                continue
            stays = per_window_errors(forecasts(models[name], windows, robot_stays=True), truth)["fde_mm"]
            gains[name] = _stat(stays[acts] - errors[name]["fde_mm"][acts])
        entry["conditioning_gain_mm"] = gains
        report[set_name] = entry
    return report


def _pm(s: dict, digits: int = 1) -> str:
    return f"{s['mean']:.{digits}f} ± {s['se']:.{digits}f}"


def markdown(report: dict) -> list[str]:
    """Tables: per set, FDE by subset with the paired difference to zero velocity, and the gain."""
    lines = []
    for set_name, entry in report.items():
        subs = [s for s in ("all", "moving", "still") if entry["subsets"].get(s)]
        counts = ", ".join(f"{s} {entry['subsets'][s]}" for s in subs)
        lines += [f"### {set_name} ({entry['windows']} windows: {counts})", "",
                  "| method | " + " | ".join(f"FDE {s}" for s in subs) + " | " +
                  " | ".join(f"vs zero velocity, {s}" for s in subs) + " |",
                  "|---|" + "---:|" * (2 * len(subs))]
        for name, row in entry["methods"].items():
            cells = [_pm(row[s]["fde_mm"]) for s in subs]
            rel = []
            for s in subs:
                d = row[s]["vs_zero_velocity_mm"]
                rel.append("–" if name == "zero velocity" else
                           f"{d['mean']:+.1f} ± {d['se']:.1f} ({row[s]['ratio_to_zero_velocity']:.2f}x)")
            lines.append(f"| {name} | " + " | ".join(cells) + " | " + " | ".join(rel) + " |")
        if entry["conditioning_gain_mm"]:
            n = entry["subsets"].get("robot moves", 0)
            lines += ["", f"Conditioning gain on the {n} windows where the robot moves more than "
                      f"{ROBOT_MOVES_M * 100:.0f} cm (FDE with the robot's last keypoints as the candidate, minus FDE "
                      "with its recorded keypoints at t + 1 s; positive: knowing where the robot goes helps):", ""]
            for name, g in entry["conditioning_gain_mm"].items():
                lines.append(f"- {name}: {g['mean']:+.1f} ± {g['se']:.1f} mm")
        lines.append("")
    return lines
