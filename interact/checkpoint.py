"""Checkpoints: weights plus everything export needs to write an honest model card.

Saved as plain tensors and JSON-able dicts and loaded with ``weights_only=True``: loading a
checkpoint never runs arbitrary pickled code.
"""

from __future__ import annotations

from pathlib import Path

import torch

from interact.model import InteRACT, ModelConfig


def save_checkpoint(path: Path, model: InteRACT, info: dict, optimizer=None, scheduler=None,
                    epoch: int | None = None) -> None:
    """``info``: JSON-able facts for the card (partner, training data and stages, metrics)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"config": model.cfg.to_dict(), "model": model.state_dict(), "info": info}
    if optimizer is not None:
        state["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        state["scheduler"] = scheduler.state_dict()
    if epoch is not None:
        state["epoch"] = epoch
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)  # atomic: a crash never leaves half a checkpoint


def load_state(path: Path) -> dict:
    return torch.load(Path(path), map_location="cpu", weights_only=True)


def load_checkpoint(path: Path) -> tuple[InteRACT, dict]:
    state = load_state(path)
    # checkpoints written before heading normalisation (or the gate) existed were trained without it
    model = InteRACT(ModelConfig(**{"heading": False, "gate": False, **state["config"]}))
    weights = dict(state["model"])
    weights.setdefault("shrink", model.shrink)  # saved before the shrink factors existed: none
    model.load_state_dict(weights)
    return model.eval(), dict(state.get("info", {}))
