"""Overload campaign: offered load at a multiple of capacity, for a bounded time, then back to normal.

    python benchmarks/overload.py --factor 3 --duration 10 --k 64 [--protocol grpc]

1. Light load (one client) gives the normal latency; a closed loop of ``workers + max_queue``
   clients gives the capacity (answers per second with the queue full).
2. An open loop sends ``factor x capacity`` requests per second for ``duration`` seconds, whatever
   the answers: the excess must be refused fast (503 ``overloaded``), the accepted requests must
   keep a bounded latency, and the server's resident memory must stay flat (sampled from /proc).
3. Right after, light load again: every request must succeed at the normal latency (recovery).

Prints one JSON document (the figures of RELIABILITY.md).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.payloads import forecast_body, grpc_request, http_request  # noqa: E402
from benchmarks.reliability_harness import (  # noqa: E402
    GrpcLoad,
    closed_loop,
    event_loop_runner,
    histogram_quantile,
    metric_sum,
    open_loop,
    proc_stats,
    scrape,
    start_server,
    summary,
)


async def _sample_memory(pid: int, every_s: float, out: list[int], stop: asyncio.Event) -> None:
    while not stop.is_set():
        out.append(proc_stats(pid)["rss_kb"])
        try:
            await asyncio.wait_for(stop.wait(), every_s)
        except asyncio.TimeoutError:
            pass


def _loops(protocol: str, server, k: int):
    """(closed loop, open loop) for one protocol, as functions of (concurrency|rate, seconds)."""
    if protocol == "grpc":
        load = GrpcLoad(server.grpc, grpc_request(k))
        return load.closed_loop, load.open_loop
    request = http_request("POST", "/v1/forecast", forecast_body(k))
    port = server.http_port
    return (lambda concurrency, seconds: closed_loop(port, request, concurrency, seconds),
            lambda rate, seconds: open_loop(port, request, rate, seconds))


def run(factor: float = 3.0, duration_s: float = 10.0, k: int = 64, workers: int = 1, max_queue: int = 8,
        light_s: float = 2.0, capacity_s: float = 3.0, env: dict | None = None, protocol: str = "http") -> dict:
    settings = {"INTERACT_WORKERS": str(workers), "INTERACT_MAX_QUEUE": str(max_queue), **(env or {})}
    with start_server(settings) as server, event_loop_runner() as runner:
        closed, opened = _loops(protocol, server, k)
        runner.run(closed(2, 1.0))  # warm the connections and the caches
        light = summary(runner.run(closed(1, light_s)))
        at_capacity = summary(runner.run(closed(workers + max_queue, capacity_s)))
        capacity = at_capacity["ok_per_s"]
        rate = factor * capacity
        before = proc_stats(server.pid)
        refused_before = metric_sum(scrape(server.url), "interact_requests_total", code="overloaded")
        memory: list[int] = []

        async def overload():
            stop = asyncio.Event()
            sampler = asyncio.create_task(_sample_memory(server.pid, 0.25, memory, stop))
            try:
                return await opened(rate, duration_s)
            finally:
                stop.set()
                await sampler

        started = time.perf_counter()
        samples = runner.run(overload())
        offered_s = time.perf_counter() - started
        recovery_samples = runner.run(closed(1, light_s))
        after = proc_stats(server.pid)
        metrics = scrape(server.url)
        refused_server = metric_sum(metrics, "interact_requests_total", code="overloaded") - refused_before
        refusal_server_ms = {f"p{q:g}": histogram_quantile(metrics, "interact_refusal_duration_seconds", q / 100,
                                                           protocol=protocol) for q in (50, 99)}
        code = server.stop()
    over = summary(samples)
    recovery = summary(recovery_samples)
    first = recovery_samples[0] if recovery_samples else None
    # "503 refused_stream": gRPC's HTTP/2 refused the call; "0 ClientSaturated": the generator's own
    # connection limit (no request was sent)
    expected = ("200", "503 overloaded", "503 refused_stream", "0 ClientSaturated")
    unexpected = {key: n for key, n in over["by_status"].items() if key not in expected}
    return {
        "settings": {"protocol": protocol, "k": k, "workers": workers, "max_queue": max_queue, "factor": factor,
                     "duration_s": duration_s},
        "light": light,
        "capacity": at_capacity,
        "offered_per_s": round(rate, 1),
        "overload": over,
        "overload_wall_s": round(offered_s, 2),
        "not_sent_client_saturated": over["by_status"].get("0 ClientSaturated", 0),
        "unexpected_answers": unexpected,
        "refused_counted_by_server": refused_server,
        "refusal_server_side_ms": refusal_server_ms,
        "rss_kb": {"before": before["rss_kb"], "max_during": max(memory) if memory else None, "after": after["rss_kb"]},
        "threads": {"before": before["threads"], "after": after["threads"]},
        "fds": {"before": before["fds"], "after": after["fds"]},
        "recovery": recovery,
        "recovery_first_request": None if first is None else {"status": first.status, "ms": round(first.latency * 1e3, 3)},
        "exit_code": code,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--factor", type=float, default=3.0, help="offered load / capacity")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of overload")
    parser.add_argument("--k", type=int, default=64, help="candidates per request")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--max-queue", type=int, default=8)
    parser.add_argument("--protocol", choices=("http", "grpc"), default="http")
    args = parser.parse_args(argv)
    result = run(args.factor, args.duration, args.k, args.workers, args.max_queue, protocol=args.protocol)
    print(json.dumps(result, indent=2))
    return 0 if not result["unexpected_answers"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
