"""The FastAPI application: routers, error handlers, and an OpenAPI document with the request schemas.

``create_app(service)`` builds the app around an existing ``Forecaster``; it does not own the
service's lifecycle (``server.main`` starts and stops it, so HTTP and gRPC share one).

Pure ASGI middlewares wrap the routes, outermost first: ``RequestMiddleware`` (request id, request
log line, trace span), ``AuthMiddleware`` when tokens are configured (401 before anything is read),
``AdmissionMiddleware`` (503 before the body is read when the executor is full), and innermost
``InferenceFastPath``, which answers ``POST /v1/forecast`` and the KServe infer calls itself (the hot
path skips the router).
"""

from __future__ import annotations

import inspect

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic.json_schema import models_json_schema

from server.admission import is_inference_path
from server.auth import OpenPaths, TokenSet
from server.core import Forecaster
from server.http import errors
from server.http.middleware import RequestMiddleware
from server.http.middleware_admission import AdmissionMiddleware
from server.http.fast_path import InferenceFastPath
from server.http.middleware_auth import AuthMiddleware
from server.http.routers import forecast, kserve, metrics, models, repository, robots, stats
from server.http.schemas import (
    COMMON_RESPONSES,
    INFERENCE_RESPONSES,
    REQUEST_SCHEMAS,
    RESPONSE_MODELS,
    RESPONSE_OVERRIDES,
    ErrorBody,
)
from server.ui import include_ui

TITLE = "InteRACT forecasting service"
NO_FRAMEWORK_TELEMETRY = {"tracing": False, "metrics": False, "logs": False, "operation_spans": False}
DESCRIPTION = """\
Forecasts a person's upper-body motion one second ahead (9 joints, 15 frames at 15 Hz), conditioned
on each candidate action of the robot beside them, for a planner to call in its loop.

* `POST /v1/forecast`: the domain API (histories and candidates in, forecasts, clearances and a
  safety ranking out).
* `/v2/...`: the KServe v2 / Open Inference Protocol (health, metadata, tensor inference), so standard
  clients such as `tritonclient.http` and probes work.
* `/v1/stats`, `/v2/models/{name}/stats`, `/metrics`: operations.

All coordinates are world frame, z-up, metres; quaternions are xyzw. Errors are JSON with `error`,
`code` and, for a bad field, its `field` path and the `reason`.
"""


def create_app(
    service: Forecaster | None,
    *,
    tokens: TokenSet | None = None,
    tracer=None,
    reloader=None,
) -> FastAPI:
    """The app; ``tokens`` (default: from the service's settings), ``tracer`` (``server.tracing``) and
    ``reloader`` (``server.reload``, default: made on first use) are shared with the gRPC side, as is
    the service's count of requests in progress (``service.admission``)."""
    # FastAPI's own OpenTelemetry spans and metrics stay off: ``server.tracing`` and ``server.metrics``
    # cover every request, the framework's would double them once a global provider is set, and
    # looking for one costs every request a few environment lookups.
    app = FastAPI(title=TITLE, description=DESCRIPTION, version="1", **_without_framework_telemetry())
    app.state.service = service
    app.state.reloader = reloader
    errors.install(app)
    settings = service.settings if service is not None else None
    if service is not None:
        app.add_middleware(InferenceFastPath)  # innermost: every middleware below wraps it
        app.add_middleware(AdmissionMiddleware, service=service, admission=service.admission)
    if tokens is None and settings is not None:
        tokens = TokenSet.from_settings(settings)
    if tokens is not None and tokens.enabled:
        app.add_middleware(
            AuthMiddleware,
            tokens=tokens,
            open_paths=OpenPaths.from_setting(settings.auth_open_paths if settings else ""),
            on_refusal=service.metrics.auth_failures.labels("http").inc if service is not None else None,
        )
    app.add_middleware(
        RequestMiddleware, access_log=bool(settings and settings.access_log), tracer=tracer, routes=app.router.routes
    )
    app.include_router(forecast.router)
    app.include_router(models.router)
    app.include_router(robots.router)
    app.include_router(stats.router)  # before kserve: /v2/models/stats is not a model named "stats"
    app.include_router(kserve.router)
    app.include_router(metrics.router)
    app.include_router(repository.router)
    include_ui(app)  # the /ui page and its example episodes

    def openapi() -> dict:
        # The hot-path routes read their bodies raw; their request schemas are added here so /docs
        # still shows them. The answers the routes' decorators leave out are added too (see
        # ``schemas.RESPONSE_OVERRIDES``), so that the document describes every answer sent.
        if app.openapi_schema is None:
            document = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            _, definitions = models_json_schema(
                [(model, "validation") for model in REQUEST_SCHEMAS]
                + [(model, "serialization") for model in RESPONSE_MODELS],
                ref_template="#/components/schemas/{model}",
            )
            document.setdefault("components", {}).setdefault("schemas", {}).update(definitions.get("$defs", {}))
            _document_every_answer(document)
            app.openapi_schema = document
        return app.openapi_schema

    app.openapi = openapi
    return app


def _without_framework_telemetry() -> dict:
    """FastAPI's options that turn its telemetry off, in the FastAPI versions that have it (none before)."""
    if "telemetry" in inspect.signature(FastAPI.__init__).parameters:
        return {"telemetry": NO_FRAMEWORK_TELEMETRY}
    return {}


def _response(model, description: str) -> dict:
    answer = {"description": description, "content": {"application/json": {"schema": {"$ref": f"#/components/schemas/{model.__name__}"}}}}
    if model is ErrorBody:
        answer["headers"] = errors.ERROR_HEADERS
    return answer


def _document_every_answer(document: dict) -> None:
    """Answers the routes give beyond their decorators: readiness 400s, listings, 401, early 503s."""
    for path, operations in document.get("paths", {}).items():
        for method, operation in operations.items():
            responses = operation.setdefault("responses", {})
            for status, (model, description) in RESPONSE_OVERRIDES.get((method, path), {}).items():
                responses[str(status)] = _response(model, description)
            for status, (model, description) in COMMON_RESPONSES.items():
                responses.setdefault(str(status), _response(model, description))
            if is_inference_path(method.upper(), path):
                for status, (model, description) in INFERENCE_RESPONSES.items():
                    responses.setdefault(str(status), _response(model, description))
            if "422" in responses:  # validation errors have the one error body, not FastAPI's list
                responses["422"] = _response(ErrorBody, "A field is wrong: `field` gives its path, `reason` why")
