"""The client over HTTP against the real server (a subprocess), sync and async, plus its retries:
against real overload (a server with no queue) and against a tiny real HTTP server that refuses
twice before it answers."""

from __future__ import annotations

import asyncio
import json
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "clients" / "python"))

from interact_client import (  # noqa: E402
    NO_RETRY, AsyncForecastClient, DeadlineExceeded, ForecastClient, InvalidRequest, JointCandidate,
    KeypointCandidate, NotFound, Overloaded, PoseCandidate, RetryPolicy, Unavailable,
)
from tests.conftest import run_server  # noqa: E402


@pytest.fixture()
def client(server):
    with ForecastClient.http(server.url, timeout_s=10) as c:
        yield c


def test_health_and_models(client):
    health = client.health()
    assert health.live and health.ready
    models = {m.name: m for m in client.models()}
    assert {"interact", "interact-marginal"} <= set(models)
    assert models["interact"].conditional and not models["interact-marginal"].conditional
    assert models["interact"].history_frames == 15 and len(models["interact"].human_joints) == 9


def test_forecast_with_every_candidate_form(client, comad_window):
    w = comad_window
    result = client.forecast(w.human_history, w.robot_history, [
        KeypointCandidate("goal", w.robot_goal),
        KeypointCandidate("hold", w.robot_history[-1]),
        JointCandidate("home", [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
        PoseCandidate("pose", {"position": [0.5, 0.0, 0.4], "quaternion": [1.0, 0.0, 0.0, 0.0]}),
    ], deadline_s=5.0)
    assert result.model == "interact" and result.version == 1 and result.rate_hz == 15
    assert result.ids == ("goal", "hold", "home", "pose")
    assert sorted(result.ranking) == sorted(result.ids)
    assert result.futures().shape == (4, 15, 9, 3) and np.all(np.isfinite(result.futures()))
    clearances = [result[i].min_clearance_m for i in result.ranking]
    assert clearances == sorted(clearances, reverse=True)
    assert all(0 < f.min_clearance_time_s <= 1.0 for f in result.forecasts)
    assert result.timing.total_ms > 0 and result.round_trip_ms >= result.timing.total_ms * 0.5
    assert result.attempts == 1


def test_dict_candidates_joint_history_and_model_choice(client, comad_window):
    w = comad_window
    joints = np.tile([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], (15, 1))
    result = client.forecast(w.human_history, joints, {"a": w.robot_goal, "b": w.robot_goal + 0.1},
                             model="interact-marginal")
    assert result.model == "interact-marginal" and result.ids == ("a", "b")
    # the marginal model ignores the candidates: one forecast for all of them
    np.testing.assert_allclose(result["a"].human_future, result["b"].human_future, atol=1e-5)


def test_errors_name_the_field_and_are_not_retried(client, comad_window):
    w = comad_window
    with pytest.raises(NotFound):
        client.forecast(w.human_history, w.robot_history, {"a": w.robot_goal}, model="no-such-model")
    with pytest.raises(InvalidRequest) as info:
        client.forecast(w.human_history, w.robot_history, {"far": w.robot_goal + 1000.0})
    assert info.value.field.startswith("candidates[0]") and info.value.http_status == 422


def test_an_error_says_its_grpc_status_and_the_client_reads_it(server, comad_window):
    """Over HTTP every error of the service names the status its gRPC API gives the same request, and
    the client takes its code from there: one taxonomy over both protocols, no HTTP-status table."""
    import grpc
    import httpx

    from benchmarks import payloads
    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
    from interact_client.http_transport import STATUS_HEADER, error_from_response

    bad_http = [payloads.forecast_document(2, model="no-such-model"), {**payloads.forecast_document(2), "human_history": [[0.0]]}]
    bad_grpc = [payloads.grpc_request(2), payloads.grpc_request(2)]
    bad_grpc[0].model = "no-such-model"
    del bad_grpc[1].human_history.data[:]
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        for document, message in zip(bad_http, bad_grpc):
            response = httpx.post(server.url + "/v1/forecast", json=document)
            with pytest.raises(grpc.RpcError) as failure:
                stub.Forecast(message, timeout=5)
            assert response.headers[STATUS_HEADER] == failure.value.code().name
            assert error_from_response(response).code == failure.value.code().name
    # a too-large body is the request's fault: not retried
    from server.config import Settings

    big = httpx.post(server.url + "/v1/forecast", content=b" " * (Settings().max_body_bytes + 1),
                     headers={"content-type": "application/json"})
    assert big.status_code == 413 and big.headers[STATUS_HEADER] == "INVALID_ARGUMENT"
    assert not error_from_response(big).retryable
    # the header decides, whatever the HTTP status says
    forged = httpx.Response(400, headers={STATUS_HEADER: "UNAVAILABLE"}, json={"error": "x"})
    assert error_from_response(forged).code == "UNAVAILABLE"


def test_async_client_runs_concurrent_forecasts(server, comad_window):
    w = comad_window

    async def main():
        async with AsyncForecastClient.http(server.url) as client:
            assert (await client.health()).ready
            assert {m.name for m in await client.models()} >= {"interact"}
            calls = [client.forecast(w.human_history, w.robot_history, {"g": w.robot_goal + 0.01 * k})
                     for k in range(8)]
            return await asyncio.gather(*calls)

    results = asyncio.run(main())
    assert len(results) == 8 and all(r.futures().shape == (1, 15, 9, 3) for r in results)


def test_unreachable_server_is_unavailable_and_health_says_so(comad_window):
    from tests.conftest import free_port

    url = f"http://127.0.0.1:{free_port()}"
    with ForecastClient.http(url, retry=RetryPolicy(max_attempts=3, initial_backoff_s=0.01)) as client:
        assert not client.health().live
        with pytest.raises(Unavailable):
            client.forecast(comad_window.human_history, comad_window.robot_history, {"a": comad_window.robot_goal})


# --- retries against real refusals ---------------------------------------------------------------


def test_real_overload_is_refused_then_absorbed_by_retries(comad_window):
    """One worker and no queue: concurrent requests are refused (503); with retries all succeed."""
    w = comad_window
    goals = {f"c{k}": w.robot_goal + 0.01 * k for k in range(64)}
    env = {"INTERACT_WORKERS": "1", "INTERACT_MAX_QUEUE": "0"}

    async def burst(url, retry):
        async with AsyncForecastClient.http(url, retry=retry) as client:
            calls = [client.forecast(w.human_history, w.robot_history, goals) for _ in range(24)]
            return await asyncio.gather(*calls, return_exceptions=True)

    with run_server(env=env) as srv:
        refused = asyncio.run(burst(srv.url, NO_RETRY))
        overloaded = [r for r in refused if isinstance(r, Overloaded)]
        assert overloaded, "24 concurrent requests on one worker without a queue should see a refusal"
        assert all(o.http_status == 503 and o.retry_after_s is not None for o in overloaded)
        patient = RetryPolicy(max_attempts=200, initial_backoff_s=0.005, max_backoff_s=0.05)
        answered = asyncio.run(burst(srv.url, patient))
    errors = [r for r in answered if isinstance(r, Exception)]
    assert not errors, errors[:3]
    assert max(r.attempts for r in answered) > 1


class _RefusingServer:
    """A real HTTP server on loopback: 503 + Retry-After `refusals` times, then a valid forecast."""

    def __init__(self, refusals: int, retry_after: str = "0.2"):
        self.refusals = refusals
        self.requests: list[dict] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append({"time": time.monotonic(), "headers": dict(self.headers), "body": body})
                if len(outer.requests) <= outer.refusals:
                    payload, status = b'{"error": "busy"}', 503
                else:
                    future = np.asarray(body["human_history"])[-1:].repeat(15, axis=0).tolist()
                    payload = json.dumps({
                        "model": "interact", "version": 1, "rate_hz": 15.0, "joints": [],
                        "forecasts": [{"id": c["id"], "human_future": future, "min_clearance_m": 0.5,
                                       "min_clearance_time_s": 1.0} for c in body["candidates"]],
                        "ranking": [c["id"] for c in body["candidates"]],
                        "timing_ms": {"queue": 0.0, "compute": 1.0, "total": 1.0},
                    }).encode()
                    status = 200
                self.send_response(status)
                if status == 503:
                    self.send_header("Retry-After", retry_after)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


def test_retries_503_twice_honouring_retry_after_and_sends_the_token(comad_window):
    w = comad_window
    with _RefusingServer(refusals=2, retry_after="0.2") as fake:
        policy = RetryPolicy(max_attempts=5, initial_backoff_s=0.001, jitter=0.0)
        with ForecastClient.http(fake.url, token="s3cret", retry=policy) as client:
            result = client.forecast(w.human_history, w.robot_history, {"goal": w.robot_goal})
    assert result.attempts == 3 and result.ids == ("goal",)
    gaps = np.diff([r["time"] for r in fake.requests])
    assert np.all(gaps >= 0.19), f"Retry-After 0.2 s not honoured: {gaps}"
    assert all(r["headers"].get("Authorization") == "Bearer s3cret" for r in fake.requests)


def test_retries_stop_at_the_deadline(comad_window):
    w = comad_window
    with _RefusingServer(refusals=100, retry_after="0.1") as fake:
        with ForecastClient.http(fake.url, retry=RetryPolicy(max_attempts=100)) as client:
            with pytest.raises((DeadlineExceeded, Unavailable)):
                client.forecast(w.human_history, w.robot_history, {"goal": w.robot_goal}, deadline_s=0.35)
    assert 2 <= len(fake.requests) <= 5
    assert all(0 < r["body"]["deadline_ms"] <= 350 for r in fake.requests)
    left = [r["body"]["deadline_ms"] for r in fake.requests]
    assert left == sorted(left, reverse=True) and len(set(left)) == len(left)  # each retry has only what is left
