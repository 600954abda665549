"""The benchmark's parts work, with tiny durations: load generators against a real server and the
peer, the stream driver, the raw reference, and the report (tables, targets, plot)."""

from __future__ import annotations

import json

import pytest

from benchmarks import loadgen, payloads, raw_ort, report, servers, stream_load
from tests.conftest import wait_until


MODEL = servers.REPO / "model_store" / "interact" / "1" / "model.onnx"


@pytest.mark.parametrize("target", loadgen.TARGETS)
def test_load_generator_drives_every_interface(server, target):
    address = f"127.0.0.1:{server.grpc_port if target == 'grpc' else server.port}"
    result = loadgen.run(target, address, k=8, concurrency=2, duration_s=0.3, warmup_s=0.1)
    assert result["errors"] == {} and result["requests"] > 0
    assert 0 < result["p50_ms"] <= result["p99_ms"] and result["throughput_rps"] > 0


def test_load_generator_counts_errors(server):
    result = loadgen.run("http-v1", f"127.0.0.1:{server.port}", k=300, concurrency=1, duration_s=0.2, warmup_s=0.0)
    assert result["requests"] == 0 and result["errors"].get("http_422", 0) > 0  # K over the server's limit


def test_stream_driver_gets_forecasts(server):
    result = stream_load.run(f"127.0.0.1:{server.grpc_port}", streams=2, duration_s=0.6, warmup_s=1.2)
    assert result["forecasts"] > 0 and result["p99_ms"] > 0
    assert result["skipped"] < result["forecasts"]  # two slow streams: most due forecasts are answered


def test_stream_driver_sends_bursts_to_the_service_and_the_floor(server):
    """With --burst 8 each message carries one output period's observations: one forecast per message."""
    result = stream_load.run(f"127.0.0.1:{server.grpc_port}", streams=2, duration_s=0.6, warmup_s=1.2, burst=8)
    assert result["burst"] == 8 and result["forecasts"] > 0 and result["statuses"] == {}
    with servers.start_floor() as floor:
        floored = stream_load.run(floor.grpc, streams=2, duration_s=0.6, warmup_s=1.2, burst=8)
    assert floored["forecasts"] >= result["forecasts"] * 0.8


def test_the_peer_answers_the_same_body():
    with servers.start_peer() as peer:
        result = loadgen.run("http-v1", peer.http, k=2, concurrency=1, duration_s=0.3, warmup_s=0.1)
        assert result["errors"] == {} and result["requests"] > 0
        assert peer.cpu_s() > 0


def test_transport_floor_answers_like_the_service(server):
    """The floor takes the service's requests and answers with bodies the size of the service's."""
    import urllib.request

    with servers.start_floor() as floor:
        for target in ("http-v1", "grpc"):
            address = floor.grpc if target == "grpc" else floor.http
            result = loadgen.run(target, address, k=8, concurrency=2, duration_s=0.3, warmup_s=0.1)
            assert result["errors"] == {} and result["requests"] > 0
        body = payloads.forecast_body(8)
        def answer(port):
            request = urllib.request.Request(f"http://127.0.0.1:{port}/v1/forecast", data=body,
                                             headers={"Content-Type": "application/json"})
            return json.loads(urllib.request.urlopen(request, timeout=5).read())
        ours, theirs = answer(server.port), answer(floor.http_port)
        assert len(theirs["forecasts"]) == len(ours["forecasts"]) == 8
        assert len(json.dumps(theirs)) == pytest.approx(len(json.dumps(ours)), rel=0.25)


def test_strong_peers_forecast_what_the_service_forecasts(server):
    """The strong peers run the service's graph: for the same body, the same futures, over HTTP and gRPC."""
    import urllib.request

    import numpy as np

    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

    import grpc

    body = payloads.forecast_body(3)

    def answer(port):
        request = urllib.request.Request(f"http://127.0.0.1:{port}/v1/forecast", data=body,
                                         headers={"Content-Type": "application/json"})
        return json.loads(urllib.request.urlopen(request, timeout=5).read())

    with servers.start_strong_peers() as peers:
        ours, theirs = answer(server.port), answer(peers.http_port)
        for a, b in zip(ours["forecasts"], theirs["forecasts"], strict=True):
            assert a["id"] == b["id"]
            np.testing.assert_allclose(a["human_future"], b["human_future"], atol=1e-5)
        with grpc.insecure_channel(peers.grpc) as channel:
            reply = pb_grpc.ForecastServiceStub(channel).Forecast(payloads.grpc_request(3), timeout=5)
        future = np.asarray(reply.forecasts[0].human_future.data).reshape(15, 9, 3)
        np.testing.assert_allclose(future, ours["forecasts"][0]["human_future"], atol=1e-5)


