"""Bearer-token check for HTTP, in front of every route except the open ones (health, metrics).

Refusals are 401 with ``WWW-Authenticate: Bearer realm="interact"`` and the standard error body
``{"error": "unauthenticated", "code": "unauthenticated"}``, the same whether the token was missing,
malformed or wrong, and sent before the body is read.
"""

from __future__ import annotations

from server import request_context
from server.auth import OpenPaths, TokenSet
from server.http.wire import STATUS_HEADER, json_response

REALM = 'Bearer realm="interact"'


def unauthenticated():
    return json_response(
        {"error": "unauthenticated", "code": "unauthenticated"},
        status_code=401,
        headers={"WWW-Authenticate": REALM, STATUS_HEADER: "UNAUTHENTICATED"},
    )


class AuthMiddleware:
    def __init__(self, app, *, tokens: TokenSet, open_paths: OpenPaths, on_refusal=None):
        self.app = app
        self.tokens = tokens
        self.open_paths = open_paths
        self.on_refusal = on_refusal  # e.g. a metric

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["path"] in self.open_paths:
            await self.app(scope, receive, send)
            return
        header = None
        for key, value in scope["headers"]:
            if key == b"authorization":
                header = value
                break
        if self.tokens.accepts_header(header):
            await self.app(scope, receive, send)
            return
        info = request_context.current()
        if info is not None:
            info.code = "unauthenticated"
        if self.on_refusal is not None:
            self.on_refusal()
        await unauthenticated()(scope, receive, send)
