"""OpenTelemetry tracing: spans for HTTP and gRPC requests with the model, version and candidates,
children of the caller's trace; off by default; the server runs without the packages; the standard
OTLP exporter configured by the standard variables reaches a collector."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import grpc
import httpx
import pytest

pytest.importorskip("opentelemetry.sdk")
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter  # noqa: E402

from server import tracing  # noqa: E402
from server.config import Settings  # noqa: E402
from server.core import Forecaster  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc  # noqa: E402
from server.http import create_app  # noqa: E402
from tests.conftest import REPO, run_server, still_document, still_grpc_request  # noqa: E402

TRACE_ID = "4bf92f3577b34da6a3ce929d0e0e4736"
PARENT_ID = "00f067aa0ba902b7"


def body(k: int = 3) -> dict:
    return still_document([str(i) for i in range(k)])


def grpc_request(k: int = 2):
    return still_grpc_request([str(i) for i in range(k)])

def test_spans_for_http_and_grpc_in_process():
    exporter = InMemorySpanExporter()

    async def scenario():
        from server.grpc_api import GrpcServer

        settings = Settings.from_env({"INTERACT_WARMUP_RUNS": "1", "INTERACT_GRPC_PORT": "0"})
        tracer = tracing.setup(settings, environ={}, exporter=exporter)
        service = Forecaster(settings)
        await service.start()
        grpc_server = await GrpcServer(service, settings, tracer=tracer).start()
        app = create_app(service, tracer=tracer)
        try:
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
                traceparent = {"traceparent": f"00-{TRACE_ID}-{PARENT_ID}-01"}
                assert (await client.post("/v1/forecast", json=body(3), headers=traceparent)).status_code == 200
                assert (await client.get("/v2/models/interact")).status_code == 200
                assert (await client.post("/v1/forecast", json={"candidates": []})).status_code == 422
            async with grpc.aio.insecure_channel(f"127.0.0.1:{grpc_server.port}") as channel:
                stub = pb_grpc.ForecastServiceStub(channel)
                await stub.Forecast(grpc_request(2), timeout=10)
                with pytest.raises(grpc.aio.AioRpcError):
                    await stub.Forecast(pb.ForecastRequest(), timeout=10)
        finally:
            await grpc_server.stop(0)
            await service.close(5)
            tracer.shutdown()

    asyncio.run(scenario())
    spans = {}
    for span in exporter.get_finished_spans():
        spans.setdefault(span.name, []).append(span)

    forecast = spans["POST /v1/forecast"]
    ok = next(s for s in forecast if s.attributes["http.response.status_code"] == 200)
    assert ok.attributes["interact.model"] == "interact" and ok.attributes["interact.model_version"] == "1"
    assert ok.attributes["interact.candidates"] == 3 and ok.attributes["interact.code"] == "ok"
    assert ok.attributes["http.route"] == "/v1/forecast" and ok.attributes["interact.request_id"]
    assert format(ok.context.trace_id, "032x") == TRACE_ID and format(ok.parent.span_id, "016x") == PARENT_ID
    assert ok.kind.name == "SERVER" and ok.status.status_code.name == "UNSET"
    bad = next(s for s in forecast if s.attributes["http.response.status_code"] == 422)
    assert bad.status.status_code.name == "UNSET" and bad.attributes["interact.code"] == "invalid_input"
    assert "GET /v2/models/{name}" in spans  # named by the route template, not the raw path

    unary = spans["interact.v1.ForecastService/Forecast"]
    good = next(s for s in unary if s.attributes["rpc.grpc.status_code"] == 0)
    assert good.attributes["interact.model"] == "interact" and good.attributes["interact.candidates"] == 2
    assert good.attributes["rpc.system"] == "grpc" and good.attributes["rpc.method"] == "Forecast"
    refused = next(s for s in unary if s.attributes["rpc.grpc.status_code"] == grpc.StatusCode.INVALID_ARGUMENT.value[0])
    assert refused.status.status_code.name == "UNSET"  # a client's mistake is not the server's error


def test_off_by_default_and_on_by_the_standard_variable():
    settings = Settings.from_env({})
    assert tracing.setup(settings, environ={}) is None
    assert tracing.wanted(settings, {"OTEL_EXPORTER_OTLP_ENDPOINT": "http://collector:4318"})
    assert tracing.wanted(Settings.from_env({"INTERACT_OTEL": "1"}), {})


def test_the_server_runs_untraced_without_the_packages(monkeypatch, caplog):
    for name in [m for m in sys.modules if m == "opentelemetry" or m.startswith("opentelemetry.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "opentelemetry", None)  # import opentelemetry -> ImportError
    with caplog.at_level("WARNING"):
        assert tracing.setup(Settings.from_env({"INTERACT_OTEL": "1"}), environ={}) is None
    assert "not installed" in caplog.text


class _Collector(BaseHTTPRequestHandler):
    received: list[tuple[str, bytes]] = []

    def do_POST(self):  # noqa: N802
        length = int(self.headers.get("content-length", 0))
        _Collector.received.append((self.path, self.rfile.read(length)))
        self.send_response(200)
        self.send_header("content-type", "application/x-protobuf")
        self.send_header("content-length", "0")
        self.end_headers()

    def log_message(self, *args):
        pass


def test_otlp_exporter_from_the_standard_variables_reaches_a_collector():
    pytest.importorskip("opentelemetry.exporter.otlp.proto.http")
    collector = ThreadingHTTPServer(("127.0.0.1", 0), _Collector)
    thread = threading.Thread(target=collector.serve_forever, daemon=True)
    thread.start()
    env = {
        "OTEL_EXPORTER_OTLP_ENDPOINT": f"http://127.0.0.1:{collector.server_address[1]}",
        "OTEL_BSP_SCHEDULE_DELAY": "100",
        "OTEL_SERVICE_NAME": "interact-under-test",
    }
    try:
        with run_server(env=env) as server:
            assert httpx.post(server.url + "/v1/forecast", json=body(1), timeout=10).status_code == 200
            end = time.monotonic() + 15
            while not any(b"POST /v1/forecast" in payload for _, payload in _Collector.received):
                assert time.monotonic() < end, server.logs()
                time.sleep(0.1)
        paths = {path for path, _ in _Collector.received}
        assert paths == {"/v1/traces"}
        payload = b"".join(p for _, p in _Collector.received)
        assert b"interact-under-test" in payload and b"interact.model" in payload
    finally:
        collector.shutdown()


def test_console_exporter_and_a_clean_exit(tmp_path):
    # OTEL_TRACES_EXPORTER=console writes the spans to stdout; the batch is flushed at exit.
    env = {"INTERACT_OTEL": "1", "OTEL_TRACES_EXPORTER": "console", "OTEL_BSP_SCHEDULE_DELAY": "100"}
    with run_server(env=env) as server:
        assert httpx.get(server.url + "/v1/models", timeout=10).status_code == 200
        assert server.stop() == 0
        assert '"name": "GET /v1/models"' in server.logs()
    done = subprocess.run([sys.executable, "-c", "import server.tracing"], cwd=REPO, capture_output=True)
    assert done.returncode == 0


GLOBAL_PROVIDER_SCRIPT = """
import asyncio, httpx
from opentelemetry import trace
from opentelemetry.sdk.trace import TracerProvider
from opentelemetry.sdk.trace.export import SimpleSpanProcessor
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter
from server import tracing
from server.config import Settings
from server.core import Forecaster
from server.http import create_app

global_spans = InMemorySpanExporter()
provider = TracerProvider()
provider.add_span_processor(SimpleSpanProcessor(global_spans))
trace.set_tracer_provider(provider)
own_spans = InMemorySpanExporter()

async def main():
    settings = Settings.from_env({"INTERACT_WARMUP_RUNS": "1"})
    tracer = tracing.setup(settings, environ={}, exporter=own_spans)
    service = Forecaster(settings)
    await service.start()
    app = create_app(service, tracer=tracer)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as client:
        assert (await client.get("/v2/models/interact")).status_code == 200
    await service.close(5)
    tracer.shutdown()

asyncio.run(main())
print(len(own_spans.get_finished_spans()), len(global_spans.get_finished_spans()))
"""


def test_one_span_per_request_when_the_process_has_a_global_tracer_provider():
    """FastAPI's own telemetry stays off: with a global provider set (as OpenTelemetry's environment
    setup does), the service's span is the only one, not doubled by the framework's."""
    done = subprocess.run([sys.executable, "-c", GLOBAL_PROVIDER_SCRIPT], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    own, framework = map(int, done.stdout.split()[-2:])
    assert own == 1 and framework == 0