@pytest.mark.parametrize(("target", "client"), loadgen.CLIENT_RUNS)
def test_every_client_drives_the_service(server, target, client):
    address = f"127.0.0.1:{server.grpc_port if target == 'grpc' else server.port}"
    result = loadgen.run(target, address, k=8, concurrency=2, duration_s=0.3, warmup_s=0.1, client=client)
    assert result["client"] == client and result["errors"] == {} and result["requests"] > 0


def test_raw_reference():
    latency = raw_ort.latency(MODEL, 8, repeats=10, warmup=2)
    assert 0 < latency["p50_ms"] <= latency["p99_ms"]
    assert raw_ort.throughput(MODEL, 8, callers=2, duration_s=0.2)["throughput_rps"] > 0


def test_request_bodies_describe_one_scene():
    document = json.loads(payloads.forecast_body(3))
    assert len(document["candidates"]) == 3 and len(document["human_history"]) == 15
    body, header = payloads.kserve_binary_body(3)
    assert len(body) - header == 4 * (15 * 9 * 3 + 15 * 2 * 3 + 3 * 2 * 3)


def test_wrk_output_is_read():
    text = """Running 1s test @ http://127.0.0.1:1/v1/forecast
  Latency Distribution
     50%  812.00us
     75%    1.01ms
     90%    1.20ms
     99%    2.50ms
  1000 requests in 1.00s, 1.00MB read
Requests/sec:   1000.50
"""
    assert report.parse_wrk(text) == {"p50_ms": 0.812, "p90_ms": 1.2, "p99_ms": 2.5, "throughput_rps": 1000.5,
                                      "errors": 0}


