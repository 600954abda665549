"""The compact ``POST /v1/forecast`` answer (``Accept: application/octet-stream``) against a real server:
the same forecasts, bit for bit, and the same fields as the JSON answer, through the raw HTTP bytes and
through the client; errors stay JSON; anything but the opt-in gets JSON; the OpenAPI document says so."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "clients" / "python"))

from benchmarks.payloads import forecast_document  # noqa: E402
from interact_client import AsyncForecastClient, ForecastClient, InvalidRequest, KeypointCandidate, NotFound  # noqa: E402
from server.http.tensors import HEADER_LENGTH  # noqa: E402
from server.http.wire import accepts_octet_stream  # noqa: E402

OCTET_STREAM = "application/octet-stream"
FORECAST_SHAPE = (15, 9, 3)


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=10.0) as c:
        yield c


def answer_pair(http, document: dict) -> tuple[httpx.Response, httpx.Response]:
    """The same request answered as JSON and as the compact answer."""
    as_json = http.post("/v1/forecast", json=document, headers={"Accept": "application/json"})
    compact = http.post("/v1/forecast", json=document, headers={"Accept": OCTET_STREAM})
    assert as_json.status_code == 200 and compact.status_code == 200, (as_json.text, compact.content[:300])
    return as_json, compact


def split_compact(response: httpx.Response) -> tuple[dict, np.ndarray]:
    """The compact answer's JSON header and its forecasts, checking that the lengths add up."""
    assert response.headers["content-type"] == OCTET_STREAM
    length = int(response.headers[HEADER_LENGTH])
    header = json.loads(response.content[:length])
    layout = header["human_future"]
    assert layout["datatype"] == "FP32"
    assert len(response.content) == length + 4 * int(np.prod(layout["shape"]))
    return header, np.frombuffer(response.content, "<f4", offset=length).reshape(layout["shape"])


def without_timing(document: dict) -> dict:
    return {key: value for key, value in document.items() if key != "timing_ms"}


@pytest.mark.parametrize("k", [1, 64])
def test_compact_answer_holds_the_json_answer(http, k):
    as_json, compact = answer_pair(http, forecast_document(k, safety_margin_m=0.2))
    document = as_json.json()
    header, futures = split_compact(compact)
    assert header["human_future"]["shape"] == [k, *FORECAST_SHAPE] and futures.shape == (k, *FORECAST_SHAPE)
    json_futures = np.asarray([f.pop("human_future") for f in document["forecasts"]], np.float64)
    assert json_futures.astype(np.float32).tobytes() == futures.tobytes()
    assert header.pop("human_future") and without_timing(header) == without_timing(document)
    assert set(header["timing_ms"]) == set(document["timing_ms"]) == {"queue", "compute", "total"}
    assert len(compact.content) < len(as_json.content) / 2


@pytest.mark.parametrize("k", [1, 64])
def test_the_client_decodes_the_compact_answer_to_the_same_result(server, k):
    scene = forecast_document(k)
    history = np.asarray(scene["robot_history"]["keypoints"])
    candidates = [KeypointCandidate(c["id"], c["keypoints"]) for c in scene["candidates"]]
    with ForecastClient.http(server.url) as plain, ForecastClient.http(server.url, compact=True) as compact:
        expected = plain.forecast(scene["human_history"], history, candidates, safety_margin_m=0.2)
        got = compact.forecast(scene["human_history"], history, candidates, safety_margin_m=0.2)
    assert got.futures().dtype == np.float32 and got.futures().shape == (k, *FORECAST_SHAPE)
    assert got.futures().tobytes() == expected.futures().astype(np.float32).tobytes()
    assert got.futures().flags.writeable
    for field in ("model", "version", "rate_hz", "joints", "ranking", "robot", "ids"):
        assert getattr(got, field) == getattr(expected, field)
    for ours, theirs in zip(got.forecasts, expected.forecasts):
        assert (ours.min_clearance_m, ours.min_clearance_time_s, ours.arm_min_clearance_m, ours.unsafe) == \
            (theirs.min_clearance_m, theirs.min_clearance_time_s, theirs.arm_min_clearance_m, theirs.unsafe)


