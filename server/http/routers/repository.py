"""The model repository extension (Triton's): index, load, unload. See ``server.reload`` for what they do.

``POST /v2/repository/index`` lists every version on disk or known, with Triton's states (READY,
LOADING, UNAVAILABLE) and a reason; ``{"ready": true}`` keeps the ready ones. ``POST
/v2/repository/models/{name}/load`` (re)loads a model's versions and answers once they serve (or
400 with what failed: the rest serve); ``.../unload`` stops serving them. Load and unload need
``INTERACT_MODEL_CONTROL=explicit`` or ``poll`` (403 otherwise) and, when authentication is on, a
token like every other protected route.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.errors import InvalidInput
from server.http.errors import ERROR_RESPONSES
from server.http.schemas import ErrorBody, RepositoryIndexEntry, RepositoryLoadError, RepositoryLoadResponse
from server.http.wire import json_response, parse_json, read_body
from server.reload import ModelReloader

router = APIRouter(tags=["model-repository"])

MAX_ADMIN_BODY = 64 * 1024
CONTROL_RESPONSES = {
    **ERROR_RESPONSES,
    400: {"model": RepositoryLoadError, "description": "Some versions failed to load (the others serve), or a bad body"},
    403: {"model": ErrorBody, "description": "Model control is off (INTERACT_MODEL_CONTROL=none)"},
}


def _reloader(request: Request) -> ModelReloader:
    reloader = getattr(request.app.state, "reloader", None)
    if reloader is None:
        reloader = request.app.state.reloader = ModelReloader(request.app.state.service)
    return reloader


async def _options(request: Request, allowed: tuple[str, ...]) -> dict[str, Any]:
    """The optional JSON body: an object with only ``allowed`` keys (or nothing at all)."""
    body = await read_body(request, MAX_ADMIN_BODY)
    if not body.strip():
        return {}
    document = parse_json(body)
    if not isinstance(document, dict):
        raise InvalidInput("body", "must be a JSON object")
    for key in document:
        if key not in allowed:
            raise InvalidInput(str(key), f"unknown field; allowed: {', '.join(allowed)}")
    return document


@router.post(
    "/v2/repository/index",
    summary="Every model version on disk or loaded, with its state",
    response_model=list[RepositoryIndexEntry],
    responses=ERROR_RESPONSES,
)
async def index(request: Request) -> Response:
    options = await _options(request, ("ready",))
    ready = options.get("ready", False)
    if not isinstance(ready, bool):
        raise InvalidInput("ready", "must be true or false")
    return json_response(_reloader(request).index(ready_only=ready))


@router.post(
    "/v2/repository/models/{name}/load",
    summary="Load or reload a model's versions (swapped in once warm)",
    response_model=RepositoryLoadResponse,
    responses=CONTROL_RESPONSES,
)
async def load(name: str, request: Request) -> Response:
    await _options(request, ("parameters",))
    versions = await _reloader(request).load(name)
    return json_response({"name": name, "versions": versions})


@router.post(
    "/v2/repository/models/{name}/unload",
    summary="Stop serving a model (running requests finish)",
    response_model=RepositoryLoadResponse,
    responses=CONTROL_RESPONSES,
)
async def unload(name: str, request: Request) -> Response:
    await _options(request, ("parameters",))
    versions = await _reloader(request).unload(name)
    return json_response({"name": name, "versions": versions})