def test_report_writes_tables_targets_and_plot(tmp_path):
    def run(target, k, c, p50, rps, server="service"):
        return {"target": target, "k": k, "concurrency": c, "p50_ms": p50, "p90_ms": p50 * 1.2, "p99_ms": p50 * 1.5,
                "throughput_rps": rps, "errors": {}, "requests": 100, "server": server,
                "server_cpu_us_per_request": 500.0}

    service = [run(t, 8, c, 1.0 + 0.5 * c, 900 + c) for t in loadgen.TARGETS for c in (1, 16)]
    service += [run(t, k, 1, 1.0 + k / 100, 800) for t in ("http-v1", "grpc") for k in (1, 64)]
    service += [run("http-v1-binary", k, 1, 1.0 + k / 200, 900) for k in (1, 64)]
    latency = {"p50_ms": 0.3, "p90_ms": 0.4, "p99_ms": 0.5}
    results = {
        "command": "python benchmarks/latency.py", "wall_s": 1.0, "started": "now",
        "machine": {"cpus": 2, "processor": "x86_64", "platform": "Linux", "python": "3.11"},
        "versions": {"onnxruntime": "1", "torch": "2"}, "model": "model_store/interact/1/model.onnx",
        "model_card_description": "test", "load_average_start": [1, 1, 1], "load_average_end": [1, 1, 1],
        "model_level": [{"threads": 1, "K": 8, "ort_shared_ms": 0.3, "ort_shared_p90_ms": 0.4, "ort_shared_p99_ms": 0.5,
                         "ort_separate_ms": 2.0}],
        "raw": {str(k): dict(latency) for k in (1, 8, 64)},
        "raw_throughput": [{"callers": 1, "throughput_rps": 3000.0}, {"callers": 2, "throughput_rps": 5000.0}],
        "raw_paced": dict(latency),
        "service": service,
        "streams": [{"streams": 32, "forecasts": 100, "expected_forecasts": 100, "skipped": 0, "skipped_fraction": 0.0,
                     "p50_ms": 2.0, "p90_ms": 3.0, "p99_ms": 4.0, "client_late_ticks": 0}],
        "wrk": [{"concurrency": 1, "p50_ms": 1.5, "p99_ms": 2.0, "throughput_rps": 700.0}],
        "peer": [run("http-v1", 8, c, 10.0 * c, 80, "peer") for c in (1, 16)],
        "sweep": [{"name": "defaults", "env": {}, "rounds": [
            {"mean_batch": 1.5, "runs": [run("http-v1", 8, 1, 1.2, 700), run("http-v1", 8, 16, 9.0, 1500),
                                         run("grpc", 8, 16, 9.0, 1200)]},
            {"mean_batch": 1.7, "runs": [run("http-v1", 8, 1, 1.3, 650), run("http-v1", 8, 16, 9.5, 1400),
                                         run("grpc", 8, 16, 9.5, 1100)]}]}],
        "int8": [{"k": 8, "fp32_p50_ms": 0.3, "int8_p50_ms": 0.31, "int8_over_fp32": 1.03}],
        "codecs": [{"step": "clearance", "k": 8, "before_us": 50.0, "after_us": 40.0}],
        "floor": [run(t, 8, c, 0.2 * c, 5000, "floor") for t in ("http-v1", "grpc") for c in (1, 16)],
        "floor_streams": [{"streams": 32, "forecasts": 100, "expected_forecasts": 100, "skipped": 0,
                           "skipped_fraction": 0.0, "p50_ms": 0.5, "p90_ms": 1.0, "p99_ms": 12.5,
                           "client_late_ticks": 0}],
        "processes": {"count": 2, "rows": [
            {**run("http-kserve-binary", 8, 16, 5.0, 900 + 16), "processes": 1},
            {**run("http-kserve-binary", 8, 16, 5.0, 3600), "processes": 2},
            {"streams": 32, "channels": 32, "processes": 2, "forecasts": 100, "expected_forecasts": 100,
             "skipped": 0, "skipped_fraction": 0.0, "p50_ms": 2.0, "p90_ms": 3.0, "p99_ms": 30.0,
             "client_late_ticks": 5}]},
        "machine_stalls": {"spin": {"seconds": 5, "gaps_over_1ms_per_s": 4.0, "gaps_over_5ms_per_s": 2.0,
                                    "gaps_over_10ms_per_s": 1.2, "longest_ms": 31.0, "lost_fraction": 0.03},
                           "sleep": {"seconds": 5, "sleeps": 2000, "asked_ms": 2.0, "late_p50_ms": 0.1,
                                     "late_p99_ms": 1.5, "late_p999_ms": 20.0, "late_max_ms": 35.0,
                                     "late_over_10ms_fraction": 0.002}},
    }
    out = tmp_path / "latency.md"
    report.write(results, out)
    text = out.read_text()
    assert "## Targets" in text and "## Streams" in text and "## What we tried" in text
    assert "| HTTP /v1/forecast | 1 | 0.200 |" in text and "| 0.500 |" in text  # floor row: 1.5 - 0.2 - 0.3 ms over it
    assert "| HTTP /v1/forecast: K=64 / K=1 end to end (p50, c=1) | JSON 1.62 (1.640 / 1.010 ms); binary answer " \
           "1.31 (1.320 / 1.005 ms) | < 2 (with the binary opt-in) | yes |" in text
    assert "| 64 | 0.300 | 1.640 | 5.47x | 1.62x | 1.320 | 4.40x | 1.31x | 1.640 | 5.47x | 1.62x | - | - |" in text
    assert "| 1450 (1400-1500) |" in text  # a sweep cell: the mean over the rounds and their range
    assert out.with_suffix(".png").stat().st_size > 10_000
    saved = json.loads(out.with_suffix(".json").read_text())
    met = {t["target"]: t["met"] for t in saved["targets"]}
    assert met["32 streams, 120 Hz in / 15 Hz out: p99 and forecasts skipped"] is True
    assert met["HTTP /v1/forecast, K=8, c=1: p50 over the raw ORT call"] is False  # 1.5 ms over 0.3 ms
    # The best c=16 throughput is the two-process row: 3600/s of 5000/s ORT alone is 72%.
    assert met["Throughput at c=16 / ONNX Runtime alone (best interface)"] is True
    throughput = next(t for t in saved["targets"] if t["target"].startswith("Throughput at c=16"))
    assert "HTTP KServe infer, binary, 2 processes: 3600/s" in throughput["measured"]
    assert "| HTTP KServe infer, binary | 16 | 2 | 5.000 | 7.500 | 3600 | 72% | 3.93x |" in text
    assert "| 32, 32 channels | 2 | 100 / 100 |" in text
    assert "grpc.aio alone, answering prebuilt bytes: p99 12.5 ms" in text  # the streams target's floor
    assert "more than 10 ms 1.2 times a second (longest 31.0 ms" in text


