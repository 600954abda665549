"""Readiness during warm-up, overload (503 + Retry-After, fast), deadlines, and shutdown on SIGTERM."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import threading
import time

import httpx
import numpy as np
import pytest

from tests.conftest import run_server, wait_until

WARMUP_DELAY_S = 1.5


def forecast_body(window, k: int, deadline_ms: float | None = None) -> dict:
    rng = np.random.default_rng(k)
    goals = window.robot_goal + 0.3 * rng.standard_normal((k, 1, 3))
    body = {
        "human_history": window.human_history.tolist(),
        "robot_history": {"keypoints": window.robot_history.tolist()},
        "candidates": [{"id": str(i), "keypoints": g.tolist()} for i, g in enumerate(goals)],
    }
    if deadline_ms is not None:
        body["deadline_ms"] = deadline_ms
    return body


@pytest.fixture(scope="module")
def server():
    """One inference worker, no queue: a second concurrent request is refused."""
    env = {"INTERACT_MAX_QUEUE": "0", "INTERACT_WORKERS": "1", "INTERACT_WARMUP_DELAY_S": str(WARMUP_DELAY_S)}
    with run_server(env=env, wait="live") as srv:
        yield srv


def test_not_ready_until_warm(server, comad_window):
    with httpx.Client(base_url=server.url, timeout=5.0) as client:
        first = client.get("/v2/health/ready")
        assert first.status_code == 400 and first.json() == {"ready": False}
        assert client.head("/v2/health/ready").status_code == 400  # a checker sending HEAD sees the same
        assert client.get("/v2/health/live").status_code == 200
        early = client.post("/v1/forecast", json=forecast_body(comad_window, 1))
        assert early.status_code == 503 and "Retry-After" in early.headers
        assert early.json()["code"] == "not_ready"
        started = time.monotonic()
        while client.get("/v2/health/ready").status_code != 200:
            assert time.monotonic() - started < 30, server.logs()
            time.sleep(0.02)
        assert client.get("/v2/models/interact/ready").status_code == 200
        assert client.post("/v1/forecast", json=forecast_body(comad_window, 1)).status_code == 200


def _overloaded(metrics_text: str) -> float:
    total = 0.0
    for line in metrics_text.splitlines():
        if line.startswith("interact_requests_total{") and 'code="overloaded"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_overload_is_refused_quickly(server, comad_window):
    server.wait_for("/v2/health/ready")
    content = json.dumps(forecast_body(comad_window, 256)).encode()
    headers = {"content-type": "application/json"}
    before = _overloaded(httpx.get(server.url + "/metrics").text)

    async def burst(n: int):
        limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
        async with httpx.AsyncClient(base_url=server.url, timeout=10.0, limits=limits) as client:

            async def one():
                started = time.perf_counter()
                response = await client.post("/v1/forecast", content=content, headers=headers)
                return response, time.perf_counter() - started

            return await asyncio.gather(*(one() for _ in range(n)))

    results = asyncio.run(burst(24))
    statuses = [r.status_code for r, _ in results]
    assert set(statuses) <= {200, 503}, statuses
    refused = [(r, t) for r, t in results if r.status_code == 503]
    assert refused and 200 in statuses
    for response, _ in refused:
        assert response.json()["code"] == "overloaded"
        assert int(response.headers["Retry-After"]) >= 1
        assert response.json()["retry_after_ms"] > 0
    # a refusal costs no inference and waits for none (the executor refuses in microseconds, see
    # test_executor); here the bound only has to absorb a busy test machine
    assert min(t for _, t in refused) < 0.5
    after = _overloaded(httpx.get(server.url + "/metrics").text)
    assert after - before == len(refused)


def test_deadline_that_cannot_be_met_is_not_computed(server, comad_window):
    response = httpx.post(server.url + "/v1/forecast", json=forecast_body(comad_window, 8, deadline_ms=0.001))
    assert response.status_code == 504 and response.json()["code"] == "deadline_exceeded"
    ok = httpx.post(server.url + "/v1/forecast", json=forecast_body(comad_window, 8, deadline_ms=5000))
    assert ok.status_code == 200


def test_sigterm_finishes_in_flight_work_and_exits_cleanly(comad_window):
    with run_server(env={"INTERACT_MAX_QUEUE": "64"}) as srv:
        body = forecast_body(comad_window, 256)
        statuses: list[int] = []
        stop = threading.Event()

        def hammer():
            with httpx.Client(base_url=srv.url, timeout=10.0) as client:
                while not stop.is_set():
                    try:
                        statuses.append(client.post("/v1/forecast", json=body).status_code)
                    except httpx.TransportError:
                        return

        threads = [threading.Thread(target=hammer) for _ in range(4)]
        for t in threads:
            t.start()
        wait_until(lambda: len(statuses) >= 4, 30, "no answers before the signal")  # the clients are in full flow
        srv.process.send_signal(signal.SIGTERM)
        code = srv.process.wait(15)
        stop.set()
        for t in threads:
            t.join(10)
        assert code == 0, srv.logs()
        assert statuses and set(statuses) <= {200, 503}, statuses
        assert re.search(r"server\.main: stopped$", srv.logs(), re.M), srv.logs()
