"""Faults the server must live through: a broken model store at start-up and at reload, and clients
that vanish mid-request. It keeps serving what is good, says what is not (``/v1/models``, the
repository index, metrics, logs), loads only graphs whose sha256 matches their card, never
unpickles anything, and keeps nothing of a client that went away."""

from __future__ import annotations

import os
import pickle
import re
import shutil
import time
from pathlib import Path

import httpx
import pytest

from benchmarks import vanishing_clients
from benchmarks.payloads import forecast_document
from benchmarks.reliability_harness import (
    add_version,
    break_card,
    copy_store,
    graph_path,
    metric_sum,
    reseal_card,
    scrape,
    tamper_graph,
    truncate_graph,
)
from tests.conftest import REPO, run_server


class _Planted:
    """Unpickling this makes a directory: the proof that something was unpickled."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (str(self.marker),))


def forecast(url: str, **fields) -> httpx.Response:
    return httpx.post(url + "/v1/forecast", json=forecast_document(2, **fields), timeout=10)


def states(url: str, name: str = "interact") -> dict[int, tuple[str, str | None]]:
    listing = httpx.get(f"{url}/v1/models/{name}", timeout=10).json()
    return {v["version"]: (v["state"], v["reason"]) for v in listing["versions"]}


# --- start-up ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def broken_store(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("faults")
    store = copy_store(root / "store")
    for version in (2, 3, 4, 5, 6):
        add_version(store, "interact", 1, version)
    tamper_graph(store / "interact" / "2")  # one byte flipped: sha256 mismatch
    truncate_graph(store / "interact" / "3")
    reseal_card(store / "interact" / "3")  # a card that vouches for a truncated graph: ORT refuses it
    break_card(store / "interact" / "4")  # not JSON
    graph_path(store / "interact" / "5").unlink()  # the graph is missing
    marker = root / "unpickled"
    graph_path(store / "interact" / "6").write_bytes(pickle.dumps(_Planted(marker)))
    reseal_card(store / "interact" / "6")  # a pickle in place of the graph, with a matching hash
    add_version(store, "interact", 1, 1, model="renamed")
    card = (store / "renamed" / "1" / "model.json").read_text().replace('"name": "renamed"', '"name": "other"')
    (store / "renamed" / "1" / "model.json").write_text(card)  # the card names another model
    (store / "interact" / "abc").mkdir()  # not a version folder: skipped
    (store / ".hidden").mkdir()
    return store, marker


@pytest.fixture(scope="module")
def faulty_server(broken_store):
    store, _ = broken_store
    with run_server(env={"INTERACT_MODEL_STORE": str(store), "INTERACT_MODEL_CONTROL": "explicit"}) as srv:
        yield srv


def test_start_up_serves_the_good_versions_and_reports_the_rest(faulty_server, broken_store):
    url = faulty_server.url
    assert httpx.get(url + "/v2/health/ready", timeout=10).status_code == 200
    response = forecast(url)
    assert response.status_code == 200 and response.json()["version"] == 1  # latest *ready*
    assert forecast(url, model="interact-marginal").status_code == 200
    found = states(url)
    assert found[1] == ("ready", None)
    expected = {2: "sha256", 3: "ONNX Runtime cannot load", 4: "not valid JSON", 5: "missing",
                6: "ONNX Runtime cannot load"}
    for version, words in expected.items():
        state, reason = found[version]
        assert state == "failed" and words in reason, (version, reason)
    assert states(url, "renamed")[1][0] == "failed" and "does not match its folder" in states(url, "renamed")[1][1]
    for version in expected:
        pinned = forecast(url, version=version)
        assert pinned.status_code == 404 and "failed to load" in pinned.json()["error"]
        assert httpx.get(f"{url}/v2/models/interact/versions/{version}/ready", timeout=10).status_code == 400
    assert httpx.get(f"{url}/v2/models/interact/ready", timeout=10).status_code == 200
    metrics = scrape(url)
    for version in expected:
        assert metric_sum(metrics, "interact_model_load_state", model="interact", version=str(version),
                          state="failed") == 1
    logs = faulty_server.logs()
    assert len(re.findall(r"model interact version \d refused", logs)) == len(expected)
    assert "skipping" in logs and "abc" in logs
    index = httpx.post(url + "/v2/repository/index", timeout=10).json()
    assert {(row["version"], row["state"]) for row in index if row["name"] == "interact"} == {
        ("1", "READY"), *((str(v), "UNAVAILABLE") for v in expected)}


def test_nothing_is_ever_unpickled(faulty_server, broken_store):
    _, marker = broken_store
    assert not marker.exists()  # version 6 held a pickle with a matching hash: refused, not loaded
    sources = "\n".join(p.read_text() for p in (REPO / "server").rglob("*.py"))
    for word in ("import pickle", "pickle.load", "allow_pickle=True", "torch.load", "joblib", "dill", "marshal.load"):
        assert word not in sources, word


def test_reload_of_broken_files_keeps_the_good_session(faulty_server, broken_store):
    store, _ = broken_store
    url = faulty_server.url
    good = store / "interact" / "1"
    graph = graph_path(good)
    saved = graph.read_bytes()
    try:
        graph.write_bytes(saved[:-100])  # truncated under a serving version
        response = httpx.post(url + "/v2/repository/models/interact/load", timeout=60)
        assert response.status_code == 400 and response.json()["code"] == "load_failed"
        row = next(v for v in response.json()["versions"] if v["version"] == 1)
        assert row["result"] == "failed" and row["state"] == "ready"
        assert forecast(url).status_code == 200  # still the session loaded at start-up
        state, reason = states(url)[1]
        assert state == "ready" and "reload refused" in reason and "sha256" in reason
        break_card(good)
        assert httpx.post(url + "/v2/repository/models/interact/load", timeout=60).status_code == 400
        assert forecast(url).status_code == 200
        assert metric_sum(scrape(url), "interact_model_reloads_total", model="interact", result="failed") >= 2
    finally:
        shutil.rmtree(good)
        shutil.copytree(REPO / "model_store" / "interact" / "1", good)
    response = httpx.post(url + "/v2/repository/models/interact/load", timeout=60)
    assert response.status_code == 400  # versions 2-6 are still broken
    assert states(url)[1] == ("ready", None)  # version 1 is whole again and reloaded


def test_a_version_folder_that_disappears(faulty_server, broken_store):
    store, _ = broken_store
    url = faulty_server.url
    add_version(store, "interact-marginal", 1, 2)
    assert httpx.post(url + "/v2/repository/models/interact-marginal/load", timeout=60).status_code == 200
    assert forecast(url, model="interact-marginal").json()["version"] == 2
    shutil.rmtree(store / "interact-marginal" / "1")
    assert forecast(url, model="interact-marginal", version=1).status_code == 200  # gone from disk, still loaded
    response = httpx.post(url + "/v2/repository/models/interact-marginal/load", timeout=60)
    assert response.status_code == 200
    assert {v["version"]: v["result"] for v in response.json()["versions"]} == {2: "unchanged", 1: "unloaded"}
    assert forecast(url, model="interact-marginal", version=1).status_code == 404
    assert forecast(url, model="interact-marginal").json()["version"] == 2
    index = httpx.post(url + "/v2/repository/index", timeout=10).json()
    assert {"name": "interact-marginal", "version": "1", "state": "UNAVAILABLE", "reason": "version folder removed"} in index
    assert metric_sum(scrape(url), "interact_model_load_state", model="interact-marginal", version="1",
                      state="unavailable") == 1


def test_unload_and_load_again(faulty_server):
    url = faulty_server.url
    assert httpx.post(url + "/v2/repository/models/renamed/unload", timeout=10).status_code == 200
    assert httpx.post(url + "/v2/repository/models/nope/unload", timeout=10).status_code == 404
    assert httpx.post(url + "/v2/repository/models/nope/load", timeout=10).status_code == 404
    assert httpx.post(url + "/v2/repository/models/..%2F..%2Fetc/load", timeout=10).status_code == 404
    bad = httpx.post(url + "/v2/repository/models/interact/load", content=b"[1]", timeout=10)
    assert bad.status_code == 422


def test_model_control_off_by_default():
    with run_server() as server:
        for action in ("load", "unload"):
            response = httpx.post(f"{server.url}/v2/repository/models/interact/{action}", timeout=10)
            assert response.status_code == 403 and response.json()["code"] == "model_control_disabled"
        assert httpx.post(server.url + "/v2/repository/index", json={"ready": True}, timeout=10).json() == [
            {"name": "interact", "version": "1", "state": "READY"},
            {"name": "interact-marginal", "version": "1", "state": "READY"}]
        assert forecast(server.url).status_code == 200


def test_a_store_with_nothing_good_starts_unready(tmp_path):
    store = copy_store(tmp_path / "store")
    for name in ("interact", "interact-marginal"):
        tamper_graph(store / name / "1")
    with run_server(env={"INTERACT_MODEL_STORE": str(store)}, wait="live") as server:
        end = time.monotonic() + 30
        while "models ready" not in server.logs():
            assert time.monotonic() < end, server.logs()
            time.sleep(0.05)
        assert httpx.get(server.url + "/v2/health/ready", timeout=10).status_code == 400
        assert httpx.get(server.url + "/v2/health/live", timeout=10).status_code == 200
        assert forecast(server.url).status_code == 404


# --- clients that vanish ------------------------------------------------------------------------------


def test_a_thousand_vanishing_clients_leave_nothing_behind():
    summary = vanishing_clients.run(clients=1000, concurrency=16)
    assert summary["client_errors"] == 0, summary["client_error_examples"]
    assert summary["after"] == {"open_streams": 0.0, "in_flight": 0.0, "queue_depth": 0.0}
    assert summary["threads"]["after"] <= summary["threads"]["before"], summary["threads"]
    assert summary["fds"]["after"] <= summary["fds"]["before"] + 2, summary["fds"]  # a socket may linger a moment
    assert summary["rss_kb"]["after"] < summary["rss_kb"]["before"] * 1.25, summary["rss_kb"]
    assert summary["ready_status"] == 200 and summary["forecast_status"] == 200
    assert summary["internal_errors"] == 0 and summary["tracebacks_in_log"] == 0 and summary["exit_code"] == 0
