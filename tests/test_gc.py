"""Concurrent forecasts do not stop the server for garbage collection (``INTERACT_GC_THRESHOLD``).

A request's parsed JSON is a few hundred short-lived lists. At Python's default collector threshold
(700) sixteen requests in flight keep starting collections, each a pause of the event loop; at the
server's default none runs. Both servers get the same burst, counted by ``/metrics``."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from benchmarks import payloads
from tests.conftest import metric, run_server

BODY = payloads.forecast_body(k=8)
CLIENTS, CALLS = 16, 25


def collections_during_a_burst(server) -> float:
    """Young-generation collections while 16 clients send 25 forecasts each (after one round that
    leaves the server's lazily built state in place)."""

    def client(calls: int) -> None:
        with httpx.Client(base_url=server.url, timeout=60) as http:
            for _ in range(calls):
                answer = http.post("/v1/forecast", content=BODY, headers={"Content-Type": "application/json"})
                assert answer.status_code == 200, answer.text

    with ThreadPoolExecutor(CLIENTS) as pool:
        list(pool.map(client, [2] * CLIENTS))
        before = metric(server, "python_gc_collections_total", generation="0")
        list(pool.map(client, [CALLS] * CLIENTS))
    return metric(server, "python_gc_collections_total", generation="0") - before


@pytest.mark.parametrize(
    ("env", "most", "least"),
    [({}, 0, 0), ({"INTERACT_GC_THRESHOLD": "700"}, None, 10)],
    ids=["server default", "python default"],
)
def test_a_burst_of_concurrent_forecasts_runs_no_collection_at_the_default(env, most, least):
    with run_server(env=env) as server:
        collections = collections_during_a_burst(server)
    if most is not None:
        assert collections <= most
    assert collections >= least


def test_the_threshold_must_not_be_negative():
    from server.config import Settings

    with pytest.raises(ValueError, match="gc_threshold must be >= 0"):
        Settings.from_env({"INTERACT_GC_THRESHOLD": "-1"})
