"""The inference routes answered straight from the ASGI stack, past FastAPI's router.

``POST /v1/forecast`` and the KServe ``POST /v2/models/{name}[/versions/{version}]/infer`` are the
calls a planner makes in its loop. Starlette's router, FastAPI's route matching and the exception
middlewares cost about as much per call as the handler itself (sampled under load:
``benchmarks/latency_notes.md``), so ``InferenceFastPath`` recognises these paths by their shape and
calls the handlers directly. It sits inside the request, auth and admission middlewares, so ids,
logs, traces, tokens and early refusals are the same as for every route; errors get the body the
exception handlers give. Every other request, and these paths with another method, go to the app.
"""

from __future__ import annotations

from typing import Awaitable, Callable

from fastapi import Request
from fastapi.responses import Response

from server.http.routers import forecast, kserve
from server.http.wire import error_response

Handler = Callable[[Request], Awaitable[Response]]


def handler_for(path: str) -> Handler | None:
    """The handler of an inference path (as Starlette would match it: no empty segments), or None."""
    if path == "/v1/forecast":
        return forecast.forecast
    if not path.startswith("/v2/models/") or not path.endswith("/infer"):
        return None
    parts = path.split("/")  # "", "v2", "models", name, ["versions", version,] "infer"
    if len(parts) == 5 and parts[3]:
        name = parts[3]
        return lambda request: kserve.infer_tensors(request, name, None)
    if len(parts) == 7 and parts[3] and parts[4] == "versions" and parts[5]:
        name, version = parts[3], parts[5]
        return lambda request: kserve.infer_tensors(request, name, version)
    return None


class InferenceFastPath:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        handler = handler_for(scope["path"]) if scope["type"] == "http" and scope["method"] == "POST" else None
        if handler is None:
            await self.app(scope, receive, send)
            return
        try:
            response = await handler(Request(scope, receive))
        except Exception as error:
            response = error_response(error)
        await response(scope, receive, send)
