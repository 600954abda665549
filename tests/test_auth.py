"""Bearer tokens on HTTP and gRPC: who gets in, who does not, and that a refusal tells nothing.

One server with two tokens from the environment and two from a file; the client library is used as
a planner would use it, with and without its ``token``.
"""

from __future__ import annotations

import hmac
import sys
import time
from pathlib import Path

import grpc
import httpx
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from server.auth import OpenPaths, TokenSet, bearer_token, open_grpc_services
from server.config import Settings
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import run_server, still_document, still_grpc_request

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "clients" / "python"))

from interact_client import ForecastClient, KeypointCandidate  # noqa: E402
from interact_client.errors import Unauthenticated  # noqa: E402

ENV_TOKENS = ("env-token-one", "env-token-two")
FILE_TOKENS = ("file-token-one", "file-token-two")


@pytest.fixture(scope="module")
def token_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("auth") / "tokens"
    path.write_text("# planners\n" + "\n".join(FILE_TOKENS) + "\n\n")
    return path


@pytest.fixture(scope="module")
def server(token_file):
    env = {"INTERACT_AUTH_TOKENS": ",".join(ENV_TOKENS), "INTERACT_AUTH_TOKEN_FILE": str(token_file)}
    with run_server(env=env) as srv:
        yield srv


# --- HTTP ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "headers",
    [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {ENV_TOKENS[0]}"},
     {"Authorization": "Bearer"}, {"Authorization": f"Bearer {ENV_TOKENS[0]}x"},
     {"Authorization": f"Bearer {ENV_TOKENS[0][:-1]}"}],
    ids=["missing", "wrong", "basic", "empty", "longer", "prefix"],
)
def test_http_refuses_without_a_valid_token_and_says_nothing_more(server, headers):
    for method, path, kwargs in (("POST", "/v1/forecast", {"json": still_document()}), ("GET", "/v1/models", {}),
                                 ("POST", "/v2/repository/index", {}), ("GET", "/openapi.json", {})):
        response = httpx.request(method, server.url + path, headers=headers, timeout=10, **kwargs)
        assert response.status_code == 401, (path, response.text)
        assert response.headers["www-authenticate"].startswith("Bearer")
        assert response.json() == {"error": "unauthenticated", "code": "unauthenticated"}
        assert response.headers["x-request-id"]


@pytest.mark.parametrize("token", ENV_TOKENS + FILE_TOKENS)
def test_http_accepts_every_configured_token(server, token):
    headers = {"Authorization": f"Bearer {token}"}
    response = httpx.post(server.url + "/v1/forecast", json=still_document(), headers=headers, timeout=10)
    assert response.status_code == 200, response.text
    lower = {"authorization": f"bearer {token}"}  # the scheme is case-insensitive (RFC 7235)
    assert httpx.get(server.url + "/v1/models", headers=lower, timeout=10).status_code == 200


def test_health_and_metrics_are_open(server):
    for path in ("/v2/health/live", "/v2/health/ready", "/metrics"):
        assert httpx.get(server.url + path, timeout=10).status_code == 200, path
    metrics = httpx.get(server.url + "/metrics", timeout=10).text
    assert 'interact_auth_failures_total{protocol="http"}' in metrics


def test_the_client_library_sends_its_token_over_http(server, comad_window):
    w = comad_window
    with ForecastClient.http(server.url, token=FILE_TOKENS[1], timeout_s=10) as client:
        result = client.forecast(w.human_history, w.robot_history, [KeypointCandidate("g", w.robot_goal)])
        assert result.ids == ("g",)
    with ForecastClient.http(server.url, timeout_s=10) as anonymous:
        with pytest.raises(Unauthenticated):
            anonymous.forecast(w.human_history, w.robot_history, [KeypointCandidate("g", w.robot_goal)])


# --- gRPC ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def channel(server):
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as ch:
        yield ch


@pytest.mark.parametrize("metadata", [(), (("authorization", "Bearer wrong"),), (("authorization", ENV_TOKENS[0]),)],
                         ids=["missing", "wrong", "no-scheme"])
def test_grpc_refuses_without_a_valid_token(channel, metadata):
    stub = pb_grpc.ForecastServiceStub(channel)
    with pytest.raises(grpc.RpcError) as error:
        stub.Forecast(still_grpc_request(), metadata=metadata, timeout=10)
    assert error.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert error.value.details() == "unauthenticated"
    with pytest.raises(grpc.RpcError) as error:
        list(stub.StreamForecast(iter([pb.StreamRequest()]), metadata=metadata, timeout=10))
    assert error.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as error:
        stub.ListModels(pb.ListModelsRequest(), metadata=metadata, timeout=10)
    assert error.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as error:
        stub.ListRobots(pb.ListRobotsRequest(), metadata=metadata, timeout=10)
    assert error.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_grpc_accepts_tokens_and_health_is_open(channel):
    stub = pb_grpc.ForecastServiceStub(channel)
    for token in (ENV_TOKENS[1], FILE_TOKENS[0]):
        response = stub.Forecast(still_grpc_request(), metadata=(("authorization", f"Bearer {token}"),), timeout=10)
        assert response.forecasts[0].id == "a"
    robots = stub.ListRobots(pb.ListRobotsRequest(), metadata=(("authorization", f"Bearer {ENV_TOKENS[0]}"),), timeout=10)
    assert robots.default_robot == "fr3"
    health = health_pb2_grpc.HealthStub(channel)
    assert health.Check(health_pb2.HealthCheckRequest(), timeout=10).status == health_pb2.HealthCheckResponse.SERVING


