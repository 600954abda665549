"""Evaluation: FDE at 1 s and ADE (mm) per task, on all windows and on the subsets that matter.

- *moving*: the person's wrists or hands travel more than ``MOVE_M`` over the horizon (a forecast of
  a person standing still says little);
- *partner acts*: the other agent's keypoints travel more than ``MOVE_M`` over the horizon, i.e.
  windows in which knowing the partner's next action can help.

Every table has two non-learned baselines beside the models: zero velocity and constant velocity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from interact import contract as C
from interact.checkpoint import load_checkpoint
from interact.metrics import MOVE_M, constant_velocity, per_window_errors, summarise, zero_velocity
from interact.model import InteRACT

T = C.HISTORY_FRAMES


@torch.inference_mode()
def predict(model: InteRACT, windows, partner: str, batch_size: int = 512, hide_future: bool = False) -> np.ndarray:
    """Forecasts [N, F, 9, 3] for every window, conditioned on the partner's true future action.

    ``hide_future``: the query is the partner's last observed pose instead (the partner "stays"), which
    tells how much of a conditional model's accuracy comes from knowing the partner's next action.
    """
    model.eval()
    out = []
    for start in range(0, len(windows.human), batch_size):
        human = torch.from_numpy(np.asarray(windows.human[start:start + batch_size], np.float32))
        other = torch.from_numpy(np.asarray(windows.other[start:start + batch_size], np.float32))
        query = other[:, T - 1:T] if hide_future else other[:, -1:]
        out.append(model(human[:, :T], other[:, :T], query, partner=partner)[:, 0].numpy())
    return np.concatenate(out) if out else np.zeros((0, C.HORIZON_FRAMES, C.N_JOINTS, 3), np.float32)


def subsets(windows) -> dict[str, np.ndarray]:
    human, other = np.asarray(windows.human), np.asarray(windows.other)
    hands = list(C.WRIST_HAND_JOINTS)
    human_travel = np.linalg.norm(human[:, -1, hands] - human[:, T - 1, hands], axis=-1).max(-1)
    other_travel = np.linalg.norm(other[:, -1] - other[:, T - 1], axis=-1).max(-1)
    moving = human_travel > MOVE_M
    return {"all": np.ones(len(human), bool), "moving": moving, "partner_acts": moving & (other_travel > MOVE_M)}


def task_names(windows) -> list[str]:
    return [windows.task_of(i) for i in range(len(windows.human))]


def errors_by_method(predictions: dict[str, np.ndarray], windows) -> dict[str, dict[str, np.ndarray]]:
    """Per-window errors of the two non-learned baselines and of every prediction, by method name."""
    truth = np.asarray(windows.human[:, T:])
    history = np.asarray(windows.human[:, :T])
    methods = {"zero velocity": zero_velocity(history), "constant velocity": constant_velocity(history),
               **predictions}
    return {name: per_window_errors(pred, truth) for name, pred in methods.items()}


def table(predictions: dict[str, np.ndarray], windows, errors: dict | None = None) -> dict:
    """{method: {subset: {task or 'all tasks': summary}}}, predictions keyed by method name
    (``errors``: ``errors_by_method`` of the same, if already computed)."""
    errors = errors_by_method(predictions, windows) if errors is None else errors
    masks = subsets(windows)
    tasks = np.asarray(task_names(windows))
    report: dict = {}
    for name, method_errors in errors.items():
        report[name] = {}
        for subset, mask in masks.items():
            rows = {"all tasks": summarise(method_errors, mask)}
            for task in sorted(set(tasks)):
                rows[task] = summarise(method_errors, mask & (tasks == task))
            report[name][subset] = rows
    return report


def evaluate_checkpoint(checkpoint: Path, data: str = "hr", seed: int = 0, options: dict | None = None) -> dict:
    """FDE/ADE of one checkpoint on the test split of a data source (``hh`` or ``hr``)."""
    from interact.datasets import build_sources

    model, info = load_checkpoint(checkpoint)
    windows = build_sources(options or {}, needed={f"{data}_test"}, seed=seed)[f"{data}_test"]
    partner = "robot" if data == "hr" else "human"
    return table({info.get("training", {}).get("run", "model"): predict(model, windows, partner)}, windows)
