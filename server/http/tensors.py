"""KServe v2 tensors over HTTP: JSON data and the binary tensor data extension.

A request is a JSON header, optionally followed by raw little-endian tensor bytes; the header length
is in ``Inference-Header-Content-Length`` and each binary input says its size in
``parameters.binary_data_size``. Responses mirror that: outputs asked for with
``parameters.binary_data`` (or all, with the request parameter ``binary_data_output``) follow the
header as bytes. ``tritonclient.http`` uses binary data by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from server.errors import InvalidInput, MalformedBody
from server.http.wire import OCTET_STREAM, dumps, parse_json
from server.model_card import DATATYPES
from server.model_store import ModelVersion
from server.validation import describe, obj, tensor_size

HEADER_LENGTH = "Inference-Header-Content-Length"
INPUT_FIELDS = ("name", "shape", "datatype", "parameters", "data")
REQUEST_FIELDS = ("id", "parameters", "inputs", "outputs")


@dataclass
class InferCall:
    """A decoded inference request."""

    request_id: str | None
    tensors: dict[str, np.ndarray]
    outputs: list[tuple[str, bool]] | None  # (name, binary) as asked, or None for all

    @property
    def output_names(self) -> list[str] | None:
        return None if self.outputs is None else [name for name, _ in self.outputs]

    binary_output: bool  # the default for outputs not asked for by name
    timeout_s: float | None


def decode_request(body: bytes, header_length: str | None) -> InferCall:
    """The tensors and output choices of an infer body; MalformedBody / InvalidInput naming the field."""
    binary = b""
    if header_length is not None:
        try:
            size = int(header_length)
        except ValueError:
            raise MalformedBody(HEADER_LENGTH, "is not a number") from None
        if not 0 < size <= len(body):
            raise MalformedBody(HEADER_LENGTH, f"is {size}, the body has {len(body)} bytes")
        body, binary = body[:size], body[size:]
    document = parse_json(body)
    obj(document, "", allowed=REQUEST_FIELDS, required=("inputs",))
    request_id = document.get("id")
    if request_id is not None and not isinstance(request_id, str):
        raise InvalidInput("id", f"must be a string, got {describe(request_id)}")
    parameters = _parameters(document.get("parameters"), "parameters")

    inputs = document["inputs"]
    if not isinstance(inputs, list) or not inputs:
        raise InvalidInput("inputs", "must be a non-empty list of tensors")
    tensors: dict[str, np.ndarray] = {}
    offset = 0
    for i, entry in enumerate(inputs):
        field = f"inputs[{i}]"
        obj(entry, field, allowed=INPUT_FIELDS, required=("name", "shape", "datatype"))
        name = entry["name"]
        if not isinstance(name, str):
            raise InvalidInput(f"{field}.name", "must be a string")
        field = f"inputs.{name}"
        if name in tensors:
            raise InvalidInput(field, "is given twice")
        shape = entry["shape"]
        if not isinstance(shape, list) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
        ):
            raise InvalidInput(f"{field}.shape", f"must be a list of non-negative integers, got {shape!r}")
        datatype = entry["datatype"]
        if not isinstance(datatype, str) or datatype not in DATATYPES:
            raise InvalidInput(f"{field}.datatype", f"{datatype!r} is not supported; use one of {', '.join(DATATYPES)}")
        dtype = np.dtype(DATATYPES[datatype][0])
        count = tensor_size(shape, f"{field}.shape")
        tensor_parameters = _parameters(entry.get("parameters"), f"{field}.parameters")
        binary_size = tensor_parameters.get("binary_data_size")
        if binary_size is not None:
            if "data" in entry:
                raise InvalidInput(field, "has both data and binary_data_size")
            if not isinstance(binary_size, int) or binary_size != count * dtype.itemsize:
                raise InvalidInput(
                    f"{field}.parameters.binary_data_size",
                    f"is {binary_size!r}; shape {shape} of {datatype} needs {count * dtype.itemsize} bytes",
                )
            if offset + binary_size > len(binary):
                raise MalformedBody(field, f"binary data ends after {len(binary) - offset} of {binary_size} bytes")
            array = np.frombuffer(binary, dtype=dtype.newbyteorder("<"), count=count, offset=offset).astype(dtype)
            offset += binary_size
        else:
            if entry.get("data") is None:
                raise InvalidInput(f"{field}.data", "is required (or binary data with parameters.binary_data_size)")
            array = _json_data(entry["data"], count, dtype, f"{field}.data", shape)
        tensors[name] = array.reshape(shape)
    if offset != len(binary):
        raise MalformedBody("body", f"{len(binary) - offset} bytes of binary data follow the inputs unused")

    outputs = None
    if document.get("outputs") is not None:
        if not isinstance(document["outputs"], list):
            raise InvalidInput("outputs", "must be a list")
        outputs = []
        for i, entry in enumerate(document["outputs"]):
            obj(entry, f"outputs[{i}]", allowed=("name", "parameters"), required=("name",))
            if not isinstance(entry["name"], str):
                raise InvalidInput(f"outputs[{i}].name", "must be a string")
            options = _parameters(entry.get("parameters"), f"outputs[{i}].parameters")
            outputs.append((entry["name"], bool(options.get("binary_data", False))))

    timeout = parameters.get("timeout")
    timeout_s = None
    if timeout is not None:
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or timeout <= 0:
            raise InvalidInput("parameters.timeout", f"must be a positive number of microseconds, got {timeout!r}")
        timeout_s = timeout / 1e6
    return InferCall(
        request_id=request_id,
        tensors=tensors,
        outputs=outputs,
        binary_output=bool(parameters.get("binary_data_output", False)),
        timeout_s=timeout_s,
    )


def _parameters(value: Any, field: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InvalidInput(field, f"must be an object, got {describe(value)}")
    return value


def _json_data(data: Any, count: int, dtype: np.dtype, field: str, shape: list[int]) -> np.ndarray:
    """Flat or nested row-major JSON values as a flat array of ``count`` numbers."""
    try:
        array = np.asarray(data)
    except (ValueError, TypeError):
        raise InvalidInput(field, f"must be {count} numbers (shape {shape}), flat or nested row-major") from None
    if array.dtype.kind not in "fiu":
        raise InvalidInput(field, f"must hold only numbers (shape {shape}, {count} values)")
    if array.size != count:
        raise InvalidInput(field, f"holds {array.size} values; shape {shape} needs {count}")
    return array.reshape(-1).astype(dtype)


def encode_response(
    model: ModelVersion,
    outputs: Mapping[str, np.ndarray],
    call: InferCall,
    parameters: Mapping[str, Any] | None = None,
) -> tuple[bytes, dict[str, str], str]:
    """(body, headers, media type) of an infer response."""
    specs = {spec.name: spec for spec in model.card.outputs}
    chosen = call.outputs if call.outputs is not None else [(name, call.binary_output) for name in specs]
    header: dict[str, Any] = {"model_name": model.name, "model_version": str(model.version)}
    if call.request_id is not None:
        header["id"] = call.request_id
    if parameters:
        header["parameters"] = dict(parameters)
    tensors, chunks = [], []
    for name, binary in chosen:
        array = np.ascontiguousarray(outputs[name])
        entry: dict[str, Any] = {"name": name, "datatype": specs[name].datatype, "shape": list(array.shape)}
        if binary:
            raw = array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
            entry["parameters"] = {"binary_data_size": len(raw)}
            chunks.append(raw)
        else:
            entry["data"] = array.reshape(-1)
        tensors.append(entry)
    header["outputs"] = tensors
    encoded = dumps(header)
    if not chunks:
        return encoded, {}, "application/json"
    return encoded + b"".join(chunks), {HEADER_LENGTH: str(len(encoded))}, OCTET_STREAM
