"""Hostile input on every surface, property-based (``benchmarks/campaign_hostile.py`` at CI size).

gRPC: messages for every unary RPC built from the proto descriptors and damaged on the wire;
StreamForecast calls with random interleavings of observations, candidate sets, settings and bad
messages. HTTP: bodies outside the schema (deep nesting, huge numbers and exponents, long strings,
invalid UTF-8, duplicate keys, wrong content types, chunked, truncated and slow bodies) on raw
sockets. Every case gets a documented status (no 5xx but 503/504, no UNKNOWN/INTERNAL); every
half-closed stream still forecasts a good second after whatever it was sent; afterwards the server
is back at its baseline (streams, requests, threads, memory) and forecasts bitwise as before. Also
the inputs each campaign found, and the JSON parser's depth bound itself.

``FUZZ_SCALE=10`` for ten times the cases."""

from __future__ import annotations

import os

import grpc
import httpx
import orjson
import pytest

pytest.importorskip("hypothesis")

from benchmarks import campaign_hostile as campaign  # noqa: E402
from benchmarks.payloads import forecast_body, forecast_document  # noqa: E402
from forecast_proto.inference import grpc_predict_v2_pb2 as kpb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from server.errors import MalformedBody  # noqa: E402
from server.http.wire import MAX_JSON_DEPTH, parse_json  # noqa: E402

SCALE = int(os.environ.get("FUZZ_SCALE", "1"))
STREAM = "/interact.v1.ForecastService/StreamForecast"
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def before(server, channel):
    """The server's threads, memory and a forecast before any hostile input (``server``, ``channel``:
    tests/conftest.py)."""
    campaign.reference_answers(server.url, channel)  # warm: lazily made threads exist before counting
    return campaign.baseline(server.process.pid, server.url, channel)


# --- gRPC ---------------------------------------------------------------------------------------------


def test_messages_for_every_rpc_get_a_proper_status(before, channel):
    tally = campaign.Tally()
    campaign.campaign_grpc(channel, tally, examples=400 * SCALE, seed=None)
    assert tally.failures == []
    statuses = tally.statuses["grpc"]
    assert tally.cases["grpc"] == 400 * SCALE
    # the cases reach both the refusals and real answers, not only the decoder
    assert statuses["INVALID_ARGUMENT"] > 0 and statuses["OK"] > 0, statuses


def test_random_streams_survive_and_forecast_afterwards(before, channel):
    tally = campaign.Tally()
    campaign.campaign_streams(channel, tally, examples=40 * SCALE, seed=None)
    assert tally.failures == []
    assert tally.statuses["stream"]["STREAM_STATUS_OK"] > 0
    assert sum(tally.statuses["stream-call"].values()) == 40 * SCALE


def _stream(channel, messages: list[bytes]) -> list:
    return [pb.StreamResponse.FromString(raw)
            for raw in channel.stream_stream(STREAM)(iter(messages), timeout=30)]


def _good_second(start: float) -> list[bytes]:
    return [m for m, _ in campaign.recovery(start - 20.0)]


def test_bytes_that_are_not_a_message_get_a_status_and_the_stream_goes_on(before, channel):
    # before: the whole stream ended with INVALID_ARGUMENT, losing its history
    good = _good_second(100.0)
    answers = _stream(channel, good[:8] + [b"\xff\xff\xff garbage"] + good[8:])
    bad = [a for a in answers if a.message_index == 8]
    assert [a.status.code for a in bad] == [pb.STREAM_STATUS_INVALID_ARGUMENT]
    assert "not a valid StreamRequest" in bad[0].status.message
    assert any(a.status.code == pb.STREAM_STATUS_OK and a.message_index == len(good) for a in answers)


def test_an_observation_with_seventy_axes_is_refused_by_field(before, channel):
    # before: numpy's reshape raised, the stream reader died and the call ended INTERNAL
    good = _good_second(100.0)
    odd = campaign.observation(100.5)
    odd.observation.human.CopyFrom(pb.Tensor(shape=[1] * 70, data=[0.5]))
    answers = _stream(channel, good[:9] + [odd.SerializeToString()] + good[9:])
    bad = [a for a in answers if a.message_index == 9]
    assert [(a.status.code, a.status.field) for a in bad] == [
        (pb.STREAM_STATUS_INVALID_ARGUMENT, "observation.human.shape")]
    assert "70 axes" in bad[0].status.message
    assert answers[-1].status.code == pb.STREAM_STATUS_OK


