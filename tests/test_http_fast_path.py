"""The inference paths served past the router are exactly the ones the router would match, and
everything else still reaches the app (404s, 405s, other routes)."""

from __future__ import annotations

import httpx
import pytest

from benchmarks import payloads
from server.http.fast_path import handler_for
from server.http.routers import forecast


@pytest.mark.parametrize("path", ["/v1/forecast", "/v2/models/interact/infer", "/v2/models/interact/versions/1/infer",
                                  "/v2/models/a%20b/infer"])
def test_inference_paths_have_a_handler(path):
    assert handler_for(path) is not None


@pytest.mark.parametrize("path", ["/v1/forecast/", "/v2/models//infer", "/v2/models/a/b/infer",
                                  "/v2/models/a/versions//infer", "/v2/models/a/infer/x", "/v2/models/infer",
                                  "/v2/health/ready", "/v1/forecasts"])
def test_other_paths_go_to_the_app(path):
    assert handler_for(path) is None


def test_forecast_path_is_the_route_handler():
    assert handler_for("/v1/forecast") is forecast.forecast


def test_fast_path_answers_and_the_app_still_refuses_the_rest(server):
    body, header = payloads.kserve_binary_body(2)
    for path in ("/v2/models/interact/infer", "/v2/models/interact/versions/1/infer"):
        response = httpx.post(server.url + path, content=body, timeout=10,
                              headers={payloads.HEADER_LENGTH: str(header), "content-type": "application/octet-stream"})
        assert response.status_code == 200, response.text
    unknown = httpx.post(server.url + "/v2/models/nope/infer", content=body, timeout=10,
                         headers={payloads.HEADER_LENGTH: str(header)})
    assert unknown.status_code == 404 and unknown.json()["code"] == "model_not_found"
    assert httpx.get(server.url + "/v2/models/interact/infer", timeout=10).status_code == 405
    assert httpx.post(server.url + "/v2/models/a/b/infer", content=b"{}", timeout=10).status_code == 404
    assert httpx.post(server.url + "/v1/forecast", content=payloads.forecast_body(2), timeout=10).status_code == 200
