"""Per-request context for HTTP: request id, request log line, trace span, and a last-resort 500.

A pure ASGI middleware (no per-request task or body buffering, unlike Starlette's
``BaseHTTPMiddleware``), outermost in the app so that every answer, refusals by the auth check and
unexpected failures included, carries ``X-Request-ID`` and is logged and traced:

- the id is the client's ``X-Request-ID`` when it is a safe token (``request_context``), else fresh;
- with ``access_log`` on, one line per request (``server.logs.log_request``); 5xx always;
- with tracing on, one server span per request, named by the route template (``POST /v1/forecast``,
  ``GET /v2/models/{name}``) so the span names stay few.

An exception that escapes the app before it answered is answered here with the standard error body
(500, ``internal``) and logged with the request id, rather than left to the server's default page.

``HEAD`` is answered as ``GET`` without the body (RFC 9110 section 9.3.2, which every server must
support): the routes see ``GET``; uvicorn, which still sees ``HEAD``, writes only the head. Health
checkers and ``curl -I`` send it; FastAPI's routes take only the methods they declare.
"""

from __future__ import annotations

from server import request_context
from server.http.wire import error_response
from server.logs import log_request
from server.request_context import RequestInfo

_ID_HEADER = request_context.HEADER.encode()


def _client_request_id(scope) -> bytes | None:
    for key, value in scope["headers"]:
        if key == _ID_HEADER:
            return value
    return None


def _leaf_routes(routes):
    """Routes, with the ones of included routers in their place (FastAPI keeps those nested)."""
    for route in routes:
        inner = getattr(getattr(route, "original_router", None), "routes", None)
        if inner is not None:
            yield from _leaf_routes(inner)
        else:
            yield route


def route_template(scope, routes) -> str | None:
    """The path template of the route that answered (``/v2/models/{name}``), for span names."""
    route = scope.get("route")
    if getattr(route, "path", None):
        return route.path
    from starlette.routing import Match

    for candidate in _leaf_routes(routes or ()):
        match, _ = candidate.matches(scope)
        if match is Match.FULL:
            return getattr(candidate, "path", None)
    return None


class RequestMiddleware:
    def __init__(self, app, *, access_log: bool = False, tracer=None, routes=None):
        self.app = app
        self.access_log = access_log
        self.tracer = tracer
        self.routes = routes  # the app's routes, to name spans by template when the scope does not say

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request_id = request_context.accept_request_id(_client_request_id(scope))
        info = RequestInfo(request_id, "http", f"{scope['method']} {scope['path']}")
        id_header = (_ID_HEADER, info.request_id.encode())
        token = request_context.begin(info)
        span = None
        if self.tracer is not None:
            carrier = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
            span = self.tracer.start(
                scope["method"],  # renamed to "METHOD /route/{template}" once the route is known
                carrier,
                {"http.request.method": scope["method"], "url.path": scope["path"], "url.scheme": scope["scheme"]},
                info,
            )
        started = False
        routed = {**scope, "method": "GET"} if scope["method"] == "HEAD" else scope

        async def send_with_id(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                info.status = message["status"]
                message["headers"] = [*message.get("headers", ()), id_header]
            await send(message)

        try:
            await self.app(routed, receive, send_with_id)
        except Exception as error:
            if started:
                raise
            response = error_response(error)  # logs it, with the request id
            info.code = info.code or "internal"
            await response(routed, receive, send_with_id)
        finally:
            request_context.end(token)
            status = info.status or 500
            failed = isinstance(status, int) and status >= 500
            if self.access_log or failed:
                client = scope.get("client")
                log_request(info, status, failed=failed, client=f"{client[0]}:{client[1]}" if client else None)
            if span is not None:
                template = route_template(routed, self.routes)
                if template:
                    span.update_name(f"{scope['method']} {template}")
                attributes = {"http.response.status_code": status}
                if template:
                    attributes["http.route"] = template
                self.tracer.end(span, info, attributes, failed)
