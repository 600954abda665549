"""The server's name and version, as HTTP and gRPC both report them."""

from __future__ import annotations

import functools
from importlib import metadata

SERVER_NAME = "interact-forecast"


@functools.cache
def server_version() -> str:
    """The installed distribution's version; ``0+unknown`` when run from a tree that is not installed."""
    try:
        return metadata.version(SERVER_NAME)
    except metadata.PackageNotFoundError:
        return "0+unknown"
