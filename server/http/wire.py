"""Bytes in, bytes out: bounded body reading, JSON decoding straight to Python/numpy, error bodies.

The hot path skips pydantic: bodies are read once (with a size limit checked before reading),
decoded by orjson, and validated into numpy by ``server.validation``; answers are encoded by orjson,
which writes numpy arrays without creating a Python float per value.
"""

from __future__ import annotations

import json
import logging
import math
import re
import zlib
from typing import Any, Mapping

import numpy as np
import orjson
from fastapi import Request
from fastapi.responses import Response
from starlette.requests import ClientDisconnect

from server.errors import MalformedBody, PayloadTooLarge, ServiceError, UnsupportedEncoding

log = logging.getLogger("server.http")

JSON = "application/json"
OCTET_STREAM = "application/octet-stream"
_DUMPS_OPTIONS = orjson.OPT_SERIALIZE_NUMPY

# The deepest nesting of arrays and objects a body may have. The deepest valid request is a KServe
# tensor nested by its axes inside ``inputs`` (7 levels for [B, 15, 9, 3]); 32 leaves room and keeps
# every walk over a document (repr in an error, numpy's reading of nested lists) far from Python's
# recursion limit.
MAX_JSON_DEPTH = 32
# A JSON string, or an unterminated one up to the end: always matches at a quote, so one pass over
# the body, never a retry at each later quote. Possessive: no backtracking.
_STRING = re.compile(rb'"[^"\\]*+(?:\\.[^"\\]*+)*+(?:"|\\?\Z)', re.DOTALL)
_NOT_BRACKETS = bytes(sorted(set(range(256)) - set(b"[]{}")))
_NOT_STRUCTURE = bytes(sorted(set(range(256)) - set(b'[]{}"')))
_OPEN_CLOSE = bytes.maketrans(b"[{]}", b"(())")
_ESCAPED_SURROGATE = re.compile(r"\\u[dD][89a-fA-F]")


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
    """A JSON document, nested at most ``MAX_JSON_DEPTH`` deep. NaN and Infinity (not JSON, but emitted
    by common encoders) are decoded so the validators can name the field that holds them; anything
    else unparseable is MalformedBody naming ``field``."""
    if not body:
        raise MalformedBody(field, "is empty; expected a JSON object")
    try:
        document = orjson.loads(body)
    except orjson.JSONDecodeError as error:
        return _parse_lenient(body, field, error)
    if _parsed_deeper_than(body, MAX_JSON_DEPTH):
        raise _too_deep(field)
    return document


def _too_deep(field: str) -> MalformedBody:
    return MalformedBody(field, f"nests arrays and objects more than {MAX_JSON_DEPTH} levels deep")


def _brackets(body: bytes) -> bytes:
    """The body's brackets outside strings, "[" and "{" as "(", "]" and "}" as ")"."""
    if b"\\" in body:
        return _STRING.sub(b"", body).translate(_OPEN_CLOSE, _NOT_BRACKETS)
    # No backslash, so no escaped quote: every other piece between quotes is a string. Only brackets
    # and quotes matter for that, so the rest goes first; strings without brackets are then "".
    kept = body.translate(_OPEN_CLOSE, _NOT_STRUCTURE).replace(b'""', b"")
    return kept if b'"' not in kept else b"".join(kept.split(b'"')[::2])


def _nesting_depth(brackets: bytes) -> int:
    """How deep ``_brackets`` nest (for unbalanced ones, the deepest prefix): linear, no recursion."""
    if not brackets:
        return 0
    steps = np.frombuffer(brackets, np.uint8)
    return int(np.cumsum(np.where(steps == 0x28, 1, -1)).max())


def _parsed_deeper_than(body: bytes, limit: int) -> bool:
    """For a body orjson parsed (its brackets balanced): each pass that removes the innermost pairs
    lowers the depth by one, which for the few hundred brackets of a request is cheaper than numpy."""
    brackets = _brackets(body)
    if len(brackets) > 4096:
        return _nesting_depth(brackets) > limit
    for _ in range(limit):
        if not brackets:
            return False
        brackets = brackets.replace(b"()", b"")
    return bool(brackets)


def _parse_lenient(body: bytes, field: str, error: orjson.JSONDecodeError) -> Any:
    """What orjson refused, read by the standard library for NaN and Infinity; the depth is already
    bounded, and strings must still be valid Unicode (the answer may echo them)."""
    if _nesting_depth(_brackets(body)) > MAX_JSON_DEPTH:
        raise _too_deep(field)
    try:
        text = body.decode("utf-8")
        document = json.loads(text)
    except (ValueError, UnicodeDecodeError):
        raise MalformedBody(field, f"is not valid JSON: {error}") from None
    if _ESCAPED_SURROGATE.search(text) and _holds_lone_surrogate(document):
        raise MalformedBody(field, "holds a \\u escape of a lone UTF-16 surrogate, which is not valid Unicode")
    return document


def _holds_lone_surrogate(document: Any) -> bool:
    stack = [document]
    while stack:
        node = stack.pop()
        if isinstance(node, str):
            try:
                node.encode("utf-8")
            except UnicodeEncodeError:
                return True
        elif isinstance(node, dict):
            stack.extend(node.keys())
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return False


# --- writing -------------------------------------------------------------------------------------------


def accepts_octet_stream(accept: str | None) -> bool:
    """Whether an Accept header names ``application/octet-stream`` with q > 0: the opt-in to an
    answer's arrays as raw bytes. Wildcards do not count, so clients that send ``*/*`` keep JSON."""
    if accept is None or OCTET_STREAM not in accept.lower():
        return False
    for item in accept.lower().split(","):
        media_type, _, parameters = item.partition(";")
        if media_type.strip() == OCTET_STREAM:
            return _quality(parameters) > 0
    return False


def _quality(parameters: str) -> float:
    """The ``q`` of a media range's parameters (1 without one; 0, refusing it, when it is no number)."""
    for parameter in parameters.split(";"):
        name, _, value = parameter.partition("=")
        if name.strip() == "q":
            try:
                return float(value)
            except ValueError:
                return 0.0
    return 1.0


def dumps(document: Any) -> bytes:
    return orjson.dumps(document, option=_DUMPS_OPTIONS)


def json_response(document: Any, status_code: int = 200, headers: Mapping[str, str] | None = None) -> Response:
    return Response(content=dumps(document), status_code=status_code, headers=headers, media_type=JSON)


# --- errors --------------------------------------------------------------------------------------------

# Every error answer names its outcome as the gRPC status a gRPC client would get for it, so that a
# client reads one taxonomy over both protocols instead of mapping HTTP statuses.
STATUS_HEADER = "Interact-Status"


def error_response(error: BaseException) -> Response:
    """The JSON error body every route uses: KServe's ``error`` string, the code and the error's details.

    ``{"error": "candidates[1].keypoints: expected 2 keypoints, got 3", "code": "invalid_input",
    "field": "candidates[1].keypoints", "reason": "expected 2 keypoints, got 3"}``
    """
    if not isinstance(error, ServiceError):
        log.error("unexpected error", exc_info=error)
        return json_response({"error": "internal server error", "code": "internal"}, status_code=500,
                             headers={STATUS_HEADER: ServiceError.grpc_status})
    headers = {STATUS_HEADER: error.grpc_status}
    if error.http_status == 503:  # queue full or not ready: when to come back
        headers["Retry-After"] = str(max(1, math.ceil(getattr(error, "retry_after_s", 1.0))))
    body = {"error": error.message, "code": error.code, **error.details()}
    return json_response(body, status_code=error.http_status, headers=headers)
