"""Bytes in, bytes out: bounded body reading, JSON decoding straight to Python/numpy, error bodies.

The hot path skips pydantic: bodies are read once (with a size limit checked before reading),
decoded by orjson, and validated into numpy by ``server.validation``; answers are encoded by orjson,
which writes numpy arrays without creating a Python float per value.
"""

from __future__ import annotations

import json
import logging
import math
import zlib
from typing import Any, Mapping

import orjson
from fastapi import Request
from fastapi.responses import Response
from starlette.requests import ClientDisconnect

from server.errors import MalformedBody, PayloadTooLarge, ServiceError, UnsupportedEncoding

log = logging.getLogger("server.http")

JSON = "application/json"
_DUMPS_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


# --- reading -------------------------------------------------------------------------------------------


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with PayloadTooLarge past ``limit`` bytes (before reading, if it can)."""
    try:
        body = await _read_limited(request, limit)
    except ClientDisconnect:
        raise MalformedBody("body", "the client disconnected before sending the whole body") from None
    encoding = request.headers.get("content-encoding", "identity").strip().lower()
    if encoding in ("", "identity"):
        return body
    if encoding in ("gzip", "deflate"):
        return _decompress(body, encoding, limit)
    raise UnsupportedEncoding(f"Content-Encoding {encoding!r} is not supported (gzip, deflate, identity)")


async def _read_limited(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            size = int(declared)
        except ValueError:
            raise MalformedBody("body", "Content-Length is not a number") from None
        if size > limit:
            raise PayloadTooLarge(limit, size)
        body = await request.body()
    else:
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise PayloadTooLarge(limit)
            chunks.append(chunk)
        body = b"".join(chunks)
    return body


def _decompress(body: bytes, encoding: str, limit: int) -> bytes:
    # gzip: header + deflate; "deflate" in HTTP means the zlib format.
    inflater = zlib.decompressobj(wbits=31 if encoding == "gzip" else 15)
    try:
        out = inflater.decompress(body, limit + 1)
    except zlib.error as error:
        raise MalformedBody("body", f"cannot decompress the {encoding} body: {error}") from None
    if len(out) > limit or inflater.unconsumed_tail:
        raise PayloadTooLarge(limit)
    return out


def parse_json(body: bytes, field: str = "body") -> Any:
    """A JSON document. NaN and Infinity (not JSON, but emitted by common encoders) are decoded so the
    validators can name the field that holds them; anything else unparseable is MalformedBody."""
    if not body:
        raise MalformedBody(field, "is empty; expected a JSON object")
    try:
        return orjson.loads(body)
    except orjson.JSONDecodeError as error:
        try:
            return json.loads(body)
        except (ValueError, UnicodeDecodeError):
            raise MalformedBody(field, f"is not valid JSON: {error}") from None


# --- writing -------------------------------------------------------------------------------------------


def dumps(document: Any) -> bytes:
    return orjson.dumps(document, option=_DUMPS_OPTIONS)


def json_response(document: Any, status_code: int = 200, headers: Mapping[str, str] | None = None) -> Response:
    return Response(content=dumps(document), status_code=status_code, headers=headers, media_type=JSON)


# --- errors --------------------------------------------------------------------------------------------

def error_response(error: BaseException) -> Response:
    """The JSON error body every route uses: KServe's ``error`` string, the code and the error's details.

    ``{"error": "candidates[1].keypoints: expected 2 keypoints, got 3", "code": "invalid_input",
    "field": "candidates[1].keypoints", "reason": "expected 2 keypoints, got 3"}``
    """
    if not isinstance(error, ServiceError):
        log.error("unexpected error", exc_info=error)
        return json_response({"error": "internal server error", "code": "internal"}, status_code=500)
    headers = {}
    if error.http_status == 503:  # queue full or not ready: when to come back
        headers["Retry-After"] = str(max(1, math.ceil(getattr(error, "retry_after_s", 1.0))))
    body = {"error": error.message, "code": error.code, **error.details()}
    return json_response(body, status_code=error.http_status, headers=headers)