def test_k_scaling_measures_both_candidate_counts_at_the_same_moments(server):
    """Blocks of K=1 and K=64 calls alternate on every interface; the answers are real forecasts."""
    from benchmarks import k_scaling

    measured = k_scaling.measure(f"127.0.0.1:{server.port}", f"127.0.0.1:{server.grpc_port}", rounds=2, block=4, skip=1)
    assert set(measured) == {"http-v1", "http-v1-binary", "grpc"}
    for row in measured.values():
        assert row["calls"] == 2 * 3 and row["k1_p50_ms"] > 0 and row["k64_p50_ms"] > 0
        assert row["ratio"] == pytest.approx(row["k64_p50_ms"] / row["k1_p50_ms"])


def test_the_k_target_is_judged_on_the_paired_measurement_where_the_run_has_it():
    """The K ratio targets use the alternating blocks, not K rows measured minutes apart."""
    def row(target, k, p50):
        return {"target": target, "k": k, "concurrency": 1, "p50_ms": p50, "p90_ms": p50, "p99_ms": p50,
                "throughput_rps": 100.0, "errors": {}}

    service = [row(t, k, p50) for t in ("http-v1", "http-v1-binary", "grpc") for k, p50 in ((1, 1.0), (64, 2.5))]
    results = {"service": service, "raw": {"8": {"p50_ms": 0.3}}, "raw_throughput": [{"callers": 1, "throughput_rps": 1000.0}], "streams": []}
    sequential = {t["target"]: t for t in report.targets(results)}
    assert not sequential["HTTP /v1/forecast: K=64 / K=1 end to end (p50, c=1)"]["met"]  # 2.5 from the K rows
    paired = {target: {"k1_p50_ms": 2.0, "k64_p50_ms": 3.0, "ratio": 1.5, "calls": 10, "block": 25, "rounds": 2}
              for target in ("http-v1", "http-v1-binary", "grpc")}
    found = {t["target"]: t for t in report.targets({**results, "k_scaling": paired})}
    http = found["HTTP /v1/forecast: K=64 / K=1 end to end (p50, c=1)"]
    assert http["met"] and http["measured"].startswith("JSON 1.50 (3.000 / 2.000 ms)")
    assert "alternating blocks of 25 calls" in http["detail"]
    assert found["gRPC Forecast: K=64 / K=1 end to end (p50, c=1)"]["measured"] == "1.50 (3.000 / 2.000 ms)"


def test_targets_consider_every_layout_the_processes_section_ran():
    """The one-process server reached over a connection per client counts too (not only several
    processes): its rows are runs the service level does not have."""
    def stream_row(p99, **layout):
        return {"streams": 32, "forecasts": 100, "expected_forecasts": 100, "skipped": 0, "skipped_fraction": 0.0,
                "p50_ms": 2.0, "p90_ms": 3.0, "p99_ms": p99, "client_late_ticks": 0, **layout}

    def grpc_row(rps, **layout):
        return {"target": "grpc", "k": 8, "concurrency": 16, "p50_ms": 5.0, "p90_ms": 6.0, "p99_ms": 9.0,
                "throughput_rps": rps, "errors": {}, **layout}

    results = {
        "service": [grpc_row(1000.0)],
        "raw": {"8": {"p50_ms": 0.3}},
        "raw_throughput": [{"callers": 2, "throughput_rps": 5000.0}],
        "streams": [stream_row(40.0)],
        "processes": {"count": 2, "rows": [
            {**grpc_row(1000.0), "processes": 1},  # the service-level run itself: not listed twice
            {**grpc_row(3600.0), "processes": 1, "channels": 16},
            {**grpc_row(3000.0), "processes": 2, "channels": 16},
            stream_row(8.0, processes=1, channels=32),
            stream_row(30.0, processes=2, channels=32),
        ]},
    }
    found = {t["target"]: t for t in report.targets(results)}
    streams = found["32 streams, 120 Hz in / 15 Hz out: p99 and forecasts skipped"]
    assert streams["met"] and "(32 streams, 32 channels)" in streams["measured"]
    # bursts count too, and say so
    results["streams"].append(stream_row(6.0, burst=8))
    streams = {t["target"]: t for t in report.targets(results)}["32 streams, 120 Hz in / 15 Hz out: p99 and forecasts skipped"]
    assert "(32 streams, 8 observations per message)" in streams["measured"]
    assert "32 streams, 32 channels: p99 8.0 ms" in streams["detail"]
    throughput = found["Throughput at c=16 / ONNX Runtime alone (best interface)"]
    assert throughput["met"] and "gRPC Forecast, 16 channels: 3600/s" in throughput["measured"]
    assert throughput["detail"].count("gRPC Forecast 20%") == 1


