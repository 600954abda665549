"""The latency and throughput benchmark: model, service and streams, beside ONNX Runtime alone and a peer.

    python benchmarks/latency.py                      # the full run (make bench), ~10 minutes
    python benchmarks/latency.py --quick --out /tmp/x.md   # a smoke run, seconds per point

One command, one machine, every figure side by side:

0. The machine: how often it stalls a thread with nothing else running (``machine_stalls.py``).
1. Model level: torch eager vs ONNX Runtime, shared encoders vs K separate passes, K x threads.
2. The reference: the raw ONNX Runtime call on the same scene (latency per K; throughput of one and
   of two callers; latency when called at 15 Hz, as a stream calls it).
3. Ways there: server settings (micro-batching, its delay, thread layout) swept, each on a fresh
   server, so the chosen defaults are measured choices; the int8 graph and the codecs in process.
4. Service level, K = 8 (and first one request's steps in process, ``request_steps.py``, and inside
   a running server under load, ``server_steps.py``): HTTP ``/v1/forecast``, KServe JSON and binary, gRPC ``Forecast``, at
   several concurrencies, from a load generator in its own process (``loadgen.py``); K swept at
   concurrency 1, over HTTP also with the compact answer (``Accept: application/octet-stream``);
   the HTTP figures cross-checked with ``wrk``.
5. Streams: N ``StreamForecast`` streams at 120 Hz in, 15 Hz out (``stream_load.py``), one message
   per observation, and with the 8 observations of each output period in one message; the same
   unary and stream loads against the transport floor (``floor_service.py``), and against one
   server process per core beside one process (``INTERACT_PROCESSES``; the one-process figures are
   section 4's where the clients are the same).
6. The peer (``peer_service.py``: FastAPI + torch eager, a pass per candidate), same load.
7. The strong peers (``strong_peers.py``: a tuned FastAPI and a plain grpc.aio servicer on the same
   graph), the service and the transport floor, each with the cheapest client and with the clients
   people use (httpx; the generated stub and grpc.aio), at c = 1 and 16, one after the other; then at
   c = 1 once more, all of them and the raw ORT call in alternating blocks (``c1_gaps.py``), and at
   c = 16 with httpx in rounds, one server after the other within each round.

Writes ``<out>.md``, ``<out>.json`` and ``<out>.png``. Every server listens on 127.0.0.1 on free
ports and is stopped before the next starts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import (  # noqa: E402
    c1_gaps, codecs, k_scaling, loadgen, model_latency, paired_clients, payloads, quantized, raw_ort, report, servers,
)

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "model_store" / "interact" / "1" / "model.onnx"
TARGETS = ("http-v1", "http-kserve-json", "http-kserve-binary", "grpc")
BURST = 8  # observations per ObservationBurst: 120 Hz in, 15 Hz out, one message per forecast
# Server settings tried in "ways there" (each on a fresh server); the first is the shipped default.
SWEEP = (
    ("defaults", {}),
    ("no micro-batching", {"INTERACT_BATCH_MAX_ROWS": "1"}),
    ("batch delay 200 us", {"INTERACT_BATCH_MAX_DELAY_US": "200"}),
    ("batch delay 1000 us", {"INTERACT_BATCH_MAX_DELAY_US": "1000"}),
    ("2 workers x 1 ORT thread", {"INTERACT_WORKERS": "2"}),
    ("1 worker x 2 ORT threads", {"INTERACT_ORT_INTRA_THREADS": "2"}),
    ("a lone request through the queue too", {"INTERACT_INLINE_WHEN_ALONE": "0"}),
    ("Python's own garbage-collector threshold (700)", {"INTERACT_GC_THRESHOLD": "700"}),
    ("a server process per core", {"INTERACT_PROCESSES": "0"}),
)


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


class Bench:
    """Runs the load generators in their own processes and keeps every result."""

    def __init__(self, duration_s: float, warmup_s: float):
        self.duration_s = duration_s
        self.warmup_s = warmup_s

    def _child(self, script: str, args: list[str], timeout: float) -> dict:
        command = [sys.executable, str(REPO / "benchmarks" / script), *args]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, cwd=REPO)
        if done.returncode != 0:
            raise RuntimeError(f"{script} failed ({done.returncode}): {done.stderr[-2000:]}")
        return json.loads(done.stdout.strip().splitlines()[-1])

    def load(self, server: servers.Server, target: str, k: int, concurrency: int,
             duration_s: float | None = None, channels: int = 1, client: str | None = None) -> dict:
        """One closed-loop run, with the server's CPU time per answered request."""
        duration = self.duration_s if duration_s is None else duration_s
        address = server.grpc if target == "grpc" else server.http
        cpu_before = server.cpu_s()
        result = self._child("loadgen.py", ["--target", target, "--address", address, "-k", str(k),
                                            "-c", str(concurrency), "--duration", str(duration),
                                            "--warmup", str(self.warmup_s), "--channels", str(channels),
                                            *(["--client", client] if client else [])],
                             timeout=duration + 120)
        cpu = server.cpu_s() - cpu_before
        result["server_cpu_us_per_request"] = cpu / result["answered"] * 1e6 if result["answered"] else None
        result["server"] = server.name
        log(f"{server.name} {target} {result['client']} K={k} c={concurrency}: p50 {result.get('p50_ms', 0):.3f} ms, "
            f"p99 {result.get('p99_ms', 0):.3f} ms, {result['throughput_rps']:.0f}/s, errors {result['errors']}")
        return result

    def streams(self, server: servers.Server, streams: int, aligned: bool = False, channels: int = 1,
                burst: int = 1) -> dict:
        args = ["--address", server.grpc, "--streams", str(streams), "--duration", str(self.duration_s),
                "--warmup", str(max(1.5, self.warmup_s)), "--channels", str(channels), "--burst", str(burst)]
        result = self._child("stream_load.py", args + (["--aligned"] if aligned else []),
                             timeout=self.duration_s + 120)
        log(f"streams N={streams}{' aligned' if aligned else ''}{f' burst {burst}' if burst > 1 else ''}: "
            f"p99 {result.get('p99_ms', 0):.2f} ms, "
            f"forecasts {result['forecasts']}/{result['expected_forecasts']}, skipped {result['skipped']}")
        return result


