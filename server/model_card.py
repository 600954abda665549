"""The model card (``model.json``): the contract between training and serving, parsed and checked.

A card names the graph's tensors, the joint and keypoint names, the rate and window lengths, the
frame and units, and the sha256 of the graph; ``parse_card`` refuses a card the server cannot serve
with a ``CardError`` that says why.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

SUPPORTED_SCHEMA_VERSIONS = (1,)
SUPPORTED_PLATFORMS = ("onnxruntime_onnx",)

# KServe datatype -> (numpy dtype, ONNX Runtime type string)
DATATYPES = {
    "FP32": (np.float32, "tensor(float)"),
    "FP64": (np.float64, "tensor(double)"),
    "INT64": (np.int64, "tensor(int64)"),
    "INT32": (np.int32, "tensor(int32)"),
}


class CardError(ValueError):
    """A model card or graph is broken; the reason says what, for the log and /v1/models."""


@dataclass(frozen=True)
class TensorSpec:
    """One graph tensor as the card declares it; -1 marks a dynamic axis."""

    name: str
    datatype: str
    shape: tuple[int, ...]
    axes: tuple[str, ...] = ()
    description: str = ""

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(DATATYPES[self.datatype][0])

    def public(self) -> dict[str, Any]:
        """KServe v2 tensor metadata."""
        return {"name": self.name, "datatype": self.datatype, "shape": list(self.shape)}


@dataclass(frozen=True)
class ModelCard:
    """A validated ``model.json``. ``document`` is the card as written, for reporting."""

    name: str
    version: int
    platform: str
    variant: str
    conditional: bool
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    contract: Mapping[str, Any]
    graph_file: str
    graph_sha256: str
    document: Mapping[str, Any]

    @property
    def rate_hz(self) -> float:
        return self.contract["rate_hz"]

    @property
    def history_frames(self) -> int:
        return int(self.contract["history_frames"])

    @property
    def horizon_frames(self) -> int:
        return int(self.contract["horizon_frames"])

    @property
    def human_joints(self) -> list[str]:
        return list(self.contract["human_joints"])

    @property
    def robot_keypoints(self) -> list[str]:
        return list(self.contract["robot_keypoints"])

    @property
    def keypoint_offsets_m(self) -> tuple[float, ...] | None:
        offsets = self.contract.get("robot_keypoint_offsets_m")
        return None if offsets is None else tuple(float(v) for v in offsets)

    def input(self, name: str) -> TensorSpec:
        for spec in self.inputs:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def public(self) -> dict[str, Any]:
        """The card without internals (file names inside the store)."""
        document = dict(self.document)
        graph = dict(document.get("graph", {}))
        graph.pop("file", None)
        document["graph"] = graph
        return document


# --- card validation -------------------------------------------------------------------------------


def _require(document: Mapping[str, Any], key: str, kind, where: str = ""):
    if key not in document:
        raise CardError(f"card is missing {where}{key}")
    value = document[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise CardError(f"card field {where}{key} must be {names}, got {type(value).__name__}")
    return value


def _tensor_specs(document: Mapping[str, Any], key: str) -> tuple[TensorSpec, ...]:
    entries = _require(document, key, list)
    if not entries:
        raise CardError(f"card declares no {key}")
    specs = []
    for i, entry in enumerate(entries):
        where = f"{key}[{i}]."
        if not isinstance(entry, dict):
            raise CardError(f"card field {key}[{i}] must be an object")
        name = _require(entry, "name", str, where)
        datatype = _require(entry, "datatype", str, where)
        if datatype not in DATATYPES:
            raise CardError(f"card field {where}datatype {datatype!r} is not one of {', '.join(DATATYPES)}")
        shape = _require(entry, "shape", list, where)
        if not all(isinstance(n, int) and not isinstance(n, bool) and (n == -1 or n > 0) for n in shape):
            raise CardError(f"card field {where}shape must be positive integers or -1, got {shape}")
        specs.append(
            TensorSpec(
                name=name,
                datatype=datatype,
                shape=tuple(shape),
                axes=tuple(entry.get("axes", ())),
                description=str(entry.get("description", "")),
            )
        )
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise CardError(f"card {key} repeat a name: {names}")
    return tuple(specs)


def parse_card(document: Any, *, folder_name: str, folder_version: int) -> ModelCard:
    """A ModelCard from a parsed ``model.json``, or CardError saying what is wrong."""
    if not isinstance(document, dict):
        raise CardError("card must be a JSON object")
    schema = _require(document, "schema_version", int)
    if schema not in SUPPORTED_SCHEMA_VERSIONS:
        raise CardError(f"card schema_version {schema} is not supported (supported: {SUPPORTED_SCHEMA_VERSIONS})")
    name = _require(document, "name", str)
    if name != folder_name:
        raise CardError(f"card name {name!r} does not match its folder {folder_name!r}")
    version = _require(document, "version", int)
    if version != folder_version:
        raise CardError(f"card version {version} does not match its folder {folder_version}")
    platform = _require(document, "platform", str)
    if platform not in SUPPORTED_PLATFORMS:
        raise CardError(f"card platform {platform!r} is not supported (supported: {SUPPORTED_PLATFORMS})")
    variant = _require(document, "variant", str)
    conditional = _require(document, "conditional", bool)
    graph = _require(document, "graph", dict)
    graph_file = _require(graph, "file", str, "graph.")
    if Path(graph_file).name != graph_file or graph_file in ("", ".", ".."):
        raise CardError(f"card graph.file must be a file name in the version folder, got {graph_file!r}")
    sha256 = _require(graph, "sha256", str, "graph.")
    if not re.fullmatch(r"[0-9a-f]{64}", sha256):
        raise CardError("card graph.sha256 must be 64 lowercase hex digits")
    inputs = _tensor_specs(document, "inputs")
    outputs = _tensor_specs(document, "outputs")
    contract = _require(document, "contract", dict)
    for key, kind in (
        ("rate_hz", (int, float)),
        ("history_frames", int),
        ("horizon_frames", int),
        ("human_joints", list),
        ("robot_keypoints", list),
    ):
        _require(contract, key, kind, "contract.")
    card = ModelCard(
        name=name,
        version=version,
        platform=platform,
        variant=variant,
        conditional=conditional,
        inputs=inputs,
        outputs=outputs,
        contract=contract,
        graph_file=graph_file,
        graph_sha256=sha256,
        document=document,
    )
    _check_forecast_contract(card)
    return card


def _check_forecast_contract(card: ModelCard) -> None:
    """The forecasting API's assumptions about the tensors: names and fixed axes from the contract."""
    history, horizon = card.history_frames, card.horizon_frames
    joints, keypoints = len(card.human_joints), len(card.robot_keypoints)
    expected_inputs = {
        "human_history": (-1, history, joints, 3),
        "robot_history": (-1, history, keypoints, 3),
        "candidates": (-1, -1, keypoints, 3),
    }
    expected_outputs = {"human_future": (-1, -1, horizon, joints, 3)}
    for specs, expected, kind in ((card.inputs, expected_inputs, "input"), (card.outputs, expected_outputs, "output")):
        declared = {s.name: s for s in specs}
        for name, shape in expected.items():
            if name not in declared:
                raise CardError(f"card has no {kind} {name!r}")
            spec = declared[name]
            if spec.datatype != "FP32":
                raise CardError(f"card {kind} {name!r} must be FP32, got {spec.datatype}")
            if spec.shape != shape:
                raise CardError(f"card {kind} {name!r} has shape {list(spec.shape)}, the contract needs {list(shape)}")
        extra = set(declared) - set(expected)
        if extra:
            raise CardError(f"card declares {kind}s the server does not know: {sorted(extra)}")
