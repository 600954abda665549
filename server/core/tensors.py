"""The checks on raw KServe v2 tensors (HTTP JSON, HTTP binary and gRPC infer decode into arrays first)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from server import validation as v
from server.config import Settings
from server.errors import InvalidInput
from server.model_card import ModelCard


def check_tensors(
    card: ModelCard, tensors: Mapping[str, np.ndarray], outputs: Sequence[str] | None, settings: Settings
) -> dict[str, np.ndarray]:
    """KServe inputs checked against the card: every declared input, types, shapes, batch, K, values;
    and the requested output names, if any."""
    declared = {spec.name: spec for spec in card.inputs}
    known_outputs = [spec.name for spec in card.outputs]
    for i, name in enumerate(outputs or ()):
        if name not in known_outputs:
            raise InvalidInput(
                f"outputs[{i}].name", f"unknown output {name!r}; the model has {', '.join(known_outputs)}"
            )
    for name in tensors:
        if name not in declared:
            raise InvalidInput(f"inputs.{name}", f"unknown input; model {card.name!r} takes {', '.join(declared)}")
    batch = None
    feeds = {}
    for spec in card.inputs:
        field = f"inputs.{spec.name}"
        if spec.name not in tensors:
            raise InvalidInput(field, f"is required (shape {list(spec.shape)}, {spec.datatype})")
        tensor = np.asarray(tensors[spec.name])
        if tensor.dtype != spec.dtype:
            raise InvalidInput(f"{field}.datatype", f"is {tensor.dtype}, the model takes {spec.datatype}")
        shape = tuple(tensor.shape)
        if len(shape) != len(spec.shape) or any(d != -1 and d != n for d, n in zip(spec.shape, shape)):
            raise InvalidInput(f"{field}.shape", f"is {list(shape)}, the model takes {list(spec.shape)}")
        if batch is None:
            batch = shape[0]
        elif shape[0] != batch:
            raise InvalidInput(f"{field}.shape", f"has batch {shape[0]}, other inputs have {batch}")
        if spec.name == "candidates" and not 1 <= shape[1] <= settings.max_candidates:
            raise InvalidInput(
                f"{field}.shape", f"has {shape[1]} candidates; 1 to {settings.max_candidates} allowed"
            )
        feeds[spec.name] = v.array(tensor, shape, field, bound=settings.max_coordinate_m)
    if not 1 <= batch <= settings.max_batch:
        raise InvalidInput("inputs", f"batch of {batch}; 1 to {settings.max_batch} allowed")
    return feeds