def spread_load(bench: Bench, server: servers.Server, streams: int, processes: int,
                reuse: list[dict] = ()) -> list[dict]:
    """K = 8 at c = 1 and 16 on every interface, and ``streams`` streams, with the clients spread as
    over several server processes: a gRPC channel (connection) per client and per stream, since one
    connection reaches one process. Runs already in ``reuse`` under the same clients are not repeated."""
    rows = []
    for target in TARGETS:
        for c in (1, 16):
            channels = c if target == "grpc" else 1
            row = next((r for r in reuse if r["target"] == target and r["k"] == 8 and r["concurrency"] == c
                        and r.get("channels", 1) == channels), None)
            rows.append(dict(row) if row is not None else bench.load(server, target, 8, c, channels=channels))
    rows.append(bench.streams(server, streams, channels=streams))
    for row in rows:
        row["processes"] = processes
    return rows


def clients_section(bench: Bench, duration_s: float) -> list[dict]:
    """K = 8 at c = 1 and 16 with every client, on the service, the strong peers and the floor."""
    rows = []
    for start in (servers.start_service, servers.start_strong_peers, servers.start_floor):
        with start() as server:
            for target, client in loadgen.CLIENT_RUNS:
                rows += [bench.load(server, target, 8, c, duration_s, client=client) for c in (1, 16)]
    return rows


def c16_rounds(bench: Bench, running: dict[str, servers.Server], rounds: int, duration_s: float) -> list[dict]:
    """K = 8 at c = 16 with httpx on each server in turn, round after round, the order rotating: the
    throughput and CPU ratios then compare runs seconds apart instead of minutes (rows carry ``round``)."""
    rows, names = [], list(running)
    for r in range(rounds):
        for name in names[r % len(names):] + names[:r % len(names)]:
            rows.append({**bench.load(running[name], "http-v1", 8, 16, duration_s, client="httpx"), "round": r})
    return rows


def raw_with_client_gaps(rows: list[dict], repeats: int) -> dict:
    """The raw ORT call, K = 8, with a pause before each call as long as the floor's c=1 round trip
    with each client: what a server answering one such client at a time gets from the model, whose
    caches and core go cold while it waits (the back-to-back call is the best case)."""
    out = {}
    for row in rows:
        if row.get("server") == "floor" and row["concurrency"] == 1:
            gap_s = row["p50_ms"] / 1000.0
            out[f"{row['target']}/{row['client']}"] = raw_ort.latency(MODEL, 8, repeats, gap_s=gap_s)
    return out


def wrk(server: servers.Server, k: int, concurrency: int, duration_s: float) -> dict | None:
    """The HTTP figure again, measured by wrk (POSTing the same body from a Lua script)."""
    if shutil.which("wrk") is None:
        return None
    with tempfile.TemporaryDirectory() as folder:
        body = Path(folder) / "body.json"
        body.write_bytes(payloads.forecast_body(k))
        script = Path(folder) / "post.lua"
        script.write_text(
            'wrk.method = "POST"\nwrk.headers["Content-Type"] = "application/json"\n'
            f'local f = io.open("{body}", "rb")\nwrk.body = f:read("*all")\nf:close()\n'
        )
        seconds = max(1, round(duration_s))
        done = subprocess.run(
            ["wrk", "-t1", f"-c{concurrency}", f"-d{seconds}s", "--latency", "-s", str(script),
             f"http://{server.http}/v1/forecast"],
            capture_output=True, text=True, timeout=seconds + 60,
        )
    result = report.parse_wrk(done.stdout)
    result.update(k=k, concurrency=concurrency, tool="wrk 1 thread")
    log(f"wrk c={concurrency}: p50 {result.get('p50_ms', 0):.3f} ms, {result.get('throughput_rps', 0):.0f}/s")
    return result


