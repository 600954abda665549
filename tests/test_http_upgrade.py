"""Requests that offer to switch to HTTP/2 (``Upgrade: h2c``) are served as the HTTP/1.1 requests they are.

Java's ``HttpClient`` and Spring's ``RestClient`` make that offer on every cleartext request by default,
and ``curl --http2`` too. A server may ignore it (RFC 9110 section 7.8); httptools instead ended such a
request at its head, so ``/v1/forecast`` answered ``400 body: is empty`` to a body it had been sent,
and a body written after its head was read as the next request.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time

import orjson
import pytest

from benchmarks.payloads import forecast_body, http_request
from tests.helpers import http_answers

OFFER = {"Connection": "Upgrade, HTTP2-Settings", "Upgrade": "h2c", "HTTP2-Settings": "AAMAAABkAARAAAAAAAIAAAAA"}
BODY = forecast_body(3)


def chunked(body: bytes, size: int = 1000) -> bytes:
    pieces = [body[i: i + size] for i in range(0, len(body), size)]
    return b"".join(b"%x\r\n%s\r\n" % (len(p), p) for p in pieces) + b"0\r\n\r\n"


def chunked_request(path: str, body: bytes, headers: dict[str, str]) -> bytes:
    lines = [f"POST {path} HTTP/1.1", "Host: 127.0.0.1", "Content-Type: application/json", "Transfer-Encoding: chunked"]
    lines += [f"{name}: {value}" for name, value in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + chunked(body)


def exchange(server, writes: list[bytes], answers: int) -> list[tuple[int, bytes]]:
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        for data in writes:
            sock.sendall(data)
            time.sleep(0.02)  # each write its own read, as a client that writes the head first
        return http_answers(sock, answers)


def split_at_body(request: bytes) -> list[bytes]:
    end = request.index(b"\r\n\r\n") + 4
    return [request[:end], request[end:]]


@pytest.fixture(scope="module")
def plain(server) -> list:
    """The answer's forecasts to the same request without the offer."""
    ((status, body),) = exchange(server, [http_request("POST", "/v1/forecast", BODY)], 1)
    assert status == 200
    return orjson.loads(body)["forecasts"]


@pytest.mark.parametrize("framing", ["one write", "head, then body", "chunked", "chunked, head first"])
def test_a_forecast_offering_h2c_is_answered_as_without_the_offer(server, plain, framing):
    if framing.startswith("chunked"):
        request = chunked_request("/v1/forecast", BODY, OFFER)
    else:
        request = http_request("POST", "/v1/forecast", BODY, headers=OFFER)
    writes = [request] if framing in ("one write", "chunked") else split_at_body(request)
    # and the connection goes on: a second request, offering again, then a plain one
    writes += [http_request("POST", "/v1/forecast", BODY, headers=OFFER), http_request("GET", "/v2/health/ready")]
    answers = exchange(server, writes, 3)
    assert [status for status, _ in answers] == [200, 200, 200], answers
    assert orjson.loads(answers[0][1])["forecasts"] == plain
    assert orjson.loads(answers[1][1])["forecasts"] == plain
    assert orjson.loads(answers[2][1]) == {"ready": True}


def test_pipelined_requests_behind_an_offer_are_answered_in_order(server, plain):
    bad = http_request("POST", "/v1/forecast", b'{"human_history": [1', headers=OFFER)
    data = http_request("POST", "/v1/forecast", BODY, headers=OFFER) + bad + http_request("GET", "/v2/health/live")
    answers = exchange(server, [data], 3)
    assert [status for status, _ in answers] == [200, 400, 200], answers
    assert orjson.loads(answers[0][1])["forecasts"] == plain
    assert orjson.loads(answers[1][1])["field"] == "body"  # its own (truncated) body, not an empty one


def test_a_thousand_offers_in_one_write_are_all_answered(server):
    # each is parsed again by a parser of its own: in turn, not one call inside another (that ran past
    # Python's recursion limit and reset the connection)
    offer = http_request("GET", "/v2/health/live", headers={"Connection": "Upgrade", "Upgrade": "h2c"})
    answers = exchange(server, [offer * 1000], 1000)
    assert [status for status, _ in answers] == [200] * 1000


@pytest.mark.skipif(shutil.which("curl") is None, reason="needs curl")
def test_curl_http2_gets_its_forecast(server, plain):
    answer = subprocess.run(
        ["curl", "-s", "--http2", "-X", "POST", "-H", "content-type: application/json", "--data-binary", "@-",
         f"http://127.0.0.1:{server.port}/v1/forecast"],
        input=BODY, capture_output=True, timeout=30, check=True,
    ).stdout
    assert orjson.loads(answer)["forecasts"] == plain