def test_a_burst_tensor_declaring_large_empty_axes_is_refused_by_field(before, channel):
    # before: explaining the wrong shape turned the empty [3930, 1852, 69, 0, 5916] tensor into nested
    # lists, one per row (500 million): the server grew past 20 GB and was killed
    good = _good_second(100.0)
    odd = campaign.burst([100.5, 100.51])
    odd.observations.human.CopyFrom(pb.Tensor(shape=[3930, 1852, 69, 0, 5916]))
    answers = _stream(channel, good[:9] + [odd.SerializeToString()] + good[9:])
    bad = [a for a in answers if a.message_index == 9]
    assert [(a.status.code, a.status.field) for a in bad] == [(pb.STREAM_STATUS_INVALID_ARGUMENT, "observations.human")]
    assert "expected 2 observations, got 3930" in bad[0].status.message
    assert answers[-1].status.code == pb.STREAM_STATUS_OK


def test_a_time_past_any_clock_in_seconds_does_not_hold_the_stream(before, channel):
    # before: a damaged observation at t = 6.9e16 s was taken, and every later observation in seconds
    # was older than it: the stream never forecast again (float64 cannot step by 1/15 s there either)
    good = _good_second(100.0)
    odd = campaign.observation(6.937240272474986e16)
    answers = _stream(channel, good[:9] + [odd.SerializeToString()] + good[9:])
    bad = [a for a in answers if a.message_index == 9]
    assert [(a.status.code, a.status.field) for a in bad] == [(pb.STREAM_STATUS_INVALID_ARGUMENT, "observation.t")]
    assert answers[-1].status.code == pb.STREAM_STATUS_OK


def test_a_forecast_tensor_declaring_large_empty_axes_is_invalid_argument(before, channel):
    request = campaign.valid_forecast()
    request.human_history.CopyFrom(pb.Tensor(shape=[3930, 1852, 0, 69]))
    with pytest.raises(grpc.RpcError) as error:
        channel.unary_unary("/interact.v1.ForecastService/Forecast")(request.SerializeToString(), timeout=10)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert error.value.details() == "human_history: expected 15 frames, got 3930"


@pytest.mark.parametrize("shape", [[2**40, 2**40], [2**32, 2**32], [0, 2**62], [1] * 70])
def test_kserve_shapes_past_any_tensor_are_invalid_argument(before, channel, shape):
    # before: np.prod wrapped at 64 bits (or numpy refused the rank): INTERNAL
    request = kpb.ModelInferRequest(model_name="interact", raw_input_contents=[b""])
    request.inputs.add(name="human_history", datatype="FP32", shape=shape)
    with pytest.raises(grpc.RpcError) as error:
        channel.unary_unary("/inference.GRPCInferenceService/ModelInfer")(request.SerializeToString(), timeout=10)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert dict(error.value.trailing_metadata())["interact-field"] == "inputs.human_history.shape"


def test_forecast_tensor_shapes_past_any_tensor_are_invalid_argument(before, channel):
    request = campaign.valid_forecast()
    request.human_history.CopyFrom(pb.Tensor(shape=[1] * 70, data=[0.5]))
    with pytest.raises(grpc.RpcError) as error:
        channel.unary_unary("/interact.v1.ForecastService/Forecast")(request.SerializeToString(), timeout=10)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert error.value.details() == "human_history.shape: has 70 axes; at most 16"


# --- HTTP ---------------------------------------------------------------------------------------------


def test_bodies_outside_the_schema_get_documented_statuses(server, before):
    tally = campaign.Tally()
    campaign.campaign_http(server.port, tally, examples=150 * SCALE, seed=None)
    assert tally.failures == []
    statuses = tally.statuses["http"]
    assert sum(statuses.values()) == 150 * SCALE
    assert statuses["400"] > 0 and statuses["422"] > 0, statuses


@pytest.mark.parametrize("path, depth", [("/v1/forecast", 100_000), ("/v2/models/interact/infer", 100_000),
                                         ("/v2/repository/index", 5_000)])  # its bodies are small