def test_http_stages_rebuild_the_forecast_path():
    """Every stage of the HTTP breakdown answers the benchmark's request without an error."""
    from benchmarks import http_stages

    rows = http_stages.measure(duration_s=0.3, warmup_s=0.1, rounds=1)
    assert [r["stage"] for r in rows] == list(http_stages.STAGES)
    assert all(r["errors"] == 0 and r["p50_ms"] > 0 for r in rows)
    assert "| E |" in http_stages.markdown(rows)


def _by_process(service, name: str, **labels) -> dict[str, float]:
    """A metric of the merged exposition, summed per server process."""
    from prometheus_client.parser import text_string_to_metric_families

    out: dict[str, float] = {}
    for family in text_string_to_metric_families(service.get("/metrics").decode()):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                out[sample.labels["process"]] = out.get(sample.labels["process"], 0) + sample.value
    return out


def test_several_processes_share_grpc_clients_on_separate_channels_and_count_their_cpu():
    """With a channel per client, gRPC calls reach both server processes; the CPU figure covers both."""
    with servers.start_service({"INTERACT_PROCESSES": "2", "INTERACT_WARMUP_RUNS": "1"}) as service:
        # /v2/health/ready answers for whichever process takes the connection: wait for both
        wait_until(lambda: _by_process(service, "interact_server_ready") == {"0": 1.0, "1": 1.0}, 60,
                   "both server processes ready")
        supervisor_only = servers._cpu_s(service.process.pid)
        result = loadgen.run("grpc", service.grpc, k=8, concurrency=16, duration_s=0.5, warmup_s=0.1, channels=16)
        assert result["errors"] == {} and result["channels"] == 16
        streams = stream_load.run(service.grpc, streams=4, duration_s=0.5, warmup_s=1.2, channels=4)
        assert streams["forecasts"] > 0 and streams["channels"] == 4
        assert service.cpu_s() > supervisor_only + 0.5  # the two server processes did the work
        # the other process's figures reach the merged exposition within about a second
        wait_until(lambda: len(_by_process(service, "interact_requests_total", protocol="grpc")) == 2, 10)
        calls = _by_process(service, "interact_requests_total", protocol="grpc")
    assert set(calls) == {"0", "1"} and all(v > 0 for v in calls.values()), calls


def test_stream_session_costs_are_measured():
    """The in-process stream figures are for a session that forecasts (``measure`` refuses to time
    one that answers with statuses instead)."""
    from benchmarks import stream_session

    figures = stream_session.measure(number=40, repeat=5)  # the best of 5: a burst of load elsewhere hits one
    assert set(figures) == {"observation_us", "due_observation_us", "forecast_us", "forecast_wall_us",
                            "burst_of_8_us", "burst_observation_us"}
    assert all(value > 0 for value in figures.values())
    assert figures["due_observation_us"] > figures["observation_us"]  # a due one also resamples the window
    assert figures["burst_observation_us"] < figures["observation_us"]  # 8 in a message share its checks

    through_reader = stream_session.measure_reader(number=40, repeat=1)
    assert set(through_reader) == {"read_observation_us", "loop_turn_us"}
    assert through_reader["read_observation_us"] > through_reader["loop_turn_us"] > 0


def test_request_steps_time_every_step_of_a_forecast():
    from benchmarks import request_steps

    figures = request_steps.measure(number=5, repeat=1)
    assert set(figures["http_us"]) == set(report.STEP_NAMES)
    assert all(us > 0 for us in figures["http_us"].values()) and all(us > 0 for us in figures["grpc_us"].values())
    assert figures["http_sum_us"] == pytest.approx(sum(figures["http_us"].values()), abs=1.0)


