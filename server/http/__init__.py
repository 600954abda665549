"""The HTTP API: FastAPI app factory, thin routers, wire helpers. See ``create_app``."""

from server.http.app import create_app

__all__ = ["create_app"]
