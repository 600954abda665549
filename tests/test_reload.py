"""Hot reload: new versions go live under load with no failed request (explicit load calls), the store
is watched when ``model_control=poll``, and the admin calls are token-protected when auth is on."""

from __future__ import annotations

import shutil

import httpx

from benchmarks import reload_under_load
from benchmarks.payloads import forecast_document
from benchmarks.reliability_harness import add_version, copy_store, tamper_graph
from tests.conftest import metric, run_server, wait_until


def test_versions_go_live_and_leave_under_load_without_a_failed_request():
    summary = reload_under_load.run(rounds=2, http_clients=3, grpc_clients=1, settle_s=0.4)
    assert summary["failures"] == 0, summary["failure_examples"]
    assert summary["requests"] > 200
    assert summary["http_version_order"] == [[1, 2, 3]] * 3  # each client: each version in turn, never back
    assert set(summary["answers_by_version"]) == {1, 2, 3}
    assert [c["status"] for c in summary["load_calls"]] == [200] * 6
    assert [c["result"] for c in summary["load_calls"]][:3] == [["unchanged", "ok"], ["unchanged", "ok"],
                                                                 ["unchanged", "unloaded"]]
    assert summary["exit_code"] == 0


def _version(url: str) -> int:
    response = httpx.post(url + "/v1/forecast", json=forecast_document(2), timeout=10)
    assert response.status_code == 200, response.text
    return response.json()["version"]


def _polls_go_by(url: str, count: int) -> None:
    """Wait until the watch has looked at the store ``count`` more times (the first may have begun earlier)."""
    start = metric(url, "interact_model_store_polls_total")
    wait_until(lambda: metric(url, "interact_model_store_polls_total") >= start + count,
               what=f"the store was not polled {count} more times")


def test_poll_mode_watches_the_store(tmp_path):
    store = copy_store(tmp_path / "store")
    env = {"INTERACT_MODEL_STORE": str(store), "INTERACT_MODEL_CONTROL": "poll", "INTERACT_MODEL_POLL_S": "0.2"}
    with run_server(env=env) as server:
        url = server.url
        assert _version(url) == 1
        add_version(store, "interact", 1, 2)
        wait_until(lambda: _version(url) == 2, what="version 2 never went live")
        tamper_graph(store / "interact" / "2")  # broken files under a serving version: it keeps serving
        wait_until(lambda: "reload refused" in server.logs() or "new files refused" in server.logs(), what=server.logs())
        assert _version(url) == 2
        _polls_go_by(url, 2)
        assert server.logs().count("new files refused") == 1  # the same bad files are not retried every poll
        shutil.rmtree(store / "interact" / "2")
        wait_until(lambda: _version(url) == 1, what="version 2 was not unloaded")
        moved = tmp_path / "elsewhere"
        store.rename(moved)  # the whole store vanishes (a mount that blinked): nothing is unloaded
        _polls_go_by(url, 2)
        assert _version(url) == 1 and "missing or empty; keeping every loaded model" in server.logs()
        moved.rename(store)
        shutil.rmtree(store / "interact-marginal")
        wait_until(lambda: httpx.post(url + "/v1/forecast", json=forecast_document(2, model="interact-marginal"),
                                  timeout=10).status_code == 404, what="a removed model stayed")
        assert _version(url) == 1


def test_admin_calls_are_protected_by_the_token(tmp_path):
    store = copy_store(tmp_path / "store")
    env = {"INTERACT_MODEL_STORE": str(store), "INTERACT_MODEL_CONTROL": "explicit", "INTERACT_AUTH_TOKENS": "admin"}
    with run_server(env=env) as server:
        for path in ("/v2/repository/index", "/v2/repository/models/interact/load",
                     "/v2/repository/models/interact/unload"):
            assert httpx.post(server.url + path, timeout=10).status_code == 401, path
        headers = {"Authorization": "Bearer admin"}
        assert httpx.post(server.url + "/v2/repository/models/interact/load", headers=headers, timeout=30).status_code == 200
        assert httpx.post(server.url + "/v2/repository/index", headers=headers, timeout=10).status_code == 200