def test_server_steps_time_every_step_inside_a_loaded_server():
    """Each step's CPU inside the running server, on the thread that ran it, and the report's table of them."""
    from benchmarks import server_steps

    runs = server_steps.measure([1, 4], duration=0.5)
    by = {(r["target"], r["concurrency"]): r for r in runs}
    assert set(by) == {("http-v1", 1), ("http-v1", 4), ("grpc", 1), ("grpc", 4)}
    for (target, c), r in by.items():
        assert r["answered"] > 0 and set(r["steps_us"]) == set(server_steps.STEPS)
        parsed = {step for step, us in r["steps_us"].items() if us > 0}
        assert parsed == set(server_steps.STEPS) - ({"parse"} if target == "grpc" else set()), (target, c, r)
        # /proc counts the process and each thread in clock ticks, each rounded on its own: the process
        # covers its loop thread to within those two roundings
        roundings_us = 2e6 / servers.CLOCK_TICKS / r["answered"]
        assert r["loop_thread_us"] > 0 and r["process_us"] >= r["loop_thread_us"] - roundings_us
    assert by[("http-v1", 1)]["model_on_loop_us"] > 0  # a lone HTTP request runs the model on the loop
    assert by[("grpc", 1)]["model_on_loop_us"] == 0 and by[("grpc", 1)]["inference_thread_us"] > 0
    table = "\n".join(report.server_steps_table(runs))
    assert "| check the arrays |" in table and "HTTP /v1/forecast, c=4 (raw)" in table and "gRPC Forecast, c=1 (aio)" in table


def test_two_checkouts_are_compared_under_the_same_load(tmp_path):
    """Both servers answer every call and stream run, and the figures name the commits compared."""
    from benchmarks import compare_trees

    out = tmp_path / "ab.json"
    compare_trees.main(["--base", str(servers.REPO), "--calls", "20", "--streams", "1", "--duration", "0.5",
                        "--rounds", "1", "--out", str(out)])
    figures = json.loads(out.read_text())
    assert figures["base"] == figures["head"] != "unknown"
    for interface in ("grpc", "http"):
        for side in ("base", "head"):
            row = figures["unary"][interface][side]
            assert row["calls"] == 20 and 0 < row["p50_ms"] <= row["p99_ms"]
    assert all(len(figures["streams"][side]) == 1 and figures["streams"][side][0]["forecasts"] > 0
               for side in ("base", "head"))


def _client_row(server, rps, cpu_us, client="httpx", concurrency=16):
    return {"server": server, "target": "http-v1", "client": client, "k": 8, "concurrency": concurrency,
            "p50_ms": 16 / rps * 1e3, "p90_ms": 20.0, "p99_ms": 30.0, "throughput_rps": rps,
            "server_cpu_us_per_request": cpu_us}


