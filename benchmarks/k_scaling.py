"""K = 64 against K = 1 at c = 1, both measured at the same moments.

    python benchmarks/k_scaling.py        # starts the service, ~40 s; prints one JSON object

On a machine whose speed drifts from one minute to the next, K = 1 measured now and K = 64 measured
a minute later differ by the drift as well as by K. Here one client per (interface, K) keeps its own
connection, and blocks of ``block`` calls go to each in turn, round after round, so every pair sees
the same moments; within a block the same request repeats, as a planner's next call repeats its
last one. The first ``skip`` calls of a block (the switch from the other request) are not counted.
Interfaces: ``POST /v1/forecast`` with the JSON answer and with the binary one (raw keep-alive
socket), and gRPC ``Forecast`` (the blocking stub), as ``make bench``'s c = 1 rows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import servers  # noqa: E402
from benchmarks.compare_trees import HttpClient, _grpc_client  # noqa: E402

BINARY = {"Accept": "application/octet-stream"}


def _client(http: str, grpc: str, target: str, k: int):
    if target == "grpc":
        return _grpc_client(grpc, k)
    client = HttpClient(http, k, BINARY if target == "http-v1-binary" else None)
    return client, client.close


def measure(http: str, grpc: str, ks: tuple[int, int] = (1, 64), rounds: int = 16, block: int = 25, skip: int = 5,
            targets: tuple[str, ...] = ("http-v1", "http-v1-binary", "grpc")) -> dict[str, dict]:
    """{target: {"k1_p50_ms", "k64_p50_ms", "ratio", "calls"}} (keys named after ``ks``) for the service
    at the addresses ``http`` and ``grpc`` ("host:port")."""
    clients = {(target, k): _client(http, grpc, target, k) for target in targets for k in ks}
    seconds = {pair: [] for pair in clients}
    try:
        for _ in range(rounds):
            for pair, (call, _) in clients.items():
                for i in range(block):
                    started = time.perf_counter()
                    call()
                    if i >= skip:
                        seconds[pair].append(time.perf_counter() - started)
    finally:
        for _, close in clients.values():
            close()
    small, large = ks
    out = {}
    for target in targets:
        p50 = {k: float(np.median(seconds[target, k])) * 1e3 for k in ks}
        out[target] = {f"k{small}_p50_ms": p50[small], f"k{large}_p50_ms": p50[large],
                       "ratio": p50[large] / p50[small], "calls": len(seconds[target, small]),
                       "block": block, "rounds": rounds}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=16)
    parser.add_argument("--block", type=int, default=25)
    args = parser.parse_args(argv)
    with servers.start_service() as server:
        print(json.dumps(measure(server.http, server.grpc, rounds=args.rounds, block=args.block)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
