"""``GET /v1/models[/{name}]``: what the server can serve, with the model cards."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.http.errors import ERROR_RESPONSES
from server.http.wire import json_response

router = APIRouter(tags=["models"])


@router.get("/v1/models", summary="Every model, its versions, their load states and cards")
async def list_models(request: Request) -> Response:
    service = request.app.state.service
    return json_response({"default_model": service.settings.default_model, "models": service.describe()})


@router.get("/v1/models/{name}", summary="One model: versions, load states and cards", responses=ERROR_RESPONSES)
async def get_model(name: str, request: Request) -> Response:
    return json_response(request.app.state.service.describe(name)[0])
