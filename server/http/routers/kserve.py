"""KServe v2 / Open Inference Protocol over HTTP: health, metadata, readiness, infer.

Enough of the protocol (and of Triton's extensions: binary tensor data, model config, statistics)
that ``tritonclient.http`` and standard probes work against this server. Health and readiness
answer 200 for true and 400 for false, as the protocol says.
"""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.http.errors import ERROR_RESPONSES
from server.http.schemas import InferResponse, ModelMetadata, ServerMetadata
from server.http.tensors import HEADER_LENGTH, decode_request, encode_response
from server.http.wire import json_response, read_body
from server.version import SERVER_NAME, server_version

router = APIRouter(tags=["kserve-v2"])

EXTENSIONS = ["binary_tensor_data", "model_configuration", "statistics"]
TRITON_TYPES = {"FP32": "TYPE_FP32", "FP64": "TYPE_FP64", "INT32": "TYPE_INT32", "INT64": "TYPE_INT64"}



def _flag(value: bool, name: str = "ready") -> Response:
    """A health answer: the status code is the answer (200 true, 400 false); the body repeats it."""
    return json_response({name: value}, status_code=200 if value else 400)


# --- health and metadata -------------------------------------------------------------------------------


@router.get("/v2/health/live", summary="Server liveness (200 live)")
async def live(request: Request) -> Response:
    return _flag(request.app.state.service.live, "live")


@router.get("/v2/health/ready", summary="Server readiness (200 ready, 400 warming up or shutting down)")
async def ready(request: Request) -> Response:
    return _flag(request.app.state.service.ready)


@router.get("/v2", summary="Server metadata", response_model=ServerMetadata)
async def server_metadata() -> Response:
    return json_response({"name": SERVER_NAME, "version": server_version(), "extensions": EXTENSIONS})


def _model_metadata(service, name: str, version: str | None) -> Response:
    entry = service.resolve(name, version, serving=False, failed_card=True)
    card = entry.card
    versions = [str(e.version) for e in service.store.versions(name) if e.ready]
    return json_response(
        {
            "name": entry.name,
            "versions": versions if version is None else [str(entry.version)],
            "platform": card.platform,
            "inputs": [spec.public() for spec in card.inputs],
            "outputs": [spec.public() for spec in card.outputs],
        }
    )


@router.get("/v2/models/{name}", summary="Model metadata", response_model=ModelMetadata, responses=ERROR_RESPONSES)
async def model_metadata(name: str, request: Request) -> Response:
    return _model_metadata(request.app.state.service, name, None)


@router.get(
    "/v2/models/{name}/versions/{version}",
    summary="Model version metadata",
    response_model=ModelMetadata,
    responses=ERROR_RESPONSES,
)
async def model_version_metadata(name: str, version: str, request: Request) -> Response:
    return _model_metadata(request.app.state.service, name, version)


def _model_ready(service, name: str, version: str | None) -> Response:
    entry = service.store.get(name, version, ready_only=False)  # 404 if unknown
    if version is None:
        ok = any(e.ready for e in service.store.versions(name))
    else:
        ok = entry.ready
    return _flag(ok and not service.draining)


@router.get("/v2/models/{name}/ready", summary="Model readiness (200 / 400)", responses=ERROR_RESPONSES)
async def model_ready(name: str, request: Request) -> Response:
    return _model_ready(request.app.state.service, name, None)


@router.get("/v2/models/{name}/versions/{version}/ready", summary="Model version readiness", responses=ERROR_RESPONSES)
async def model_version_ready(name: str, version: str, request: Request) -> Response:
    return _model_ready(request.app.state.service, name, version)


def _model_config(service, name: str, version: str | None) -> Response:
    entry = service.resolve(name, version, serving=False, failed_card=True)
    card = entry.card

    def dims(spec):
        return {"name": spec.name, "data_type": TRITON_TYPES[spec.datatype], "dims": list(spec.shape)}

    return json_response(
        {
            "name": entry.name,
            "platform": card.platform,
            "backend": "onnxruntime",
            "max_batch_size": 0,
            "input": [dims(spec) for spec in card.inputs],
            "output": [dims(spec) for spec in card.outputs],
            "parameters": {
                "variant": {"string_value": card.variant},
                "conditional": {"string_value": str(card.conditional).lower()},
            },
        }
    )


@router.get("/v2/models/{name}/config", summary="Model configuration (Triton extension)", responses=ERROR_RESPONSES)
async def model_config(name: str, request: Request) -> Response:
    return _model_config(request.app.state.service, name, None)


@router.get(
    "/v2/models/{name}/versions/{version}/config", summary="Model version configuration", responses=ERROR_RESPONSES
)
async def model_version_config(name: str, version: str, request: Request) -> Response:
    return _model_config(request.app.state.service, name, version)


# --- inference -----------------------------------------------------------------------------------------


async def infer_tensors(request: Request, name: str, version: str | None) -> Response:
    """One KServe infer call (also answered by ``server.http.fast_path``, past the router)."""
    received = time.monotonic()
    service = request.app.state.service
    try:
        body = await read_body(request, service.settings.max_body_bytes)
        call = decode_request(body, request.headers.get(HEADER_LENGTH))
    except Exception as error:
        service.record_failure(error, "http", received)
        raise
    model, outputs, timing = await service.infer(
        name,
        version,
        call.tensors,
        protocol="http",
        outputs=call.output_names,
        deadline_s=call.timeout_s,
        received=received,
    )
    parameters = {"queue_ms": round(timing.queue_ms, 3), "compute_ms": round(timing.compute_ms, 3)}
    content, headers, media_type = encode_response(model, outputs, call, parameters)
    return Response(content=content, headers=headers, media_type=media_type)


# The POST calls are answered by ``server.http.fast_path`` before the router; the FastAPI routes below
# document the paths and answer other methods (405).
INFER_DOC = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/InferRequest"}}},
    }
}


@router.post(
    "/v2/models/{name}/infer",
    summary="Run the graph on tensors (latest ready version)",
    response_model=InferResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=INFER_DOC,
)
async def infer(name: str, request: Request) -> Response:
    """KServe v2 inference: JSON tensor data, or binary data after a JSON header whose length is in
    ``Inference-Header-Content-Length``. Inputs are the card's (``human_history``, ``robot_history``,
    ``candidates``), batch-first; ``parameters.timeout`` is a deadline in microseconds."""
    return await infer_tensors(request, name, None)


@router.post(
    "/v2/models/{name}/versions/{version}/infer",
    summary="Run one model version on tensors",
    response_model=InferResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=INFER_DOC,
)
async def infer_version(name: str, version: str, request: Request) -> Response:
    return await infer_tensors(request, name, version)
