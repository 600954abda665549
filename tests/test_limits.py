"""Limits, each configured and each answered properly: body size, candidates, streams, gRPC message
size, request head size and time, body time, requests in progress."""

from __future__ import annotations

import asyncio
import gzip
import socket
import threading
import time

import grpc
import httpx
import orjson
import pytest

from benchmarks.payloads import forecast_body, forecast_document, http_request
from benchmarks.reliability_harness import proc_stats
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import metric, run_server, wait_until
from tests.helpers import http_answers

ENV = {
    "INTERACT_MAX_BODY_BYTES": str(256 * 1024),
    "INTERACT_MAX_CANDIDATES": "16",
    "INTERACT_MAX_STREAMS": "2",
    "INTERACT_HTTP_MAX_HEADER_BYTES": "8192",
    "INTERACT_HTTP_HEADER_TIMEOUT_S": "0.5",
    "INTERACT_HTTP_BODY_TIMEOUT_S": "0.5",
    "INTERACT_MAX_INFLIGHT": "2",
}


@pytest.fixture(scope="module")
def server():
    with run_server(env=ENV) as srv:
        yield srv


def raw(server, data: bytes, wait: float = 5.0) -> bytes:
    with socket.create_connection(("127.0.0.1", server.port), timeout=wait) as sock:
        sock.sendall(data)
        chunks = []
        try:
            while chunk := sock.recv(65536):
                chunks.append(chunk)
        except (ConnectionResetError, socket.timeout):
            pass
        return b"".join(chunks)


def test_body_size(server):
    big = b"[" + b"0.0," * 100_000 + b"0.0]"
    response = httpx.post(server.url + "/v1/forecast", content=big, headers={"content-type": "application/json"})
    assert response.status_code == 413 and response.json()["code"] == "payload_too_large"

    def chunks():
        for _ in range(100):
            yield b"0" * 4096

    chunked = httpx.post(server.url + "/v1/forecast", content=chunks(), headers={"content-type": "application/json"})
    assert chunked.status_code == 413
    bomb = gzip.compress(b" " * (20 * 1024 * 1024))  # 20 kB that inflate to 20 MB
    response = httpx.post(server.url + "/v1/forecast", content=bomb,
                          headers={"content-type": "application/json", "content-encoding": "gzip"})
    assert response.status_code == 413 and len(bomb) < 256 * 1024


def test_candidate_count(server):
    response = httpx.post(server.url + "/v1/forecast", json=forecast_document(17), timeout=10)
    assert response.status_code == 422 and "at most 16" in response.json()["reason"]
    assert httpx.post(server.url + "/v1/forecast", json=forecast_document(16), timeout=10).status_code == 200


def test_stream_count(server):
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        release = threading.Event()

        def endless():
            yield pb.StreamRequest(settings=pb.StreamSettings())
            release.wait(10)

        open_streams = [stub.StreamForecast(endless(), timeout=10) for _ in range(2)]
        wait_until(lambda: metric(server, "interact_grpc_open_streams") == 2, what="the two streams never opened")
        with pytest.raises(grpc.RpcError) as error:
            list(stub.StreamForecast(iter([pb.StreamRequest()]), timeout=10))
        assert error.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        release.set()
        for call in open_streams:
            call.cancel()