def test_the_async_client_asks_for_the_compact_answer(server):
    scene = forecast_document(8)
    candidates = [KeypointCandidate(c["id"], c["keypoints"]) for c in scene["candidates"]]

    async def call():
        async with AsyncForecastClient.http(server.url, compact=True) as client:
            return await client.forecast(scene["human_history"], scene["robot_history"]["keypoints"], candidates)

    result = asyncio.run(call())
    assert result.futures().dtype == np.float32 and result.futures().shape == (8, *FORECAST_SHAPE)


def test_errors_stay_json_when_the_compact_answer_is_asked_for(http, server):
    refused = http.post("/v1/forecast", json={"human_history": []}, headers={"Accept": OCTET_STREAM})
    assert refused.status_code == 422 and refused.headers["content-type"] == "application/json"
    assert refused.headers["Interact-Status"] == "INVALID_ARGUMENT" and HEADER_LENGTH not in refused.headers
    assert {"error", "code", "field", "reason"} <= set(refused.json())
    unknown = http.post("/v1/forecast", json=forecast_document(1, model="nope"), headers={"Accept": OCTET_STREAM})
    assert unknown.status_code == 404 and unknown.headers["Interact-Status"] == "NOT_FOUND"
    assert unknown.json()["code"] and "nope" in unknown.json()["error"]
    with ForecastClient.http(server.url, compact=True) as client, pytest.raises(NotFound):
        client.forecast(np.zeros((15, 9, 3)), np.zeros((15, 2, 3)), {"a": np.zeros((2, 3))}, model="nope")
    with ForecastClient.http(server.url, compact=True) as client, pytest.raises(InvalidRequest):
        client.forecast(np.zeros((15, 9, 3)), np.zeros((15, 2, 3)), {"a": np.full((2, 3), 1e6)})


@pytest.mark.parametrize("accept", [None, "application/json", "*/*", "application/*", f"{OCTET_STREAM};q=0"])
def test_anything_but_the_opt_in_gets_json(server, accept):
    with httpx.Client(base_url=server.url, timeout=10.0) as http:
        del http.headers["accept"]  # httpx sends */* unless told otherwise
        headers = {} if accept is None else {"Accept": accept}
        answer = http.post("/v1/forecast", json=forecast_document(2), headers=headers)
    assert answer.status_code == 200 and answer.headers["content-type"] == "application/json"
    assert HEADER_LENGTH not in answer.headers and len(answer.json()["forecasts"][1]["human_future"]) == 15


@pytest.mark.parametrize("accept, compact", [
    (None, False), ("", False), ("*/*", False), ("application/json", False), ("text/html, */*;q=0.8", False),
    (OCTET_STREAM, True), ("Application/Octet-Stream", True), (f"application/json, {OCTET_STREAM}", True),
    (f"{OCTET_STREAM};q=0.5, application/json", True), (f"{OCTET_STREAM}; q=0", False),
    (f"{OCTET_STREAM};q=0.0", False), (f"{OCTET_STREAM};q=x", False), ("application/octet-streamish", False),
])
def test_the_opt_in_is_the_media_type_with_a_positive_quality(accept, compact):
    assert accepts_octet_stream(accept) is compact


def test_openapi_documents_the_compact_answer(http):
    document = http.get("/openapi.json").json()
    answer = document["paths"]["/v1/forecast"]["post"]["responses"]["200"]
    assert answer["content"]["application/json"]["schema"]["$ref"] == "#/components/schemas/ForecastResponse"
    compact = answer["content"][OCTET_STREAM]["schema"]
    assert compact["format"] == "binary"
    assert all(word in compact["description"] for word in (HEADER_LENGTH, "float32", "[K, H, J, 3]", "FP32"))
