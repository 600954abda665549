"""Exception handlers: every error leaves as the same JSON body (see ``wire.error_response``)."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.errors import InvalidInput, ServiceError
from server.http.schemas import ErrorBody
from server.http.wire import STATUS_HEADER, error_response, json_response

# every error answer names its outcome as a gRPC status (wire.STATUS_HEADER)
ERROR_HEADERS = {STATUS_HEADER: {"description": "the outcome as the gRPC status the gRPC API gives the same "
                                              "request (INVALID_ARGUMENT, NOT_FOUND, RESOURCE_EXHAUSTED, ...)",
                               "schema": {"type": "string"}}}
ERROR_RESPONSES = {
    400: {"model": ErrorBody, "description": "The body is not JSON (or not the binary KServe layout)", "headers": ERROR_HEADERS},
    404: {"model": ErrorBody, "description": "Unknown model or version", "headers": ERROR_HEADERS},
    413: {"model": ErrorBody, "description": "Body over the size limit", "headers": ERROR_HEADERS},
    422: {"model": ErrorBody, "description": "A field is wrong: `field` gives its path, `reason` why", "headers": ERROR_HEADERS},
    503: {"model": ErrorBody, "description": "Queue full or not ready; see Retry-After", "headers": ERROR_HEADERS},
    504: {"model": ErrorBody, "description": "The request's deadline passed; nothing was computed", "headers": ERROR_HEADERS},
}


async def _domain_error(request: Request, error: Exception):
    return error_response(error)


async def _http_error(request: Request, error: StarletteHTTPException):
    codes = {404: "not_found", 405: "method_not_allowed"}
    return json_response(
        {"error": str(error.detail), "code": codes.get(error.status_code, "http_error")},
        status_code=error.status_code,
        headers=getattr(error, "headers", None),
    )


async def _request_validation_error(request: Request, error: RequestValidationError):
    first = error.errors()[0] if error.errors() else {}
    field = ".".join(str(part) for part in first.get("loc", ()) if part not in ("path", "query", "body"))
    reason = first.get("msg", "invalid")
    return error_response(InvalidInput(field, reason))


async def _unexpected_error(request: Request, error: Exception):
    return error_response(error)


def install(app: FastAPI) -> None:
    app.add_exception_handler(ServiceError, _domain_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _request_validation_error)
    app.add_exception_handler(Exception, _unexpected_error)