def run(args: argparse.Namespace) -> dict:
    bench = Bench(args.duration, args.warmup)
    results: dict = {
        "command": " ".join(["python", "benchmarks/latency.py", *sys.argv[1:]]),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "processor": platform.processor() or platform.machine()},
        "load_average_start": load_average(),
        "settings": {"duration_s": args.duration, "warmup_s": args.warmup, "concurrency": args.concurrency,
                     "ks": args.ks, "streams": args.streams},
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    import onnxruntime
    import torch

    results["versions"] = {"onnxruntime": onnxruntime.__version__, "torch": torch.__version__}
    results["model"] = str(MODEL.relative_to(REPO))
    results["model_card_description"] = json.loads((MODEL.parent / "model.json").read_text()).get("description", "")

    # 0. The machine itself, idle: how often it stalls a thread that wants to run
    log("machine stalls")
    results["machine_stalls"] = bench._child("machine_stalls.py", ["--seconds", str(1.0 if args.quick else 5.0)],
                                             timeout=60)

    # 1. Model level
    log("model level")
    results["model_level"] = model_latency.measure(MODEL, args.ks, [1, 2], args.model_repeats,
                                                   model_latency.torch_twin(MODEL), log=lambda line: None)

    # 2. The reference
    log("raw ONNX Runtime reference")
    results["raw"] = {str(k): raw_ort.latency(MODEL, k, args.raw_repeats) for k in args.ks}
    results["raw_throughput"] = [raw_ort.throughput(MODEL, 8, callers, max(1.0, args.duration / 2))
                                 for callers in (1, 2)]
    results["raw_paced"] = raw_ort.latency(MODEL, 8, max(15, int(args.duration * 10)), gap_s=1 / 15)
    results["raw_batched"] = [raw_ort.batched(MODEL, 8, b, max(20, args.raw_repeats // 4)) for b in (1, 4, 16)]

    # 3. Ways there
    if not args.skip_sweep:
        log("ways there: int8, codecs, server settings")
        results["int8"] = quantized.compare(MODEL, [8, 64], repeats=args.raw_repeats)
        results["codecs"] = codecs.compare((8, 64), repeats=max(100, args.raw_repeats))
        # Every setting once per round, rounds one after the other, so that a burst of load from
        # elsewhere on the machine hits one round of every setting rather than every round of one.
        sweep = {name: {"name": name, "env": env, "rounds": []} for name, env in SWEEP}
        for _ in range(args.sweep_rounds):
            for name, env in SWEEP:
                with servers.start_service(env) as server:
                    rows = [bench.load(server, "http-v1", 8, c, args.sweep_duration) for c in (1, 16)]
                    rows.append(bench.load(server, "grpc", 8, 16, args.sweep_duration))
                    metrics = server.get("/metrics").decode()
                sweep[name]["rounds"].append({"runs": rows, "mean_batch": report.mean_batch(metrics)})
        results["sweep"] = list(sweep.values())

    # 4a. One request taken apart, in process: what each step costs
    log("request steps")
    results["request_steps"] = bench._child("request_steps.py", [], timeout=300)
    log("request steps inside the running server")
    results["server_steps"] = bench._child("server_steps.py", ["--duration", str(args.duration)], timeout=600)

    # 4. + 5. Service level and streams, with the shipped defaults
    with servers.start_service() as server:
        log("service level")
        service = [bench.load(server, target, 8, c) for target in TARGETS for c in args.concurrency]
        for target in ("http-v1", "grpc"):
            service += [bench.load(server, target, k, 1) for k in args.ks if k != 8]
        service += [bench.load(server, "http-v1-binary", k, 1) for k in args.ks]
        results["service"] = service
        if 1 in args.ks and 64 in args.ks:
            log("K=64 against K=1, in alternating blocks")
            results["k_scaling"] = k_scaling.measure(server.http, server.grpc, rounds=4 if args.quick else 16)
        results["wrk"] = [r for r in (wrk(server, 8, c, args.duration) for c in (1, 16)) if r]
        log("streams")
        results["streams"] = [bench.streams(server, n) for n in args.streams]
        if not args.quick:
            results["streams"].append(bench.streams(server, max(args.streams), aligned=True))
        # The observations of each output period in one message (an ObservationBurst)
        results["streams"].append(bench.streams(server, max(args.streams), burst=BURST))
        if not args.quick:
            results["streams"].append(bench.streams(server, max(args.streams), aligned=True, burst=BURST))
        results["service_metrics"] = {"mean_batch": report.mean_batch(server.get("/metrics").decode())}
        cores = len(os.sched_getaffinity(0))
        results["processes"] = {"count": cores, "rows": spread_load(bench, server, max(args.streams), 1, service)}

    # 5b. The transport floor: uvicorn and grpc.aio alone, answering prebuilt bytes
    with servers.start_floor() as floor:
        log("transport floor")
        results["floor"] = [bench.load(floor, target, 8, c) for target in ("http-v1", "grpc") for c in (1, 16)]
        results["floor_streams"] = [bench.streams(floor, n) for n in args.streams]
        results["floor_streams"].append(bench.streams(floor, max(args.streams), burst=BURST))

    # 5c. One server process per core, beside the one process of section 4 under the same clients
    if cores > 1:
        with servers.start_service({"INTERACT_PROCESSES": str(cores)}) as server:
            log(f"{cores} server processes")
            results["processes"]["rows"] += spread_load(bench, server, max(args.streams), cores)

    # 6. The peer
    if not args.skip_peer:
        with servers.start_peer() as peer:
            log("peer")
            runs = [bench.load(peer, "http-v1", 8, c, args.peer_duration) for c in args.concurrency]
            runs += [bench.load(peer, "http-v1", k, 1, args.peer_duration) for k in args.ks if k not in (8,)]
            results["peer"] = runs

    # 7. The strong peers, the service and the floor, with the cheapest clients and the usual ones
    if not args.skip_peer:
        log("strong peers, with the clients people use")
        results["clients"] = clients_section(bench, args.peer_duration)
        log("the raw call with the idle gaps a c=1 client leaves")
        results["raw_gapped"] = raw_with_client_gaps(results["clients"], args.raw_repeats)
        with servers.start_service() as service, servers.start_strong_peers() as peer, servers.start_floor() as floor:
            log("what httpx costs each server, call by call")
            results["client_penalty"] = paired_clients.measure(
                {"service": service.http, "strong-peers": peer.http, "floor": floor.http})
            running = {"service": service, "strong-peers": peer, "floor": floor}
            log("c = 1 at the same moments: the raw call, the floor, the strong peer, the service")
            results["c1_gaps"] = c1_gaps.measure(
                running, **({"rounds": 2, "block": 6, "skip": 2} if args.quick else {"rounds": 16}))
            log("c = 16 with httpx: the service, the strong peer and the floor in turn")
            results["c16_rounds"] = c16_rounds(bench, running, 1 if args.quick else 4, args.sweep_duration)

    results["load_average_end"] = load_average()
    results["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "latency.md")
    parser.add_argument("--duration", type=float, default=4.0, help="measured seconds per service point")
    parser.add_argument("--warmup", type=float, default=1.0, help="seconds of load before measuring")
    parser.add_argument("--sweep-duration", type=float, default=3.0, help="measured seconds per sweep point")
    parser.add_argument("--sweep-rounds", type=int, default=2, help="times each setting is measured")
    parser.add_argument("--peer-duration", type=float, default=5.0, help="measured seconds per peer point")
    parser.add_argument("--concurrency", type=lambda s: [int(x) for x in s.split(",")], default=[1, 4, 16, 64])
    parser.add_argument("--ks", type=lambda s: [int(x) for x in s.split(",")], default=[1, 8, 64, 256])
    parser.add_argument("--streams", type=lambda s: [int(x) for x in s.split(",")], default=[1, 8, 32])
    parser.add_argument("--model-repeats", type=int, default=100)
    parser.add_argument("--raw-repeats", type=int, default=500)
    parser.add_argument("--skip-sweep", action="store_true")
    parser.add_argument("--skip-peer", action="store_true")
    parser.add_argument("--quick", action="store_true", help="tiny durations and lists: a smoke run")
    args = parser.parse_args(argv)
    if args.quick:
        args.duration, args.warmup, args.sweep_duration, args.peer_duration = 0.5, 0.2, 0.3, 0.5
        args.sweep_rounds = 1
        args.concurrency, args.ks, args.streams = [1, 4], [1, 8], [2]
        args.model_repeats, args.raw_repeats = 5, 20
    started = time.monotonic()
    results = run(args)
    results["wall_s"] = round(time.monotonic() - started, 1)
    report.write(results, args.out)
    log(f"wrote {args.out} (+ .json, .png) in {results['wall_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
