"""``GET /v1/models[/{name}]``: what the server can serve, with the model cards."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.errors import ModelNotFound
from server.http.errors import ERROR_RESPONSES
from server.http.wire import json_response

router = APIRouter(tags=["models"])


def _listing(service, name: str | None = None) -> list[dict[str, Any]]:
    """Model listings for ``/v1/models``: versions, states and public cards."""
    names = [name] if name is not None else service.store.names()
    out = []
    for model_name in names:
        entries = service.store.versions(model_name)
        if not entries:
            raise ModelNotFound(f"unknown model {model_name!r}; known: {', '.join(service.store.names()) or 'none'}")
        ready = [e.version for e in entries if e.ready]
        out.append(
            {
                "name": model_name,
                "latest": ready[-1] if ready else None,
                "default": model_name == service.settings.default_model,
                "versions": [
                    {
                        "version": e.version,
                        "state": e.state.value,
                        "reason": e.reason,
                        "card": e.card.public() if e.card is not None else None,
                    }
                    for e in entries
                ],
            }
        )
    return out


@router.get("/v1/models", summary="Every model, its versions, their load states and cards")
async def list_models(request: Request) -> Response:
    service = request.app.state.service
    return json_response({"default_model": service.settings.default_model, "models": _listing(service)})


@router.get("/v1/models/{name}", summary="One model: versions, load states and cards", responses=ERROR_RESPONSES)
async def get_model(name: str, request: Request) -> Response:
    return json_response(_listing(request.app.state.service, name)[0])
