"""Hostile bytes on gRPC: garbage, truncated and bit-flipped protobuf through a generic channel (identity
serializers), oversized messages, and streams cut short or cancelled. The server answers each with a
proper status (never UNKNOWN or INTERNAL), keeps no state from it, and goes on serving."""

from __future__ import annotations

import os
import threading
import time

import grpc
import numpy as np
import pytest

pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from benchmarks.payloads import grpc_request  # noqa: E402
from benchmarks.reliability_harness import metric_sum, scrape  # noqa: E402
from forecast_proto.inference import grpc_predict_v2_pb2 as kpb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from tests.conftest import run_server  # noqa: E402

MAX_RECEIVE = 256 * 1024
METHODS = (
    "/interact.v1.ForecastService/Forecast",
    "/interact.v1.ForecastService/ListModels",
    "/interact.v1.ForecastService/GetModel",
    "/interact.v1.ForecastService/ListRobots",
    "/inference.GRPCInferenceService/ModelInfer",
    "/inference.GRPCInferenceService/ModelMetadata",
    "/inference.GRPCInferenceService/ModelReady",
    "/grpc.health.v1.Health/Check",
)
# What a malformed or wrong request may get; UNKNOWN and INTERNAL would be the server's fault.
FINE = {grpc.StatusCode.OK, grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.NOT_FOUND,
        grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.RESOURCE_EXHAUSTED, grpc.StatusCode.DEADLINE_EXCEEDED}
SCALE = int(os.environ.get("FUZZ_SCALE", "1"))  # FUZZ_SCALE=20 for the campaign size
FUZZ = settings(max_examples=120 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def server():
    with run_server(env={"INTERACT_GRPC_MAX_RECEIVE_BYTES": str(MAX_RECEIVE)}) as srv:
        yield srv


def raw_call(channel, method: str, payload: bytes) -> grpc.StatusCode:
    try:
        channel.unary_unary(method)(payload, timeout=10)
    except grpc.RpcError as error:
        assert error.code() in FINE, (method, payload[:40], error.code(), error.details())
        assert "Traceback" not in (error.details() or "") and "Exception" not in (error.details() or "")
        return error.code()
    return grpc.StatusCode.OK


VALID = {
    "/interact.v1.ForecastService/Forecast": grpc_request(4).SerializeToString(),
    "/inference.GRPCInferenceService/ModelInfer": kpb.ModelInferRequest(
        model_name="interact",
        inputs=[kpb.ModelInferRequest.InferInputTensor(name="human_history", datatype="FP32", shape=[1, 15, 9, 3])],
        raw_input_contents=[np.zeros((1, 15, 9, 3), np.float32).tobytes()],
    ).SerializeToString(),
}


@FUZZ
@given(method=st.sampled_from(METHODS), payload=st.binary(max_size=2048))
def test_garbage_bytes(channel, method, payload):
    raw_call(channel, method, payload)


@FUZZ
@given(method=st.sampled_from(sorted(VALID)), cut=st.floats(0.0, 1.0))
def test_truncated_messages(channel, method, cut):
    valid = VALID[method]
    raw_call(channel, method, valid[: int(len(valid) * cut)])


@FUZZ
@given(method=st.sampled_from(sorted(VALID)), flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 7)), max_size=8))
def test_bit_flips(channel, method, flips):
    data = bytearray(VALID[method])
    for where, bit in flips:
        data[min(int(where * len(data)), len(data) - 1)] ^= 1 << bit
    raw_call(channel, method, bytes(data))


def test_truncated_bytes_are_invalid_argument_and_counted(server, channel):
    before = metric_sum(scrape(server.url), "interact_requests_total", code="malformed_body", protocol="grpc")
    valid = VALID["/interact.v1.ForecastService/Forecast"]
    assert raw_call(channel, "/interact.v1.ForecastService/Forecast", valid[:-3]) == grpc.StatusCode.INVALID_ARGUMENT
    after = metric_sum(scrape(server.url), "interact_requests_total", code="malformed_body", protocol="grpc")
    assert after == before + 1


def test_client_text_in_a_field_path_is_escaped_in_metadata(channel):
    request = kpb.ModelInferRequest(
        model_name="interact",
        inputs=[kpb.ModelInferRequest.InferInputTensor(name="human\nhistory\u00fc", datatype="FP32", shape=[1])],
        raw_input_contents=[np.zeros(1, np.float32).tobytes()],
    )
    with pytest.raises(grpc.RpcError) as error:
        channel.unary_unary("/inference.GRPCInferenceService/ModelInfer")(request.SerializeToString(), timeout=10)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT, error.value.details()
    assert dict(error.value.trailing_metadata())["interact-field"] == "inputs.human\\nhistory\\xfc"


def test_oversized_messages_are_refused(channel):
    big = pb.ForecastRequest(candidates=[pb.Candidate(id="x" * 100)] * (MAX_RECEIVE // 100 + 10)).SerializeToString()
    assert len(big) > MAX_RECEIVE
    assert raw_call(channel, "/interact.v1.ForecastService/Forecast", big) == grpc.StatusCode.RESOURCE_EXHAUSTED
    stream = channel.stream_stream("/interact.v1.ForecastService/StreamForecast")
    with pytest.raises(grpc.RpcError) as error:
        list(stream(iter([big]), timeout=10))
    assert error.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED


def _observation(t: float) -> bytes:
    def tensor(a):
        return pb.Tensor(shape=a.shape, data=np.asarray(a, np.float32).ravel().tolist())

    return pb.StreamRequest(observation=pb.Observation(
        t=t, human=tensor(np.full((9, 3), 0.5)), robot_keypoints=tensor(np.zeros((2, 3))))).SerializeToString()


@FUZZ
@given(garbage=st.binary(min_size=1, max_size=256), at=st.integers(0, 5))
def test_streams_with_a_bad_message(channel, garbage, at):
    messages = [_observation(i / 15) for i in range(6)]
    messages.insert(at, garbage)
    stream = channel.stream_stream("/interact.v1.ForecastService/StreamForecast")
    try:
        for response in stream(iter(messages), timeout=10):
            pb.StreamResponse.FromString(response)
    except grpc.RpcError as error:
        assert error.code() in FINE, (error.code(), error.details())


def test_streams_cancelled_midway_leave_nothing_behind(server, channel):
    stream = channel.stream_stream("/interact.v1.ForecastService/StreamForecast")
    for n in range(30):
        release = threading.Event()

        def requests(n=n):
            for i in range(n % 7 + 1):
                yield _observation(i / 15)
            release.wait(5)

        call = stream(requests(), timeout=10)
        if n % 2:
            next(call)  # one answer (a status), then vanish
        call.cancel()
        release.set()
    end = time.monotonic() + 10
    while metric_sum(scrape(server.url), "interact_grpc_open_streams") != 0:
        assert time.monotonic() < end, "streams left open"
        time.sleep(0.05)


def test_still_serving_afterwards(server, channel):
    response = pb.ForecastResponse.FromString(
        channel.unary_unary("/interact.v1.ForecastService/Forecast")(VALID["/interact.v1.ForecastService/Forecast"],
                                                                     timeout=10))
    assert len(response.forecasts) == 4
    metrics = scrape(server.url)
    assert metric_sum(metrics, "interact_inflight_requests") == 0
    assert metric_sum(metrics, "interact_requests_total", code="internal") == 0
    assert "Traceback" not in server.logs()
