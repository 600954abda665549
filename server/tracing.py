"""Optional OpenTelemetry tracing: one server span per HTTP request and per gRPC call.

Off by default, and then costs one ``None`` check per request. It is on when ``INTERACT_OTEL=1`` or
the standard ``OTEL_EXPORTER_OTLP_ENDPOINT`` (or ``..._TRACES_ENDPOINT``) is set. The packages are
imported only then (``pip install 'interact-forecast[otel]'``: ``opentelemetry-sdk`` and
``opentelemetry-exporter-otlp``); without them the server logs a warning and runs untraced.

Everything else follows the standard ``OTEL_*`` variables: ``OTEL_TRACES_EXPORTER`` (otlp, console,
none), ``OTEL_EXPORTER_OTLP_PROTOCOL`` (http/protobuf, the default, or grpc), endpoint, headers,
``OTEL_SERVICE_NAME`` (default ``interact-forecast``), ``OTEL_TRACES_SAMPLER``, ``OTEL_PROPAGATORS``.
Incoming W3C ``traceparent`` headers (HTTP) and metadata (gRPC) make the span a child of the
caller's. Span attributes: the route or RPC, the status, the request id, and the model, version and
candidate count the service resolved.
"""

from __future__ import annotations

import logging
import os
from typing import Any, Mapping

from server.config import Settings
from server.request_context import RequestInfo

log = logging.getLogger("server.tracing")

SERVICE_NAME = "interact-forecast"
# gRPC codes that are the server's fault (OpenTelemetry's semantic conventions for RPC servers).
GRPC_SERVER_ERRORS = frozenset({"UNKNOWN", "DEADLINE_EXCEEDED", "UNIMPLEMENTED", "INTERNAL", "UNAVAILABLE", "DATA_LOSS"})


def wanted(settings: Settings, environ: Mapping[str, str] | None = None) -> bool:
    environ = os.environ if environ is None else environ
    return bool(
        settings.otel
        or environ.get("OTEL_EXPORTER_OTLP_ENDPOINT")
        or environ.get("OTEL_EXPORTER_OTLP_TRACES_ENDPOINT")
    )


class Tracer:
    """Starts and ends request spans; built by ``setup`` only when tracing is on."""

    def __init__(self, provider, tracer, extract, span_kind, status, status_code):
        self.provider = provider
        self._tracer = tracer
        self._extract = extract
        self._server = span_kind.SERVER
        self._status = status
        self._error = status_code.ERROR

    def start(self, name: str, carrier: Mapping[str, str], attributes: Mapping[str, Any], info: RequestInfo):
        """A started server span, child of the caller's trace if ``carrier`` holds a traceparent."""
        span = self._tracer.start_span(
            name, context=self._extract(carrier), kind=self._server, attributes=dict(attributes)
        )
        context = span.get_span_context()
        if context.is_valid:
            info.trace_id = format(context.trace_id, "032x")
        return span

    def end(self, span, info: RequestInfo, attributes: Mapping[str, Any], failed: bool) -> None:
        span.set_attribute("interact.request_id", info.request_id)
        if info.model:
            span.set_attribute("interact.model", info.model)
            span.set_attribute("interact.model_version", info.version)
        if info.candidates is not None:
            span.set_attribute("interact.candidates", info.candidates)
        if info.code:
            span.set_attribute("interact.code", info.code)
        for key, value in attributes.items():
            span.set_attribute(key, value)
        if failed:
            span.set_status(self._status(self._error))
        span.end()

    def shutdown(self) -> None:
        """Flush what is batched (at server exit)."""
        try:
            self.provider.shutdown()
        except Exception as error:  # an exporter that cannot reach its collector must not block exit
            log.warning("tracing shutdown: %s", error)


def _exporter(environ: Mapping[str, str]):
    kind = environ.get("OTEL_TRACES_EXPORTER", "otlp").strip().lower()
    if kind == "none":
        return None
    if kind == "console":
        from opentelemetry.sdk.trace.export import ConsoleSpanExporter

        return ConsoleSpanExporter()
    if kind != "otlp":
        raise ValueError(f"OTEL_TRACES_EXPORTER={kind!r} is not supported here (otlp, console, none)")
    protocol = (
        environ.get("OTEL_EXPORTER_OTLP_TRACES_PROTOCOL") or environ.get("OTEL_EXPORTER_OTLP_PROTOCOL") or "http/protobuf"
    ).strip().lower()
    if protocol == "grpc":
        from opentelemetry.exporter.otlp.proto.grpc.trace_exporter import OTLPSpanExporter
    elif protocol in ("http/protobuf", "http"):
        from opentelemetry.exporter.otlp.proto.http.trace_exporter import OTLPSpanExporter
    else:
        raise ValueError(f"OTLP protocol {protocol!r} is not supported (http/protobuf, grpc)")
    return OTLPSpanExporter()  # endpoint, headers, timeout, certificates: from OTEL_EXPORTER_OTLP_*


def setup(settings: Settings, environ: Mapping[str, str] | None = None, exporter=None) -> Tracer | None:
    """A Tracer when tracing is wanted (or ``exporter`` is given, for tests), else None."""
    environ = os.environ if environ is None else environ
    if exporter is None and not wanted(settings, environ):
        return None
    try:
        from opentelemetry import propagate, trace
        from opentelemetry.sdk.resources import Resource
        from opentelemetry.sdk.trace import TracerProvider
        from opentelemetry.sdk.trace.export import BatchSpanProcessor, SimpleSpanProcessor
    except ImportError as error:
        log.warning("tracing is on but OpenTelemetry is not installed (%s); serving untraced", error)
        return None
    attributes = {}
    if not environ.get("OTEL_SERVICE_NAME") and "service.name=" not in environ.get("OTEL_RESOURCE_ATTRIBUTES", ""):
        attributes["service.name"] = SERVICE_NAME
    provider = TracerProvider(resource=Resource.create(attributes))
    try:
        if exporter is not None:
            provider.add_span_processor(SimpleSpanProcessor(exporter))
        else:
            chosen = _exporter(environ)
            if chosen is not None:
                provider.add_span_processor(BatchSpanProcessor(chosen))
    except ImportError as error:
        log.warning("tracing exporter unavailable (%s); serving untraced", error)
        return None
    log.info("tracing on (%s)", type(exporter).__name__ if exporter is not None else environ.get("OTEL_TRACES_EXPORTER", "otlp"))
    return Tracer(
        provider,
        provider.get_tracer("server"),
        propagate.extract,
        trace.SpanKind,
        trace.Status,
        trace.StatusCode,
    )
