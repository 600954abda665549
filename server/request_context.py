"""What one request is, while it is being handled: its id, protocol, model, outcome.

The HTTP middleware and the gRPC interceptor open a ``RequestInfo`` per call and put it in a
context variable; everything that runs for the call (the service, its metrics, log records) sees it
without being passed it. The service fills in the model and version when it knows them (through
``Metrics.observe_request``), so the log line and the trace span of a request can name them.
"""

from __future__ import annotations

import contextvars
import os
import random
import re
import time
from dataclasses import dataclass, field

HEADER = "x-request-id"
# What a client may send as its own id: short, printable, no spaces or quotes (it goes into logs
# and response headers verbatim).
_CLIENT_ID = re.compile(r"^[A-Za-z0-9._:@/+=-]{1,128}$")


# Ids must be unique, not secret: a generator seeded once per process from the OS. ``os.urandom``
# per request is a system call that lets go of the GIL, and the event loop's thread then waits for
# the inference thread to hand it back (measured: 5% of the loop's samples under load).
_ids = random.Random(os.urandom(32))


def new_request_id() -> str:
    """32 random hex digits (the size of a W3C trace id)."""
    return f"{_ids.getrandbits(128):032x}"


def accept_request_id(value: str | bytes | None) -> str:
    """The client's id if it is a safe one, else a fresh id."""
    if isinstance(value, bytes):
        try:
            value = value.decode("ascii")
        except UnicodeDecodeError:
            value = None
    if value and _CLIENT_ID.match(value):
        return value
    return new_request_id()


@dataclass
class RequestInfo:
    """One request's facts, filled in as they become known."""

    request_id: str
    protocol: str  # "http" or "grpc"
    method: str  # "POST /v1/forecast" or "interact.v1.ForecastService/Forecast"
    started: float = field(default_factory=time.monotonic)
    model: str = ""
    version: str = ""
    candidates: int | None = None
    code: str = ""  # the service's outcome code ("ok", "invalid_input", ...)
    status: str | int = ""  # HTTP status or gRPC status name
    trace_id: str = ""  # set when tracing is on

    def observe(self, model: str, version: str, code: str, candidates: int | None) -> None:
        """The service's view of the outcome (called once per forecast; a stream keeps the last)."""
        if model:
            self.model, self.version = model, version
        self.code = code
        if candidates is not None:
            self.candidates = candidates

    @property
    def duration_ms(self) -> float:
        return (time.monotonic() - self.started) * 1e3


_current: contextvars.ContextVar[RequestInfo | None] = contextvars.ContextVar("interact_request", default=None)


def current() -> RequestInfo | None:
    """The request being handled in this context, if any."""
    return _current.get()


def begin(info: RequestInfo) -> contextvars.Token:
    return _current.set(info)


def end(token: contextvars.Token) -> None:
    try:
        _current.reset(token)
    except ValueError:
        # A streaming call's generator closed from another context (the client vanished): that
        # context is being dropped anyway.
        pass