@pytest.mark.parametrize("floor_rps, floor_cpu_us, reachable", [(1300.0, 130.0, False), (20000.0, 20.0, True)])
def test_targets_against_the_peer_say_whether_the_floor_forbids_them(floor_rps, floor_cpu_us, reachable):
    """A throughput or CPU goal that even a server adding only the model to the floor cannot reach is
    reported as such, from the floor and the raw call's CPU measured in the same run."""
    results = {"raw": {"8": {"p50_ms": 0.6, "cpu_us_per_call": 600.0}}, "machine": {"cpus": 2},
               "clients": [_client_row("service", 700.0, 1500.0), _client_row("strong-peers", 800.0, 1400.0),
                           _client_row("floor", floor_rps, floor_cpu_us),
                           _client_row("service", 500.0, 1500.0, concurrency=1),
                           _client_row("floor", 900.0, 100.0, concurrency=1)]}
    results["client_penalty"] = {name: {"raw_p50_ms": 1.0, "httpx_p50_ms": 1.0 + extra, "penalty_ms": extra, "calls": 9}
                                 for name, extra in (("service", 0.5), ("floor", 0.6))}
    found = {t["target"]: t for t in report.client_targets(results)}
    httpx1 = found["HTTP /v1/forecast, K=8, c=1, httpx: p50 over the floor + raw ORT"]
    assert httpx1["detail"] == "httpx over the raw loop, call by call: this service +0.500 ms, transport floor +0.600 ms"
    # with the raw call also measured after pauses as long as the floor's round trip (32 - 17.778 - 1.0 ms)
    results["raw_gapped"] = {"http-v1/httpx": {"gap_s": 0.0012, "p50_ms": 1.0}}
    httpx1 = {t["target"]: t for t in report.client_targets(results)}[httpx1["target"]]
    assert httpx1["detail"].startswith("the raw call after a 1.200 ms pause (the floor's round trip with this client) "
                                       "takes 1.000 ms: +13.222 ms over the floor + that; httpx over the raw loop")
    assert "| transport floor | 1.000 | 1.600 | +0.600 |" in report.penalty_lines(results)
    throughput = found["HTTP /v1/forecast, K=8, c=16, httpx: throughput / the strong peer's"]
    cpu = found["HTTP /v1/forecast, K=8, c=16, httpx: server CPU per request / the strong peer's"]
    assert not throughput["met"] and not cpu["met"]
    # at most 2 / (2 / floor + 600 us) requests per second against the 1.5 x 800 = 1200/s asked for
    most = 2 / (2 / floor_rps + 600e-6)
    assert f"at most {most:.0f}/s, against the goal's 1200/s" in throughput["detail"]
    assert f"= {floor_cpu_us + 600:.0f} us, against the goal's 700 us" in cpu["detail"]
    verdict = "within reach" if reachable else "out of reach for any server"
    assert throughput["detail"].startswith(verdict) and cpu["detail"].startswith(verdict)


def test_c1_gaps_time_the_raw_call_and_every_server_and_client_in_alternating_blocks(server):
    """One block per (server, client) and the raw call, round after round; each gap is the server's p50
    minus the floor's with the same client minus the raw call's."""
    from types import SimpleNamespace

    from benchmarks import c1_gaps

    service = SimpleNamespace(http=f"127.0.0.1:{server.port}", grpc=f"127.0.0.1:{server.grpc_port}")
    with servers.start_floor() as floor:
        measured = c1_gaps.measure({"service": service, "floor": floor}, rounds=2, block=5, skip=1, model=MODEL)
    p50 = measured["p50_ms"]
    assert set(p50) == {"raw"} | {f"{s}/{c}" for s in ("service", "floor") for c in c1_gaps.CLIENTS}
    assert all(ms > 0 for ms in p50.values())
    assert measured["calls"] == 2 * 4 and set(measured["gaps"]) == {"service"}
    for client, gap in measured["gaps"]["service"].items():
        assert gap["p50_ms"] == pytest.approx(p50[f"service/{client}"] - p50[f"floor/{client}"] - p50["raw"])
        assert gap["min_ms"] <= gap["max_ms"]


def test_the_c1_targets_are_judged_on_the_blocks_where_the_run_has_them():
    """Measured one server after another the service misses by 1.5 ms; at the same moments it is 0.3 ms
    over, which meets the HTTP goal, and the strong peer's gap is shown beside it."""
    results = {"raw": {"8": {"p50_ms": 1.0, "cpu_us_per_call": 600.0}}, "machine": {"cpus": 2},
               "clients": [{**_client_row("service", 400.0, 1500.0, concurrency=1), "p50_ms": 3.2},
                           {**_client_row("floor", 2000.0, 100.0, concurrency=1), "p50_ms": 0.7}]}
    sequential = {t["target"]: t for t in report.client_targets(results)}
    target = "HTTP /v1/forecast, K=8, c=1, httpx: p50 over the floor + raw ORT"
    assert not sequential[target]["met"] and sequential[target]["measured"].startswith("+1.500 ms")
    gaps = {"p50_ms": 0.3, "min_ms": 0.2, "max_ms": 0.4}
    results["c1_gaps"] = {
        "p50_ms": {"raw": 0.5, "service/raw": 1.0, "service/httpx": 1.5, "service/aio": 2.0, "floor/raw": 0.2,
                   "floor/httpx": 0.7, "floor/aio": 0.6, "strong-peers/raw": 0.9, "strong-peers/httpx": 1.4,
                   "strong-peers/aio": 2.5},
        "gaps": {"service": {"raw": dict(gaps), "httpx": dict(gaps), "aio": {"p50_ms": 0.9, "min_ms": 0.8, "max_ms": 1.0}},
                 "strong-peers": {c: {"p50_ms": 0.2, "min_ms": 0.1, "max_ms": 0.3} for c in ("raw", "httpx", "aio")}},
        "k": 8, "rounds": 16, "block": 60, "skip": 10, "calls": 800}
    paired = {t["target"]: t for t in report.client_targets(results)}
    assert paired[target]["met"]
    assert paired[target]["measured"] == "+0.300 ms (1.500 vs floor 0.700 + raw 0.500, in alternating blocks)"
    assert "the strong peer, which only parses, runs the model and writes the answer, is +0.200 ms" in paired[target]["detail"]
    assert "one server after another: +1.500 ms" in paired[target]["detail"]
    grpc = paired["gRPC Forecast, K=8, c=1, grpc.aio: p50 over the floor + raw ORT, and below the plain peer"]
    assert not grpc["met"]  # below the peer (2.0 < 2.5 ms), but 0.9 ms over the floor + raw, against 0.3
    assert grpc["measured"] == "+0.900 ms (2.000 vs floor 0.600 + raw 0.500, in alternating blocks); peer 2.500"
    table = "\n".join(report.blocks_lines(results))
    assert "| this service | httpx | 1.500 | +0.300 | +0.200 to +0.400 |" in table
    assert "| transport floor | grpc.aio | 0.600 | - | - |" in table


