"""Several server processes behind one HTTP and one gRPC port (``INTERACT_PROCESSES``): requests
reach all of them, ``/metrics`` counts every one of them, a process that dies is replaced, and
SIGTERM (or the supervisor's death) stops them all."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import grpc
import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from benchmarks import payloads
from server.config import Settings
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from server.processes import merge_expositions
from tests.conftest import REPO, free_port, run_server

PROCESSES = {"INTERACT_PROCESSES": "2"}


def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def _samples(url: str, name: str) -> list:
    text = httpx.get(url + "/metrics", timeout=5).text
    return [s for family in text_string_to_metric_families(text) for s in family.samples if s.name == name]


def _requests_by_process(url: str, protocol: str) -> dict[str, float]:
    counts: dict[str, float] = {}
    for sample in _samples(url, "interact_requests_total"):
        if sample.labels["protocol"] == protocol and sample.labels["code"] == "ok":
            counts[sample.labels["process"]] = counts.get(sample.labels["process"], 0) + sample.value
    return counts


def _eventually(check, timeout: float = 10.0):
    """``check()``'s value once it is truthy (metrics of the other process are up to 1 s old)."""
    end = time.monotonic() + timeout
    while True:
        value = check()
        if value or time.monotonic() > end:
            return value
        time.sleep(0.2)


def _ready_processes(url: str) -> set[str]:
    return {s.labels["process"] for s in _samples(url, "interact_server_ready") if s.value == 1.0}


@pytest.fixture(scope="module")
def server():
    with run_server(env=PROCESSES) as srv:
        _eventually(lambda: _ready_processes(srv.url) == {"0", "1"})
        yield srv


def test_http_and_grpc_calls_reach_every_process_and_metrics_count_them_all(server):
    scene = payloads.forecast_body(8)
    http_calls, grpc_calls = 40, 16
    for _ in range(http_calls):  # a new connection each: the processes take turns accepting
        response = httpx.post(server.url + "/v1/forecast", content=scene,
                              headers={"content-type": "application/json", "connection": "close"}, timeout=10)
        assert response.status_code == 200, response.text
        assert len(response.json()["forecasts"]) == 8
    request = payloads.grpc_request(8)
    for _ in range(grpc_calls):  # a channel each (its own connection), as separate robots would be
        with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}",
                                   options=[("grpc.use_local_subchannel_pool", 1)]) as channel:
            assert len(pb_grpc.ForecastServiceStub(channel).Forecast(request, timeout=10).forecasts) == 8

    http = _eventually(lambda: (c := _requests_by_process(server.url, "http")) and sum(c.values()) >= http_calls and c)
    grpc_counts = _eventually(
        lambda: (c := _requests_by_process(server.url, "grpc")) and sum(c.values()) >= grpc_calls and c)
    assert sum(http.values()) == http_calls and set(http) == {"0", "1"}, http
    assert sum(grpc_counts.values()) == grpc_calls and set(grpc_counts) == {"0", "1"}, grpc_counts
    assert _ready_processes(server.url) == {"0", "1"}


def test_merged_metrics_keep_one_block_per_family_and_label_every_sample():
    own = (b'# HELP a_total Things\n# TYPE a_total counter\na_total{kind="x"} 1.0\n'
           b'# HELP g A gauge\n# TYPE g gauge\ng 2.0\n'
           b'# HELP h Seconds\n# TYPE h histogram\nh_bucket{le="1.0"} 3.0\nh_bucket{le="+Inf"} 4.0\nh_count 4.0\nh_sum 1.5\n')
    other = own.replace(b"1.0\n", b"5.0\n")
    merged = merge_expositions({1: other, 0: own}).decode()
    families = {f.name: f for f in text_string_to_metric_families(merged)}
    assert set(families) == {"a", "g", "h"}
    assert merged.count("# TYPE h histogram") == 1
    samples = [(s.name, s.labels["process"], s.value) for f in families.values() for s in f.samples]
    assert ("a_total", "0", 1.0) in samples and ("a_total", "1", 5.0) in samples
    assert ("g", "0", 2.0) in samples and ("g", "1", 2.0) in samples
    assert ("h_count", "1", 4.0) in samples
    assert all("process" in s.labels for f in families.values() for s in f.samples)


def test_a_killed_process_is_replaced_and_sigterm_stops_them_all():
    with run_server(env=PROCESSES) as server:
        assert _eventually(lambda: _ready_processes(server.url) == {"0", "1"})
        before = _eventually(lambda: len(c := _children(server.process.pid)) == 2 and c)
        os.kill(before[0], signal.SIGKILL)
        after = _eventually(lambda: (c := _children(server.process.pid)) and len(c) == 2 and before[0] not in c and c,
                            timeout=20)
        assert after and before[1] in after, (before, after, server.logs())
        assert _eventually(lambda: _ready_processes(server.url) == {"0", "1"}, timeout=20)
        for _ in range(10):
            response = httpx.post(server.url + "/v1/forecast", content=payloads.forecast_body(1),
                                  headers={"content-type": "application/json", "connection": "close"}, timeout=10)
            assert response.status_code == 200
        assert "exited with -9; restarting it" in server.logs()
        assert server.stop() == 0, server.logs()
        assert not any(Path(f"/proc/{pid}").exists() for pid in after)


def test_processes_stop_when_their_supervisor_is_killed():
    with run_server(env=PROCESSES) as server:
        children = _eventually(lambda: len(c := _children(server.process.pid)) == 2 and c)
        os.kill(server.process.pid, signal.SIGKILL)
        server.process.wait(5)

        def gone() -> bool:
            for pid in children:
                try:
                    status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
                except FileNotFoundError:
                    continue
                if status != "Z":
                    return False
            return True

        assert _eventually(gone, timeout=20), server.logs()
        assert "the supervisor" in server.logs() and "is gone: stopping" in server.logs()


def test_a_port_in_use_stops_the_start_with_exit_code_2():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        env = {k: v for k, v in os.environ.items() if not k.startswith("INTERACT_")} | PROCESSES
        result = subprocess.run(
            [sys.executable, "-m", "server", "--http-port", str(port), "--grpc-port", str(free_port())],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=60,
        )
    assert result.returncode == 2
    assert "cannot bind the HTTP or gRPC port" in result.stderr + result.stdout


def test_settings_refuse_explicit_model_control_with_several_processes():
    with pytest.raises(ValueError, match="model_control=explicit with processes > 1"):
        Settings.from_env({"INTERACT_PROCESSES": "2", "INTERACT_MODEL_CONTROL": "explicit"})
    assert Settings.from_env({"INTERACT_PROCESSES": "2", "INTERACT_MODEL_CONTROL": "poll"}).process_count == 2
    assert Settings.from_env({"INTERACT_PROCESSES": "0"}).process_count == len(os.sched_getaffinity(0))
    with pytest.raises(ValueError, match="processes must be >= 0"):
        Settings.from_env({"INTERACT_PROCESSES": "-1"})


def test_a_stop_while_a_replacement_warms_up_ends_it_without_serving():
    with run_server(env=PROCESSES | {"INTERACT_WARMUP_DELAY_S": "3"}) as server:
        assert _eventually(lambda: _ready_processes(server.url) == {"0", "1"}, timeout=20)
        os.kill(_children(server.process.pid)[0], signal.SIGKILL)
        loaded = "model interact version 1 loaded"
        assert _eventually(lambda: server.logs().count(loaded) == 3, timeout=20), server.logs()
        started = time.monotonic()
        assert server.stop() == 0, server.logs()
        assert time.monotonic() - started < 8
        assert "stopped before serving" in server.logs()
