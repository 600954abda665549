"""Export a trained checkpoint to the model store: ``<store>/<name>/<version>/model.onnx + model.json``.

The card (``model.json``) is the contract between training and serving: the server reads tensor
names, shapes, joint names, rates and frames from it and imports nothing from this package. The
graph takes world-frame arrays and returns world-frame forecasts (all normalisation is inside), with
dynamic batch and candidate axes.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import subprocess
import warnings
from pathlib import Path

import torch

from interact import contract as C
from interact.checkpoint import load_checkpoint
from interact.model import InteRACT

CARD_SCHEMA_VERSION = 1
OPSET = 17


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def source_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def tensor_specs() -> tuple[list[dict], list[dict]]:
    """Input and output tensors in KServe v2 metadata style (-1 marks a dynamic axis)."""
    T, F, J, P = C.HISTORY_FRAMES, C.HORIZON_FRAMES, C.N_JOINTS, C.N_KEYPOINTS
    inputs = [
        {"name": C.INPUT_HUMAN_HISTORY, "datatype": "FP32", "shape": [-1, T, J, 3],
         "axes": ["batch", "time", "joint", "xyz"],
         "description": "the person's last 1 s at 15 Hz, oldest first, world frame, metres"},
        {"name": C.INPUT_ROBOT_HISTORY, "datatype": "FP32", "shape": [-1, T, P, 3],
         "axes": ["batch", "time", "keypoint", "xyz"],
         "description": "the robot's end-effector keypoints over the same 1 s, world frame"},
        {"name": C.INPUT_CANDIDATES, "datatype": "FP32", "shape": [-1, -1, P, 3],
         "axes": ["batch", "candidate", "keypoint", "xyz"],
         "description": "candidate robot actions: keypoints planned for t + 1 s, world frame"},
    ]
    outputs = [
        {"name": C.OUTPUT_HUMAN_FUTURE, "datatype": "FP32", "shape": [-1, -1, F, J, 3],
         "axes": ["batch", "candidate", "time", "joint", "xyz"],
         "description": "the person's next 1 s at 15 Hz for each candidate, world frame, metres"},
    ]
    return inputs, outputs


def export_onnx(model: InteRACT, path: Path, partner: str = "robot") -> None:
    """Write the graph. Weights are constant-folded; DCT matrices become plain initialisers."""

    class Graph(torch.nn.Module):
        def __init__(self, m: InteRACT):
            super().__init__()
            self.m = m

        def forward(self, human_history, robot_history, candidates):
            out = self.m(human_history, robot_history, candidates, partner=partner)
            if not self.m.cfg.uses_partner_history:
                # keep every input in the graph, so that all models share one signature
                out = out + 0.0 * robot_history[:, :1, :1, :1].unsqueeze(1)
            return out

    model = model.eval()
    T = C.HISTORY_FRAMES
    example = (
        torch.zeros(1, T, C.N_JOINTS, 3),
        torch.zeros(1, T, C.N_KEYPOINTS, 3),
        torch.zeros(1, 2, C.N_KEYPOINTS, 3),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            Graph(model), example, str(path),
            input_names=[C.INPUT_HUMAN_HISTORY, C.INPUT_ROBOT_HISTORY, C.INPUT_CANDIDATES],
            output_names=[C.OUTPUT_HUMAN_FUTURE],
            dynamic_axes={
                C.INPUT_HUMAN_HISTORY: {0: "batch"},
                C.INPUT_ROBOT_HISTORY: {0: "batch"},
                C.INPUT_CANDIDATES: {0: "batch", 1: "candidates"},
                C.OUTPUT_HUMAN_FUTURE: {0: "batch", 1: "candidates"},
            },
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )


def build_card(name: str, version: int, model: InteRACT, graph_path: Path, info: dict) -> dict:
    inputs, outputs = tensor_specs()
    cfg = model.cfg
    return {
        "schema_version": CARD_SCHEMA_VERSION,
        "name": name,
        "version": version,
        "platform": "onnxruntime_onnx",
        "variant": cfg.variant,
        "conditional": cfg.uses_candidates,
        "description": info.get("description", ""),
        "graph": {
            "file": graph_path.name,
            "sha256": sha256_file(graph_path),
            "bytes": graph_path.stat().st_size,
            "opset": OPSET,
        },
        "inputs": inputs,
        "outputs": outputs,
        "contract": {
            "rate_hz": C.RATE_HZ,
            "history_frames": C.HISTORY_FRAMES,
            "horizon_frames": C.HORIZON_FRAMES,
            "units": C.UNITS,
            "world_frame": C.WORLD_FRAME,
            "quaternion_order": C.QUATERNION_ORDER,
            "human_joints": list(C.HUMAN_JOINTS),
            "robot_keypoints": list(C.ROBOT_KEYPOINTS),
            "robot_keypoint_offsets_m": list(C.ROBOT_KEYPOINT_OFFSETS_M),
            "robot_keypoint_axis": "flange z (approach) axis",
            "partner": info.get("partner", "robot"),
        },
        "config": cfg.to_dict(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "training": info.get("training", {}),
        "calibration": info.get("calibration"),
        "metrics": info.get("metrics", {}),
        "recorded_motion": info.get("recorded_motion", {}),
        "created": info.get("created") or dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "source_commit": info.get("source_commit", source_commit()),
    }


def recorded_motion(graph: Path, name: str, conditional: bool) -> dict:
    """The graph's own error on the recordings of ``interact.real`` (FDE in mm, beside zero and constant
    velocity, per subset), and for a conditional model the gain from the robot's next keypoints."""
    from interact import real

    sets = real.real_sets()
    report = real.evaluate({name: real.onnx_forecaster(graph)}, sets, {name} if conditional else set())
    out = {"sets": {}, "units": "mm", "source": "interact.real (report sets; none used in training or selection)"}
    for set_name, entry in report.items():
        rows = {}
        for method, subs in entry["methods"].items():
            rows[method] = {sub: {"fde_mm": round(v["fde_mm"]["mean"], 1), "fde_mm_se": round(v["fde_mm"]["se"], 1),
                                  "vs_zero_velocity_mm": round(v["vs_zero_velocity_mm"]["mean"], 1),
                                  "vs_zero_velocity_mm_se": round(v["vs_zero_velocity_mm"]["se"], 1)}
                            for sub, v in subs.items()}
        out["sets"][set_name] = {"windows": entry["subsets"], "methods": rows,
                                 "conditioning_gain_mm": {k: {"mean": round(g["mean"], 1), "se": round(g["se"], 1)}
                                                          for k, g in entry["conditioning_gain_mm"].items()}}
    return out


def export(checkpoint: Path, store: Path, name: str, version: int, description: str = "",
           extra: dict | None = None) -> Path:
    """Export a checkpoint into ``store/name/version/``; returns the version folder.

    ``extra`` adds to (or overrides) the checkpoint's facts for the card, e.g. evaluation metrics.
    """
    model, info = load_checkpoint(checkpoint)
    folder = Path(store) / name / str(version)
    graph = folder / "model.onnx"
    export_onnx(model, graph, partner=info.get("partner", "robot"))
    info = {**info, **(extra or {})}
    if description:
        info["description"] = description
    info["recorded_motion"] = recorded_motion(graph, name, model.cfg.uses_candidates)
    card = build_card(name, version, model, graph, info)
    (folder / "model.json").write_text(json.dumps(card, indent=2) + "\n")
    return folder
