"""Request statistics: a sliding window (``/v1/stats``) and Triton-style totals (``/v2/.../stats``)."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.errors import ModelNotFound
from server.http.errors import ERROR_RESPONSES
from server.http.wire import json_response
from server.model_store import parse_version

router = APIRouter(tags=["operations"])


@router.get("/v1/stats", summary="Latency percentiles and request rates over a sliding window")
async def window_stats(request: Request) -> Response:
    service = request.app.state.service
    document = service.stats.window()
    document["server"] = {
        "ready": service.ready,
        "uptime_s": round(time.time() - service.started_at, 3),
        "queue_depth": service.executor.queue_depth,
        "in_flight": service.executor.in_flight,
    }
    return json_response(document)


def _versions(service, name: str | None, version: str | None) -> list[tuple[str, str]]:
    if name is None:
        return [(e.name, str(e.version)) for e in service.store.versions()]
    entries = service.store.versions(name)
    if not entries:
        raise ModelNotFound(f"unknown model {name!r}")
    if version is not None:
        number = parse_version(version)
        entries = [e for e in entries if e.version == number]
        if not entries:
            raise ModelNotFound(f"model {name!r} has no version {number}")
    return [(e.name, str(e.version)) for e in entries]


@router.get("/v2/models/stats", summary="Statistics of every model (Triton statistics extension)")
async def all_model_stats(request: Request) -> Response:
    service = request.app.state.service
    return json_response(service.stats.model_stats(_versions(service, None, None)))


@router.get("/v2/models/{name}/stats", summary="Statistics of one model's versions", responses=ERROR_RESPONSES)
async def model_stats(name: str, request: Request) -> Response:
    service = request.app.state.service
    return json_response(service.stats.model_stats(_versions(service, name, None)))


@router.get(
    "/v2/models/{name}/versions/{version}/stats", summary="Statistics of one model version", responses=ERROR_RESPONSES
)
async def model_version_stats(name: str, version: str, request: Request) -> Response:
    service = request.app.state.service
    return json_response(service.stats.model_stats(_versions(service, name, version)))