def test_the_c16_targets_are_judged_on_the_median_round_where_the_run_has_rounds():
    """One server after another the service looks slower than the strong peer; in rounds it is 1.6x on
    the median, and the CPU ratio and the floor's bound come from the rounds too."""
    results = {"raw": {"8": {"p50_ms": 0.6, "cpu_us_per_call": 600.0}}, "machine": {"cpus": 2},
               "clients": [_client_row("service", 500.0, 1500.0), _client_row("strong-peers", 800.0, 1400.0),
                           _client_row("floor", 20000.0, 20.0)]}
    sequential = {t["target"]: t for t in report.client_targets(results)}
    target = "HTTP /v1/forecast, K=8, c=16, httpx: throughput / the strong peer's"
    assert sequential[target]["measured"].startswith("0.62x")
    results["c16_rounds"] = [
        {**_client_row(server, rps, cpu), "round": r}
        for r, (ours, theirs) in enumerate(((960.0, 600.0), (1000.0, 500.0), (700.0, 1000.0)))
        for server, rps, cpu in (("service", ours, 1000.0), ("strong-peers", theirs, 2500.0), ("floor", 20000.0, 20.0))]
    found = {t["target"]: t for t in report.client_targets(results)}
    throughput = found[target]
    assert throughput["met"]  # rounds: 1.6x, 2.0x, 0.7x
    assert throughput["measured"] == "1.60x (median of 3 rounds, 0.70-2.00x; 960/s vs 600/s)"
    assert throughput["detail"].startswith("within reach: the floor answers 20000/s")
    assert "against the goal's 900/s" in throughput["detail"]
    assert throughput["detail"].endswith("one server after another: 0.62x (500/s vs 800/s)")
    cpu = found["HTTP /v1/forecast, K=8, c=16, httpx: server CPU per request / the strong peer's"]
    assert cpu["met"] and cpu["measured"] == "0.40 (median of 3 rounds, 0.40-0.40; 1000 vs 2500 us)"
    assert "= 620 us, against the goal's 1250 us" in cpu["detail"]
    table = "\n".join(report.rounds_lines(results))
    assert "| 3 | 700 | 1000 | 20000 | 0.70x | 1000 / 2500 | 0.40 |" in table


def test_c16_rounds_load_each_server_in_turn_the_first_one_rotating():
    from benchmarks import latency

    bench = latency.Bench(0.3, 0.1)
    with servers.start_service() as service, servers.start_floor() as floor:
        rows = latency.c16_rounds(bench, {"service": service, "floor": floor}, rounds=2, duration_s=0.3)
    assert [(row["round"], row["server"]) for row in rows] == [(0, "service"), (0, "floor"), (1, "floor"), (1, "service")]
    assert all(row["concurrency"] == 16 and row["client"] == "httpx" and row["answered"] > 0 for row in rows)
    assert all(row["server_cpu_us_per_request"] > 0 for row in rows)
