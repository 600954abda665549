"""The c = 1 targets measured at the same moments: the raw ORT call, the floor, the strong peer, the service.

    python benchmarks/c1_gaps.py        # starts the three servers, ~20 s; prints one JSON object

A c = 1 target compares the service's p50 with the transport floor's plus the raw ORT call's. Measured
minutes apart, the three differ by the machine's drift as well (the raw call alone has taken 0.55 ms in
one part of a run and 1.07 ms in another). Here every (server, client) pair and the raw call take
blocks of ``block`` calls in turn, round after round, as ``k_scaling.py`` does, so that all see the same
moments; the first ``skip`` calls of a block are not counted. Back to back within a block, as a planner
calling one forecast after another. Clients: the raw keep-alive socket and httpx over HTTP
``/v1/forecast``, and ``grpc.aio`` (one channel, on uvloop) over gRPC ``Forecast``. The raw call runs
in this process, on a session with the server's thread settings.

``gaps`` gives, for each server and client, p50 minus the floor's p50 with that client minus the raw
call's: what the service's own code costs a lone request, and beside it what the strong peer's costs,
a server that only parses, runs the model and writes the answer.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads, raw_ort, servers  # noqa: E402
from benchmarks.compare_trees import HttpClient  # noqa: E402
from benchmarks.paired_clients import HttpxClient  # noqa: E402

CLIENTS = ("raw", "httpx", "aio")
SERVERS = ("service", "strong-peers", "floor")


class AioClient:
    """gRPC ``Forecast`` through ``grpc.aio`` on one channel; its blocks run on one event loop."""

    def __init__(self, runner: asyncio.Runner, address: str, k: int):
        import grpc

        from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

        self.runner = runner
        self.request = payloads.grpc_request(k)

        async def open_channel():
            return grpc.aio.insecure_channel(address)

        self.channel = runner.run(open_channel())
        self.call = pb_grpc.ForecastServiceStub(self.channel).Forecast

    def block(self, calls: int) -> list[float]:
        async def timed() -> list[float]:
            seconds = []
            for _ in range(calls):
                started = time.perf_counter()
                await self.call(self.request, timeout=10)
                seconds.append(time.perf_counter() - started)
            return seconds

        return self.runner.run(timed())

    def close(self) -> None:
        self.runner.run(self.channel.close())


class SyncBlock:
    """Blocks of a plain call (an HTTP client, the raw ORT call)."""

    def __init__(self, call, close=lambda: None):
        self.call, self.close = call, close

    def block(self, calls: int) -> list[float]:
        seconds = []
        for _ in range(calls):
            started = time.perf_counter()
            self.call()
            seconds.append(time.perf_counter() - started)
        return seconds


def _runner() -> asyncio.Runner:
    try:
        import uvloop
    except ImportError:
        return asyncio.Runner()
    return asyncio.Runner(loop_factory=uvloop.new_event_loop)


def measure(running: dict[str, servers.Server], k: int = 8, rounds: int = 8, block: int = 60, skip: int = 10,
            model: Path = servers.REPO / "model_store" / "interact" / "1" / "model.onnx") -> dict:
    """{"p50_ms": {pair: ms}, "gaps": {server: {client: {"p50_ms", "min_ms", "max_ms"}}}, ...} for the
    ``running`` servers by name ("service", "strong-peers", "floor"; the floor is required). The gap's p50
    comes from the pooled calls; min and max are over the rounds, each from that round's blocks."""
    session = raw_ort.session(model)
    feeds = raw_ort._feeds(session, k)
    runner = _runner()
    pairs: dict[str, object] = {"raw": SyncBlock(lambda: session.run(None, feeds))}
    try:
        for name, server in running.items():
            http = HttpClient(server.http, k)
            pairs[f"{name}/raw"] = SyncBlock(http, http.close)
            pooled = HttpxClient(server.http, k)
            pairs[f"{name}/httpx"] = SyncBlock(pooled, pooled.close)
            pairs[f"{name}/aio"] = AioClient(runner, server.grpc, k)
        for pair in pairs.values():
            pair.block(skip)
        seconds = {name: [] for name in pairs}
        per_round = []
        for _ in range(rounds):
            medians = {}
            for name, pair in pairs.items():
                counted = pair.block(block)[skip:]
                seconds[name] += counted
                medians[name] = float(np.median(counted)) * 1e3
            per_round.append(medians)
    finally:
        for pair in pairs.values():
            pair.close()
        runner.close()
    p50 = {name: float(np.median(s)) * 1e3 for name, s in seconds.items()}

    def gap(medians: dict, name: str, client: str) -> float:
        return medians[f"{name}/{client}"] - medians[f"floor/{client}"] - medians["raw"]

    gaps = {
        name: {client: {"p50_ms": gap(p50, name, client),
                        "min_ms": min(gap(m, name, client) for m in per_round),
                        "max_ms": max(gap(m, name, client) for m in per_round)}
               for client in CLIENTS}
        for name in running if name != "floor"
    }
    return {"p50_ms": p50, "gaps": gaps, "k": k, "rounds": rounds, "block": block, "skip": skip,
            "calls": rounds * (block - skip)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--block", type=int, default=60)
    parser.add_argument("-k", "--candidates", type=int, default=8)
    args = parser.parse_args(argv)
    with servers.start_service() as service, servers.start_strong_peers() as peer, servers.start_floor() as floor:
        running = {"service": service, "strong-peers": peer, "floor": floor}
        print(json.dumps(measure(running, args.candidates, args.rounds, args.block)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