def test_request_head_size(server):
    answer = raw(server, b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 20_000 + b"\r\n\r\n")
    assert answer.startswith(b"HTTP/1.1 431")
    answer = raw(server, b"GET /v2/health/live?" + b"q" * 20_000 + b" HTTP/1.1\r\nHost: x\r\n\r\n")
    assert answer.startswith(b"HTTP/1.1 431")
    many = b"".join(b"X-%d: y\r\n" % i for i in range(5000))
    assert raw(server, b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\n" + many + b"\r\n").startswith(b"HTTP/1.1 431")
    assert raw(server, b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").startswith(
        b"HTTP/1.1 200")


def test_a_huge_head_is_not_buffered(server):
    before = proc_stats(server.process.pid)["rss_kb"]
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        answer = b""
        try:
            sock.sendall(b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\nX-Big: ")
            for _ in range(400):  # 20 MB of one header value, 50 kB at a time
                sock.sendall(b"a" * 50_000)
        except (BrokenPipeError, ConnectionResetError):
            pass
        try:
            answer = sock.recv(100)
        except ConnectionResetError:
            pass
    assert answer == b"" or answer.startswith(b"HTTP/1.1 431")
    assert proc_stats(server.process.pid)["rss_kb"] < before + 4096  # not 20 MB more


def test_request_head_time(server):
    started = time.monotonic()
    answer = raw(server, b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\n", wait=10)  # never finishes the head
    assert answer.startswith(b"HTTP/1.1 408") and time.monotonic() - started < 5
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:  # sends nothing at all
        assert sock.recv(100).startswith(b"HTTP/1.1 408")


def test_body_time_and_slow_senders_hold_no_slot(server):
    async def scenario():
        slow = []
        for _ in range(6):  # more stalled senders than max_inflight=2
            reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
            head = http_request("POST", "/v1/forecast", b"").replace(b"Content-Length: 0", b"Content-Length: 5000")
            writer.write(head + b'{"human_history": [')
            slow.append((reader, writer))
        await asyncio.sleep(0.1)
        async with httpx.AsyncClient(base_url=server.url, timeout=10) as client:
            ok = await client.post("/v1/forecast", content=forecast_body(2), headers={"content-type": "application/json"})
        answers = []
        for reader, _ in slow:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 5)
            length = int(head.lower().split(b"content-length: ")[1].split(b"\r\n")[0])
            answers.append(head + await asyncio.wait_for(reader.readexactly(length), 5))
        for _, writer in slow:
            writer.close()
        return ok, answers

    ok, answers = asyncio.run(scenario())
    assert ok.status_code == 200, ok.text  # the stalled ones held no in-progress slot
    for answer in answers:
        assert answer.startswith(b"HTTP/1.1 408") and b"body did not arrive in time" in answer, answer[:300]


@pytest.mark.parametrize("piece", [None, 997])
def test_pipelined_requests_are_answered_in_order(server, piece):
    # HTTP/1.1 lets a client write its next requests before the answers come; the guarded protocol's
    # head and body timers must not lose or reorder them, in one write or in pieces that cut across
    # heads and bodies, and the connection stays open for the next request after the head timeout.
    requests = [
        http_request("POST", "/v1/forecast", forecast_body(8)),
        http_request("POST", "/v1/forecast", b'{"human_history": [1, 2'),
        http_request("GET", "/v2/health/ready"),
        http_request("POST", "/v1/forecast", forecast_body(3)),
    ]
    data = b"".join(requests)
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        for start in range(0, len(data), piece or len(data)):
            sock.sendall(data[start: start + (piece or len(data))])
        answers = http_answers(sock, len(requests))
        time.sleep(0.6)  # past the 0.5 s head timeout, idle between requests
        sock.sendall(requests[0])
        answers += http_answers(sock, 1)
    assert [status for status, _ in answers] == [200, 400, 200, 200, 200]
    assert [len(orjson.loads(body)["forecasts"]) for status, body in answers if b"forecasts" in body] == [8, 3, 8]
    assert orjson.loads(answers[1][1])["field"] == "body"
    assert orjson.loads(answers[2][1]) == {"ready": True}


def test_a_request_offering_h2c_keeps_the_body_time_limit(server):
    # its head is parsed a second time, without the offer (server.http.protocol): the body's clock
    # still runs from the head, and the route waiting for the body is told it is gone
    started = time.monotonic()
    answer = raw(server, b"POST /v1/forecast HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                         b"Content-Length: 100\r\nConnection: Upgrade, HTTP2-Settings\r\nUpgrade: h2c\r\n"
                         b"HTTP2-Settings: AAMAAABkAARAAAAAAAIAAAAA\r\n\r\n[1,", wait=10)
    assert answer.startswith(b"HTTP/1.1 408") and b"body did not arrive in time" in answer, answer[:300]
    assert time.monotonic() - started < 5


def test_requests_in_progress_bound(server):
    async def burst():
        async with httpx.AsyncClient(base_url=server.url, timeout=30,
                                     limits=httpx.Limits(max_connections=24)) as client:
            body = orjson.dumps(forecast_document(16))
            return await asyncio.gather(*(client.post("/v1/forecast", content=body,
                                                      headers={"content-type": "application/json"})
                                          for _ in range(24)))

    responses = asyncio.run(burst())
    statuses = [r.status_code for r in responses]
    assert set(statuses) <= {200, 503} and 503 in statuses and 200 in statuses, statuses
    assert all(r.json()["code"] == "overloaded" for r in responses if r.status_code == 503)


def test_open_grpc_calls_are_bounded_by_grpc_itself(server):
    # max_streams 2 + max_inflight 2 + 16: past 20 open calls gRPC refuses before any of our code runs
    from benchmarks.payloads import grpc_request

    async def burst():
        async with grpc.aio.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
            stub = pb_grpc.ForecastServiceStub(channel)
            request = grpc_request(16)
            return await asyncio.gather(*(stub.Forecast(request, timeout=20) for _ in range(100)),
                                        return_exceptions=True)

    results = asyncio.run(burst())
    outcomes = {"OK" if not isinstance(r, grpc.aio.AioRpcError) else r.code().name for r in results}
    assert outcomes <= {"OK", "RESOURCE_EXHAUSTED", "UNAVAILABLE"}, outcomes
    assert "OK" in outcomes and outcomes - {"OK"}
    for r in results:
        if isinstance(r, grpc.aio.AioRpcError) and r.code() is grpc.StatusCode.UNAVAILABLE:
            assert "RST_STREAM" in r.details()  # HTTP/2 refused the stream: nothing was started


def test_grpc_message_size_follows_the_body_limit(server):
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        big = pb.ForecastRequest(candidates=[pb.Candidate(id="x" * 1000)] * 300)
        with pytest.raises(grpc.RpcError) as error:
            pb_grpc.ForecastServiceStub(channel).Forecast(big, timeout=10)
        assert error.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
