"""One attempt of each call over the HTTP API (httpx), sync and async.

Retrying is the client's job (`retry.py`); here each failure becomes a ForecastError with the
server's status code, the offending field and any Retry-After, so the retry loop can decide.
"""

from __future__ import annotations

import email.utils
import time

import httpx

from . import wire_json
from .errors import HTTP_TO_CODE, ForecastError, make_error
from .retry import Deadline
from .types import ForecastRequest, ForecastResult, Health, ModelInfo

# The server refuses deadlines longer than this; a longer client budget is simply not sent.
MAX_SERVER_DEADLINE_MS = 60_000.0
# The compact forecast answer: asked for by this media type, its JSON header's length in this header.
OCTET_STREAM = "application/octet-stream"
HEADER_LENGTH = "Inference-Header-Content-Length"


def parse_retry_after(value: str | None) -> float | None:
    """Retry-After as seconds: a (possibly fractional) number or an HTTP date."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


# The service names every error's outcome as a gRPC status in this header (the same taxonomy as its
# gRPC API); answers without it (a proxy, a server too old to send it) fall back to the HTTP status.
STATUS_HEADER = "Interact-Status"


def error_from_response(response: httpx.Response) -> ForecastError:
    """The server's error: its status from the `Interact-Status` header, the body's
    `{"error": text, "code", "field", "reason", "retry_after_ms"}` (FastAPI's own `{"detail": ...}`
    is understood too)."""
    try:
        body = response.json()
    except ValueError:
        body = None
    body = body if isinstance(body, dict) else {}
    message = body.get("reason") or body.get("error") or body.get("detail")
    field = body.get("field")
    if isinstance(message, list) and message:  # FastAPI's validation list
        first = message[0]
        field = field or ".".join(str(p) for p in first.get("loc", []) if p != "body") or None
        message = first.get("msg")
    status = response.headers.get(STATUS_HEADER) or \
        HTTP_TO_CODE.get(response.status_code, "UNKNOWN" if response.status_code < 500 else "INTERNAL")
    # The body's milliseconds are more precise than the header's whole seconds.
    retry_after = body.get("retry_after_ms")
    retry_after_s = float(retry_after) / 1000.0 if isinstance(retry_after, (int, float)) else \
        parse_retry_after(response.headers.get("Retry-After"))
    return make_error(
        status,
        str(message or response.reason_phrase or f"HTTP {response.status_code}"),
        field=field,
        http_status=response.status_code,
        retry_after_s=retry_after_s,
    )


def error_from_exception(error: httpx.HTTPError) -> ForecastError:
    if isinstance(error, httpx.TimeoutException):
        return make_error("DEADLINE_EXCEEDED", f"no answer in time ({type(error).__name__})")
    return make_error("UNAVAILABLE", f"{type(error).__name__}: {error}")


class _Base:
    """``compact``: forecasts come back as raw float32 bytes after a JSON header, which at K = 64
    spares the server writing, and the client parsing, ~26,000 floats as text."""

    def __init__(self, url: str, token: str | None, timeout_s: float, compact: bool = False):
        self.url = url.rstrip("/")
        self.timeout_s = timeout_s
        self.headers = {"Accept": "application/json"}
        if token:
            self.headers["Authorization"] = f"Bearer {token}"
        self.forecast_headers = {**self.headers, "Accept": OCTET_STREAM} if compact else self.headers

    def _timeout(self, deadline: Deadline) -> float:
        remaining = deadline.remaining()
        return self.timeout_s if remaining is None else max(1e-3, min(self.timeout_s, remaining))

    @staticmethod
    def _body(request: ForecastRequest, deadline: Deadline) -> dict:
        """The request body; with `deadline_ms`, so the server does not compute an answer that
        would arrive after the caller stopped waiting."""
        body = wire_json.request_body(request)
        remaining = deadline.remaining()
        if remaining is not None and remaining * 1000.0 <= MAX_SERVER_DEADLINE_MS:
            body["deadline_ms"] = round(max(1.0, remaining * 1000.0), 3)
        return body

    @staticmethod
    def _result(response: httpx.Response) -> ForecastResult:
        """The answer as sent: compact where the server says so, else JSON (a server without the
        compact answer ignores the Accept header)."""
        header_length = response.headers.get(HEADER_LENGTH)
        if header_length is None:
            return wire_json.forecast_result(response.json())
        return wire_json.compact_forecast_result(response.content, int(header_length))


class HttpTransport(_Base):
    """Synchronous calls over one pooled httpx client (keep-alive saves the TCP handshake)."""

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 10.0, client: httpx.Client | None = None,
                 compact: bool = False):
        super().__init__(url, token, timeout_s, compact)
        self._client = client or httpx.Client(base_url=self.url)

    def _send(self, method: str, path: str, deadline: Deadline, **kwargs) -> httpx.Response:
        try:
            response = self._client.request(method, self.url + path, timeout=self._timeout(deadline), **kwargs)
        except httpx.HTTPError as error:
            raise error_from_exception(error) from error
        if response.status_code >= 400:
            raise error_from_response(response)
        return response

    def forecast(self, request: ForecastRequest, deadline: Deadline) -> ForecastResult:
        response = self._send(
            "POST", "/v1/forecast", deadline, json=self._body(request, deadline), headers=self.forecast_headers,
        )
        return self._result(response)

    def health(self, deadline: Deadline) -> Health:
        live, detail = self._probe("/v2/health/live", deadline)
        if not live:
            return Health(False, False, detail)
        ready, detail = self._probe("/v2/health/ready", deadline)
        return Health(True, ready, detail)

    def _probe(self, path: str, deadline: Deadline) -> tuple[bool, str]:
        try:
            self._send("GET", path, deadline, headers=self.headers)
        except ForecastError as error:
            return False, str(error)
        return True, ""

    def models(self, deadline: Deadline) -> list[ModelInfo]:
        return wire_json.models(self._send("GET", "/v1/models", deadline, headers=self.headers).json())

    def close(self) -> None:
        self._client.close()


class AsyncHttpTransport(_Base):
    """The same calls on an httpx.AsyncClient, for planners that run an event loop."""

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 10.0,
                 client: httpx.AsyncClient | None = None, compact: bool = False):
        super().__init__(url, token, timeout_s, compact)
        self._client = client or httpx.AsyncClient(base_url=self.url)

    async def _send(self, method: str, path: str, deadline: Deadline, **kwargs) -> httpx.Response:
        try:
            response = await self._client.request(method, self.url + path, timeout=self._timeout(deadline), **kwargs)
        except httpx.HTTPError as error:
            raise error_from_exception(error) from error
        if response.status_code >= 400:
            raise error_from_response(response)
        return response

    async def forecast(self, request: ForecastRequest, deadline: Deadline) -> ForecastResult:
        response = await self._send(
            "POST", "/v1/forecast", deadline, json=self._body(request, deadline), headers=self.forecast_headers,
        )
        return self._result(response)

    async def health(self, deadline: Deadline) -> Health:
        live, detail = await self._probe("/v2/health/live", deadline)
        if not live:
            return Health(False, False, detail)
        ready, detail = await self._probe("/v2/health/ready", deadline)
        return Health(True, ready, detail)

    async def _probe(self, path: str, deadline: Deadline) -> tuple[bool, str]:
        try:
            await self._send("GET", path, deadline, headers=self.headers)
        except ForecastError as error:
            return False, str(error)
        return True, ""

    async def models(self, deadline: Deadline) -> list[ModelInfo]:
        response = await self._send("GET", "/v1/models", deadline, headers=self.headers)
        return wire_json.models(response.json())

    async def close(self) -> None:
        await self._client.aclose()
