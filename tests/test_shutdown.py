"""SIGTERM under load: the server turns unready, stops taking new work, finishes what it had taken, and
exits 0. Judged from both sides: the clients' outcomes and the server's own request log (JSON, one
line per request with its id, status and duration)."""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import signal
import threading
import time

import grpc
import pytest

from benchmarks.payloads import forecast_body, grpc_request, http_request
from benchmarks.reliability_harness import HttpError, RawHttp, event_loop_runner
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import run_server

HTTP_CLIENTS, GRPC_CLIENTS = 6, 2
LOAD_BEFORE_SIGNAL_S = 1.5


def _epoch(ts: str) -> float:
    return dt.datetime.fromisoformat(ts).timestamp()


async def _http_client(port: int, index: int, stop: threading.Event, out: list) -> None:
    body = forecast_body(64)
    conn, n, refused = None, 0, 0
    while not stop.is_set() and refused < 20:
        rid = f"h{index}-{n}"
        n += 1
        try:
            if conn is None or conn.closed:
                conn = await RawHttp.open(port)
        except OSError:
            refused += 1
            out.append((rid, time.time(), "refused", ""))
            await asyncio.sleep(0.02)
            continue
        request = http_request("POST", "/v1/forecast", body, {"X-Request-ID": rid})
        try:
            response = await conn.send(request)
            code = response.json().get("code", "") if response.status != 200 else ""
            out.append((rid, time.time(), response.status, code))
        except HttpError as error:
            out.append((rid, time.time(), "closed", str(error)))
            conn.close()
            conn = None
    if conn is not None:
        conn.close()


async def _grpc_client(target: str, index: int, stop: threading.Event, out: list) -> None:
    request = grpc_request(64)
    async with grpc.aio.insecure_channel(target) as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        n = 0
        while not stop.is_set():
            rid = f"g{index}-{n}"
            n += 1
            try:
                await stub.Forecast(request, metadata=(("x-request-id", rid),), timeout=10)
                out.append((rid, time.time(), "OK", ""))
            except grpc.aio.AioRpcError as error:
                out.append((rid, time.time(), error.code().name, error.details() or ""))
                if error.code() is grpc.StatusCode.UNAVAILABLE:
                    await asyncio.sleep(0.05)


def test_sigterm_under_load_loses_no_accepted_request():
    env = {"INTERACT_LOG_FORMAT": "json", "INTERACT_ACCESS_LOG": "1", "INTERACT_MAX_QUEUE": "64",
           "INTERACT_SHUTDOWN_GRACE_S": "10"}
    outcomes: list = []
    stop = threading.Event()
    with run_server(env=env) as server:
        port, target = server.port, f"127.0.0.1:{server.grpc_port}"

        def load():
            async def all_clients():
                await asyncio.gather(*(_http_client(port, i, stop, outcomes) for i in range(HTTP_CLIENTS)),
                                     *(_grpc_client(target, i, stop, outcomes) for i in range(GRPC_CLIENTS)))

            with event_loop_runner() as runner:
                runner.run(all_clients())

        clients = threading.Thread(target=load)
        clients.start()
        time.sleep(LOAD_BEFORE_SIGNAL_S)
        signalled = time.time()
        server.process.send_signal(signal.SIGTERM)
        code = server.process.wait(20)
        exited = time.time()
        time.sleep(0.3)  # clients see the refusals of a server that is gone
        stop.set()
        clients.join(30)
        lines = [json.loads(line) for line in server.logs().splitlines() if line.strip()]

    assert code == 0 and any(line["msg"].startswith("stopped") for line in lines)
    assert exited - signalled < 10, "shutdown took the whole grace period"
    (unready,) = [_epoch(line["ts"]) for line in lines if line["msg"].startswith("stopping: unready")]
    requests = {line["request_id"]: line for line in lines if line["logger"] == "server.requests"
                and line["method"] in ("POST /v1/forecast", "interact.v1.ForecastService/Forecast")}
    assert len(requests) > 50

    # The server's view: everything it had started before turning unready was answered in full.
    margin = 0.002  # the log's timestamps have millisecond resolution
    started_before = in_flight = 0
    for rid, line in requests.items():
        end = _epoch(line["ts"])
        start = end - line["duration_ms"] / 1e3
        assert line["status"] in (200, 503, "OK", "UNAVAILABLE"), line
        if start < unready - margin:
            started_before += 1
            assert line["status"] in (200, "OK"), line
            if end > unready + margin:
                in_flight += 1
        if line["status"] in (503, "UNAVAILABLE"):
            assert line["code"] == "not_ready", line
    assert started_before > 20 and in_flight >= 1, (started_before, in_flight)
    by_status = {}
    for *_, status, _ in outcomes:
        by_status[str(status)] = by_status.get(str(status), 0) + 1
    print(f"server: {started_before} requests started before unready ({in_flight} still running then), "
          f"{len(requests)} logged; clients: {by_status}; exit {exited - signalled:.2f} s after SIGTERM")

    # The clients' view: no answer the server gave was lost, and refusals were clean.
    seen = {}
    for rid, when, status, detail in outcomes:
        seen[rid] = status
        if status in (200, "OK"):
            continue
        if status == 503:
            assert detail == "not_ready"
        elif status == "UNAVAILABLE":
            assert when > signalled - 0.05, (rid, detail)
        elif status in ("refused", "closed", "CANCELLED"):
            # only once the stop had begun; CANCELLED: a call gRPC had taken but the servicer never
            # started when the server stopped (never answered, so never lost)
            assert when > signalled - 0.05, (rid, status, detail)
            logged = requests.get(rid)
            assert logged is None or logged["status"] not in (200, "OK"), (rid, logged)  # never a lost answer
        else:
            pytest.fail(f"{rid}: {status} {detail}")
    for rid, line in requests.items():
        if rid in seen and line["status"] == 200:
            assert seen[rid] == 200, (rid, seen[rid])
    assert sum(1 for _, _, status, _ in outcomes if status in (200, "OK")) > 50
