"""`inference.GRPCInferenceService` (KServe v2 / Open Inference Protocol) on the shared runtime.

Standard clients (``tritonclient.grpc``, KServe tooling, probes) get health, metadata and raw-tensor
inference. Tensors arrive as ``raw_input_contents`` (what tritonclient sends by default: flattened
row-major little-endian bytes, one entry per input) or as typed ``contents``; outputs always go back
as ``raw_output_contents``. The checks on the tensors are the HTTP infer route's
(``server.core.tensors``).
"""

from __future__ import annotations

import time

import grpc
import numpy as np

from server.core import Forecaster
from server.errors import DeadlineExceeded, InvalidInput, ModelNotFound, NotReady
from server.grpc_api.forecast_service import PROTOCOL
from forecast_proto.inference import grpc_predict_v2_pb2 as pb
from forecast_proto.inference import grpc_predict_v2_pb2_grpc as pb_grpc
from server.grpc_api.status import abort, handle_errors
from server.model_card import DATATYPES
from server.validation import tensor_size
from server.version import SERVER_NAME, server_version


# The typed `contents` field that carries each datatype.
CONTENTS_FIELD = {"FP32": "fp32_contents", "FP64": "fp64_contents", "INT32": "int_contents", "INT64": "int64_contents"}



def decode_inputs(request: pb.ModelInferRequest) -> dict[str, np.ndarray]:
    """The request's tensors as arrays of their declared shapes and datatypes."""
    raw = request.raw_input_contents
    if raw and len(raw) != len(request.inputs):
        raise InvalidInput("raw_input_contents", f"has {len(raw)} entries for {len(request.inputs)} inputs")
    if not request.inputs:
        raise InvalidInput("inputs", "must name at least one tensor")
    tensors: dict[str, np.ndarray] = {}
    for i, tensor in enumerate(request.inputs):
        field = f"inputs.{tensor.name}" if tensor.name else f"inputs[{i}]"
        if not tensor.name:
            raise InvalidInput(f"{field}.name", "is required")
        if tensor.name in tensors:
            raise InvalidInput(field, "is given twice")
        if tensor.datatype not in DATATYPES:
            raise InvalidInput(
                f"{field}.datatype", f"{tensor.datatype!r} is not supported; use one of {', '.join(DATATYPES)}"
            )
        shape = tuple(tensor.shape)
        count = tensor_size(shape, f"{field}.shape")
        dtype = np.dtype(DATATYPES[tensor.datatype][0]).newbyteorder("<")
        if raw:
            if tensor.HasField("contents"):
                raise InvalidInput(f"{field}.contents", "must be empty when raw_input_contents is used")
            if len(raw[i]) != count * dtype.itemsize:
                raise InvalidInput(
                    field, f"raw contents hold {len(raw[i])} bytes; shape {list(shape)} of {tensor.datatype} needs "
                    f"{count * dtype.itemsize}"
                )
            array = np.frombuffer(raw[i], dtype=dtype)
        else:
            values = getattr(tensor.contents, CONTENTS_FIELD[tensor.datatype])
            if len(values) != count:
                raise InvalidInput(
                    f"{field}.contents", f"holds {len(values)} values; shape {list(shape)} needs {count}"
                )
            array = np.asarray(values, dtype=dtype)
        tensors[tensor.name] = array.reshape(shape)
    return tensors


class InferenceServicer(pb_grpc.GRPCInferenceServiceServicer):
    def __init__(self, service: Forecaster):
        self.service = service

    async def ServerLive(self, request, context) -> pb.ServerLiveResponse:
        return pb.ServerLiveResponse(live=self.service.live)

    async def ServerReady(self, request, context) -> pb.ServerReadyResponse:
        return pb.ServerReadyResponse(ready=self.service.ready)

    @handle_errors
    async def ModelReady(self, request: pb.ModelReadyRequest, context) -> pb.ModelReadyResponse:
        if request.name and not self.service.store.versions(request.name):
            raise ModelNotFound(f"unknown model {request.name!r}; known: {', '.join(self.service.store.names())}")
        try:
            self.service.resolve(request.name or None, request.version or None)
        except (ModelNotFound, NotReady):
            return pb.ModelReadyResponse(ready=False)
        return pb.ModelReadyResponse(ready=True)

    async def ServerMetadata(self, request, context) -> pb.ServerMetadataResponse:
        return pb.ServerMetadataResponse(name=SERVER_NAME, version=server_version(), extensions=[])

    @handle_errors
    async def ModelMetadata(self, request: pb.ModelMetadataRequest, context) -> pb.ModelMetadataResponse:
        entry = self.service.resolve(request.name or None, request.version or None)
        card = entry.card
        ready = [str(e.version) for e in self.service.store.versions(entry.name) if e.ready]

        def tensors(specs):
            return [
                pb.ModelMetadataResponse.TensorMetadata(name=s.name, datatype=s.datatype, shape=s.shape) for s in specs
            ]

        return pb.ModelMetadataResponse(
            name=entry.name,
            versions=ready,
            platform=card.platform,
            inputs=tensors(card.inputs),
            outputs=tensors(card.outputs),
        )

    async def ModelInfer(self, request: pb.ModelInferRequest, context: grpc.aio.ServicerContext):
        received = time.monotonic()
        try:
            tensors = decode_inputs(request)
            remaining = context.time_remaining()
            if remaining is not None and remaining <= 0:
                raise DeadlineExceeded("the call's deadline had passed when it arrived")
            model = self.service.resolve(request.model_name or None, request.model_version or None)
            specs = {spec.name: spec for spec in model.card.outputs}
            names = [o.name for o in request.outputs] or list(specs)
            for name in names:
                if name not in specs:
                    raise InvalidInput(f"outputs.{name}", f"unknown output; the model gives {', '.join(specs)}")
        except Exception as error:  # counted like any failed request, then answered by its status
            self.service.record_failure(error, PROTOCOL, received)
            await abort(context, error)
        try:
            model, outputs, _ = await self.service.infer(
                request.model_name or None,
                request.model_version or None,
                tensors,
                protocol=PROTOCOL,
                deadline_s=remaining,
                received=received,
            )
        except Exception as error:  # recorded by the service
            await abort(context, error, "ModelInfer")
        response = pb.ModelInferResponse(model_name=model.name, model_version=str(model.version), id=request.id)
        for name in names:
            array = np.ascontiguousarray(outputs[name], dtype=specs[name].dtype.newbyteorder("<"))
            response.outputs.add(name=name, datatype=specs[name].datatype, shape=array.shape)
            response.raw_output_contents.append(array.tobytes())
        return response
