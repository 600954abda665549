"""``POST /v1/forecast``: the domain API a planner calls in its loop."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.http import codec
from server.http.errors import ERROR_RESPONSES
from server.http.schemas import EXAMPLE_FORECAST_REQUEST, ForecastResponse
from server.http.wire import OCTET_STREAM, accepts_octet_stream, json_response, parse_json, read_body

router = APIRouter(tags=["forecast"])

# The 200 answer's second media type, asked for with ``Accept: application/octet-stream``.
COMPACT_ANSWER = {
    "description": "The forecasts. JSON by default; with `Accept: application/octet-stream`, the compact answer.",
    "content": {
        OCTET_STREAM: {
            "schema": {
                "type": "string",
                "format": "binary",
                "description": (
                    "An n-byte JSON header, n in the `Inference-Header-Content-Length` header, then every "
                    "candidate's forecast as raw little-endian float32 bytes, [K, H, J, 3] in request order. "
                    "The header is the JSON answer without the forecasts' `human_future`, plus "
                    '`"human_future": {"shape": [K, H, J, 3], "datatype": "FP32"}`. Errors stay JSON.'
                ),
            },
        }
    },
}


async def forecast(request: Request) -> Response:
    """One scene (the person's and the robot's last second) and K candidate robot goals in; K
    forecasts out, in request order, each with its minimum clearance, plus the ids ranked safest first.

    The body is decoded by orjson into the core's query (no per-value Python models) and checked by
    the core into numpy; errors are 4xx with the offending field's path. ``Accept:
    application/octet-stream`` asks for the compact answer (``codec.compact_response``); errors stay JSON.
    """
    received = time.monotonic()
    service = request.app.state.service
    model = None
    try:
        document = parse_json(await read_body(request, service.settings.max_body_bytes))
        model = service.resolve(*codec.model_of(document))
        query = codec.query_of(document)
    except Exception as error:
        service.record_failure(error, "http", received, model)
        raise
    result = await service.forecast(query, protocol="http", received=received, model=model)
    if accepts_octet_stream(request.headers.get("accept")):
        return codec.compact_response(result)
    return json_response(codec.result_document(result))


# POST is answered by ``server.http.fast_path`` before the router; this FastAPI route documents the
# endpoint in /docs and the OpenAPI schema and answers other methods (405).
router.add_api_route(
    "/v1/forecast",
    forecast,
    methods=["POST"],
    summary="Forecast the person's next second for each candidate robot action",
    response_model=ForecastResponse,
    responses={200: COMPACT_ANSWER, **ERROR_RESPONSES},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {
                    "schema": {"$ref": "#/components/schemas/ForecastRequest"},
                    "example": EXAMPLE_FORECAST_REQUEST,
                }
            },
        }
    },
)
