"""Structured logs and request ids: one JSON object per line, the id echoed on HTTP and gRPC."""

from __future__ import annotations

import json
import logging
import re
import sys
import time

import grpc
import httpx
import numpy as np
import pytest

from server import request_context
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from server.logs import JsonFormatter, TextFormatter
from server.request_context import RequestInfo, accept_request_id
from tests.conftest import REPO, run_server, still_document, still_grpc_request

REQUEST_FIELDS = {"ts", "level", "logger", "msg", "request_id", "protocol", "status", "duration_ms"}


@pytest.fixture(scope="module")
def server():
    with run_server(env={"INTERACT_LOG_FORMAT": "json", "INTERACT_ACCESS_LOG": "1"}) as srv:
        yield srv


def records(server) -> list[dict]:
    lines = [line for line in server.logs().splitlines() if line.strip()]
    out = []
    for line in lines:
        out.append(json.loads(line))  # every line is one JSON object, uvicorn's and gRPC's included
    return out


def request_line(server, request_id: str) -> dict:
    for _ in range(50):
        found = [r for r in records(server) if r.get("request_id") == request_id and r["logger"] == "server.requests"]
        if found:
            return found[-1]
        time.sleep(0.05)
    raise AssertionError(f"no request line for {request_id}:\n{server.logs()[-3000:]}")


def test_http_request_id_is_echoed_and_logged(server):
    response = httpx.post(server.url + "/v1/forecast", json=still_document(), headers={"X-Request-ID": "planner-42.a"}, timeout=10)
    assert response.status_code == 200 and response.headers["x-request-id"] == "planner-42.a"
    line = request_line(server, "planner-42.a")
    assert REQUEST_FIELDS <= set(line), line
    assert (line["protocol"], line["status"], line["model"], line["version"]) == ("http", 200, "interact", "1")
    assert line["method"] == "POST /v1/forecast" and line["level"] == "info" and line["duration_ms"] > 0
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}\+00:00", line["ts"])


@pytest.mark.parametrize("sent", ["has space", "x" * 129, "semi;colon", "ünï", ""])
def test_unsafe_client_ids_are_replaced(server, sent):
    response = httpx.get(server.url + "/v1/models", headers={"X-Request-ID": sent.encode("utf-8")}, timeout=10)
    assert re.fullmatch(r"[0-9a-f]{32}", response.headers["x-request-id"]), response.headers["x-request-id"]


def test_refusals_and_errors_carry_ids_too(server):
    bad = httpx.post(server.url + "/v1/forecast", json=still_document(deadline_ms=-1), timeout=10)
    assert bad.status_code == 422 and bad.headers["x-request-id"]
    line = request_line(server, bad.headers["x-request-id"])
    assert line["status"] == 422 and line["code"] == "invalid_input"
    missing = httpx.get(server.url + "/no/such/path", timeout=10)
    assert missing.status_code == 404 and missing.headers["x-request-id"]


def test_grpc_request_id_in_metadata_and_log(server):
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        _, call = stub.Forecast.with_call(still_grpc_request(), metadata=(("x-request-id", "grpc-call-7"),), timeout=10)
        assert dict(call.trailing_metadata())["x-request-id"] == "grpc-call-7"  # unary: with the status
        with pytest.raises(grpc.RpcError) as error:
            stub.Forecast(pb.ForecastRequest(), metadata=(("x-request-id", "grpc-bad-8"),), timeout=10)
        trailing = dict(error.value.trailing_metadata())
        assert trailing["x-request-id"] == "grpc-bad-8" and trailing["interact-field"] == "human_history"
        with pytest.raises(grpc.RpcError) as error:  # not a protobuf at all
            channel.unary_unary("/interact.v1.ForecastService/Forecast")(b"\xff\xff", timeout=10,
                                                                         metadata=(("x-request-id", "grpc-junk-9"),))
        assert dict(error.value.trailing_metadata())["x-request-id"] == "grpc-junk-9"
        stream = stub.StreamForecast(iter([pb.StreamRequest()]), metadata=(("x-request-id", "grpc-stream-1"),),
                                     timeout=10)
        assert dict(stream.initial_metadata())["x-request-id"] == "grpc-stream-1"  # streams: with the first answer
        list(stream)
    line = request_line(server, "grpc-call-7")
    assert (line["protocol"], line["status"], line["model"], line["version"]) == ("grpc", "OK", "interact", "1")
    assert line["method"] == "interact.v1.ForecastService/Forecast"
    assert request_line(server, "grpc-bad-8")["status"] == "INVALID_ARGUMENT"


def test_startup_lines_are_json_with_the_basic_fields(server):
    lines = records(server)
    assert any(r["logger"] == "server.forecast" and "models ready" in r["msg"] for r in lines)
    assert all({"ts", "level", "logger", "msg"} <= set(r) for r in lines)


# --- units --------------------------------------------------------------------------------------------


def _record(msg="hello", **extra) -> logging.LogRecord:
    record = logging.LogRecord("server.x", logging.WARNING, __file__, 1, msg, (), None)
    for key, value in extra.items():
        setattr(record, key, value)
    return record


def test_formatters_add_the_request_in_progress():
    token = request_context.begin(RequestInfo("rid-1", "http", "GET /x"))
    try:
        line = json.loads(JsonFormatter().format(_record("a \"quoted\"\nmessage")))
        text = TextFormatter().format(_record())
    finally:
        request_context.end(token)
    assert line["msg"] == 'a "quoted"\nmessage' and line["request_id"] == "rid-1" and line["level"] == "warning"
    assert text.endswith("server.x: hello [request_id=rid-1 protocol=http]")
    assert "request_id" not in json.loads(JsonFormatter().format(_record()))
    assert TextFormatter().format(_record()).endswith("server.x: hello")


def test_json_formatter_survives_odd_values_and_tracebacks():
    try:
        raise ValueError("boom")
    except ValueError:
        record = logging.LogRecord("server.x", logging.ERROR, __file__, 1, "failed %s", (object(),), sys.exc_info())
    line = json.loads(JsonFormatter().format(record))
    assert "ValueError: boom" in line["exc"] and line["msg"].startswith("failed <object")
    assert json.loads(JsonFormatter().format(_record(model=np.float32(1.5))))["model"] in (1.5, "1.5")


def test_accept_request_id():
    assert accept_request_id("abc-1:2/3") == "abc-1:2/3"
    assert accept_request_id(b"bytes-ok") == "bytes-ok"
    for bad in (None, "", "a b", "x" * 129, b"\xff\xfe", "new\nline"):
        assert re.fullmatch(r"[0-9a-f]{32}", accept_request_id(bad)), bad


def test_fresh_request_ids_are_unique_within_and_across_processes():
    import subprocess

    from server.request_context import new_request_id

    ids = {new_request_id() for _ in range(20000)}
    assert len(ids) == 20000 and all(len(i) == 32 and int(i, 16) >= 0 and i == i.lower() for i in ids)
    code = "from server.request_context import new_request_id; print(new_request_id())"
    others = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             cwd=REPO).stdout.strip() for _ in range(3)}
    assert len(others) == 3 and not others & ids  # each process seeds its own generator