def _grpc_auth_failures(server) -> float:
    metrics = httpx.get(server.url + "/metrics", timeout=10).text
    line = next(x for x in metrics.splitlines() if x.startswith('interact_auth_failures_total{protocol="grpc"}'))
    return float(line.split()[-1])


def test_grpc_judges_every_call_by_its_own_token_and_gives_it_its_own_id(server, channel):
    """The server keeps one wrapped handler per method and per verdict: calls that alternate between
    refused and accepted on one method each get their own verdict and their own request id, and every
    refusal is counted."""
    stub = pb_grpc.ForecastServiceStub(channel)
    refused_before = _grpc_auth_failures(server)
    for attempt in range(3):
        with pytest.raises(grpc.RpcError) as error:
            stub.Forecast.with_call(still_grpc_request(), metadata=(("x-request-id", f"refused-{attempt}"),), timeout=10)
        assert error.value.code() == grpc.StatusCode.UNAUTHENTICATED
        assert dict(error.value.trailing_metadata())["x-request-id"] == f"refused-{attempt}"
        response, call = stub.Forecast.with_call(
            still_grpc_request(), timeout=10,
            metadata=(("authorization", f"Bearer {ENV_TOKENS[attempt % 2]}"), ("x-request-id", f"accepted-{attempt}")))
        assert response.forecasts[0].id == "a"
        assert dict(call.trailing_metadata())["x-request-id"] == f"accepted-{attempt}"
    assert _grpc_auth_failures(server) == refused_before + 3


def test_the_client_library_sends_its_token_over_grpc(server, comad_window):
    w = comad_window
    target = f"127.0.0.1:{server.grpc_port}"
    with ForecastClient.grpc(target, token=ENV_TOKENS[0], timeout_s=10) as client:
        result = client.forecast(w.human_history, w.robot_history, [KeypointCandidate("g", w.robot_goal)])
        assert result.ids == ("g",)
        assert [m.name for m in client.models()]
    with ForecastClient.grpc(target, timeout_s=10) as anonymous:
        with pytest.raises(Unauthenticated):
            anonymous.forecast(w.human_history, w.robot_history, [KeypointCandidate("g", w.robot_goal)])


def test_token_file_is_reread_when_it_changes(server, token_file):
    headers = {"Authorization": "Bearer rotated-token"}
    assert httpx.get(server.url + "/v1/models", headers=headers, timeout=10).status_code == 401
    token_file.write_text("\n".join([FILE_TOKENS[0], "rotated-token"]) + "\n")
    end = time.monotonic() + 10
    while httpx.get(server.url + "/v1/models", headers=headers, timeout=10).status_code != 200:
        assert time.monotonic() < end, "the new token was not picked up"
        time.sleep(0.2)
    old = {"Authorization": f"Bearer {FILE_TOKENS[1]}"}
    assert httpx.get(server.url + "/v1/models", headers=old, timeout=10).status_code == 401
    env = {"Authorization": f"Bearer {ENV_TOKENS[0]}"}
    assert httpx.get(server.url + "/v1/models", headers=env, timeout=10).status_code == 200
    assert "token file" in server.logs() and "rotated-token" not in server.logs()


# --- units --------------------------------------------------------------------------------------------


def test_every_token_is_compared_every_time(monkeypatch):
    tokens = TokenSet(["a" * 8, "b" * 40, "c"])
    calls = []
    real = hmac.compare_digest

    def counting(a, b):
        calls.append((len(a), len(b)))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", counting)
    for presented in ("a" * 8, "nope", "c", "b" * 40):
        calls.clear()
        tokens.accepts(presented)
        # every known token compared, digests of one fixed length: no early exit, no length leak
        assert calls == [(32, 32)] * 3


def test_bearer_parsing_and_open_paths():
    assert bearer_token("Bearer abc") == b"abc" and bearer_token(b"bearer  abc ") == b"abc"
    assert bearer_token("Basic abc") is None and bearer_token("Bearer ") is None and bearer_token(None) is None
    open_paths = OpenPaths.from_setting("/v2/health/*, /metrics")
    assert "/v2/health/live" in open_paths and "/metrics" in open_paths
    assert "/metrics/x" not in open_paths and "/v1/forecast" not in open_paths and "/v2/healthz" not in open_paths
    assert open_grpc_services("grpc.health.v1.Health, ") == frozenset({"grpc.health.v1.Health"})
    assert not TokenSet([""]).enabled and TokenSet(["x"]).enabled


def test_a_missing_token_file_stops_the_start(tmp_path):
    with pytest.raises(ValueError, match="auth_token_file"):
        TokenSet(token_file=tmp_path / "absent")
    empty = tmp_path / "empty"
    empty.write_text("# nothing yet\n")
    assert TokenSet(token_file=empty).enabled and not TokenSet(token_file=empty).accepts("anything")


def test_help_does_not_print_tokens(capsys):
    env = {"INTERACT_AUTH_TOKENS": "very-secret-token"}
    with pytest.raises(SystemExit):
        Settings.from_args(["--help"], environ=env)
    out = capsys.readouterr().out
    assert "very-secret-token" not in out and "now set" in out
    assert "very-secret-token" not in repr(Settings.from_env(env))