def test_deeply_nested_arrays_are_a_400_naming_the_body(server, before, path, depth):
    # before: 500 and a RecursionError (orjson refused the depth, the fallback parser overflowed)
    response = httpx.post(server.url + path, content=b"[" * depth + b"]" * depth, headers=JSON, timeout=30)
    assert response.status_code == 400
    assert response.json() == {
        "error": f"body: nests arrays and objects more than {MAX_JSON_DEPTH} levels deep", "code": "malformed_body",
        "field": "body", "reason": f"nests arrays and objects more than {MAX_JSON_DEPTH} levels deep"}


def test_nesting_inside_a_valid_request_is_refused_too(server, before):
    body = forecast_body(2).replace(b'"keypoints":', b'"keypoints":' + b"[" * 40 + b"]" * 40 + b',"x":', 1)
    response = httpx.post(server.url + "/v1/forecast", content=body, headers=JSON, timeout=30)
    assert (response.status_code, response.json()["field"]) == (400, "body")


def test_a_lone_surrogate_escape_is_a_400(server, before):
    # before: accepted by the fallback parser, and the answer echoing the id failed to encode: 500
    body = forecast_body(2).replace(b'"c0"', b'"c\\ud800"')
    response = httpx.post(server.url + "/v1/forecast", content=body, headers=JSON, timeout=30)
    assert response.status_code == 400
    assert "lone UTF-16 surrogate" in response.json()["reason"]


@pytest.mark.parametrize("datatype", [["FP32"], {"a": 1}])
def test_a_kserve_datatype_that_is_not_a_string_is_a_422(server, before, datatype):
    # before: a list or object as the datatype was unhashable: 500
    document = {"inputs": [{"name": "human_history", "shape": [1], "datatype": datatype, "data": [1]}]}
    response = httpx.post(server.url + "/v2/models/interact/infer", content=orjson.dumps(document), headers=JSON)
    assert (response.status_code, response.json()["field"]) == (422, "inputs.human_history.datatype")


@pytest.mark.parametrize("shape, reason", [([0] * 80, "has 80 axes; at most 16"),
                                           ([0, 2**40], "[0, 1099511627776] is too large: at most 4194304 values")])
def test_a_kserve_shape_past_any_tensor_is_a_422(server, before, shape, reason):
    # before: numpy refused to reshape an empty array to 80 axes: 500
    document = {"inputs": [{"name": "human_history", "shape": shape, "datatype": "FP32", "data": []}]}
    response = httpx.post(server.url + "/v2/models/interact/infer", content=orjson.dumps(document), headers=JSON)
    assert response.status_code == 422
    assert (response.json()["field"], response.json()["reason"]) == ("inputs.human_history.shape", reason)


def _refusal(body: bytes) -> str | None:
    try:
        parse_json(body)
    except MalformedBody as error:
        return error.reason
    return None


@pytest.mark.parametrize("kind", ["arrays", "objects", "mixed"])
def test_the_depth_bound_is_exact(kind):
    assert _refusal(campaign._nest(MAX_JSON_DEPTH, kind)) is None
    assert "levels deep" in _refusal(campaign._nest(MAX_JSON_DEPTH + 2, kind))


def test_brackets_inside_strings_do_not_count():
    deep_text = "[" * 100 + "]]]]" + "{" * 50
    document = {"a": [deep_text, {"b": deep_text + '\\"'}], "c": "\\\\" + deep_text}
    assert parse_json(orjson.dumps(document)) == document
    assert _refusal(orjson.dumps([[["]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]"]]]) + b"[" * 40) is not None


def test_nan_and_infinity_still_reach_the_validators_within_the_bound():
    document = parse_json(b'{"deadline_ms": NaN, "x": [[[Infinity]]]}')
    assert document["x"] == [[[float("inf")]]]
    assert "levels deep" in _refusal(b"[" * 40 + b"NaN" + b"]" * 40)


def test_back_to_baseline_and_the_same_forecast(server, channel, before):
    left = campaign.settle(server.process.pid, server.url, channel, before)
    after = left.pop("_after")
    assert left == {}, after
    assert "Traceback" not in server.logs()
    assert httpx.post(server.url + "/v1/forecast", json=forecast_document(2)).status_code == 200
