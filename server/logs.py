"""Log lines as text for people or as JSON for collectors, with the request they belong to.

``INTERACT_LOG_FORMAT=json`` writes one JSON object per line: ``ts`` (UTC, ISO 8601), ``level``,
``logger``, ``msg``, and for anything logged while a request is handled its ``request_id`` and
``protocol``; request lines (``INTERACT_ACCESS_LOG=1``) add ``model``, ``version``, ``status``,
``duration_ms`` and the method. Text lines are the classic ``time level logger: message``, with
the request fields appended as ``key=value``.
"""

from __future__ import annotations

import datetime as _dt
import logging
import sys

import orjson

from server import request_context

REQUEST_LOGGER = "server.requests"
# Fields a record may carry (``logger.info(..., extra={...})``), in output order.
FIELDS = (
    "request_id",
    "protocol",
    "method",
    "model",
    "version",
    "candidates",
    "status",
    "code",
    "duration_ms",
    "client",
    "trace_id",
)


def _request_fields(record: logging.LogRecord) -> dict:
    fields = {name: getattr(record, name) for name in FIELDS if getattr(record, name, None) not in (None, "")}
    if "request_id" not in fields:
        info = request_context.current()
        if info is not None:
            fields["request_id"] = info.request_id
            fields["protocol"] = info.protocol
    return fields


class JsonFormatter(logging.Formatter):
    """One JSON object per record; never raises on odd values (they are written as strings)."""

    def __init__(self, process: int | None = None):
        super().__init__()
        self.process = process

    def format(self, record: logging.LogRecord) -> str:
        document = {
            "ts": _dt.datetime.fromtimestamp(record.created, _dt.timezone.utc).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        if self.process is not None:
            document["process"] = self.process
        document.update(_request_fields(record))
        if record.exc_info:
            document["exc"] = self.formatException(record.exc_info)
        elif record.exc_text:
            document["exc"] = record.exc_text
        return orjson.dumps(document, default=str).decode()


class TextFormatter(logging.Formatter):
    def __init__(self, process: int | None = None):
        tag = "" if process is None else f" [process {process}]"
        super().__init__(f"%(asctime)s %(levelname)s %(name)s{tag}: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        fields = _request_fields(record)
        if not fields:
            return line
        head, sep, tail = line.partition("\n")  # a traceback stays below the first line
        extra = " ".join(f"{key}={value}" for key, value in fields.items())
        return f"{head} [{extra}]{sep}{tail}"


def setup_logging(level: str = "info", fmt: str = "text", process: int | None = None) -> None:
    """Route every logger (the server's, uvicorn's, gRPC's) through one stderr handler.

    ``process``: the server process's index when there are several (``server.processes``)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter(process) if fmt == "json" else TextFormatter(process))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())


def log_request(info: request_context.RequestInfo, status: int | str, *, failed: bool, **extra) -> None:
    """The one line per request (``access_log``); failures at warning level."""
    logging.getLogger(REQUEST_LOGGER).log(
        logging.WARNING if failed else logging.INFO,
        "%s %s",
        info.method,
        status,
        extra={
            "request_id": info.request_id,
            "protocol": info.protocol,
            "method": info.method,
            "model": info.model,
            "version": info.version,
            "candidates": info.candidates,
            "status": status,
            "code": info.code,
            "duration_ms": round(info.duration_ms, 3),
            "trace_id": info.trace_id,
            **extra,
        },
    )
