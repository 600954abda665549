"""What the client itself costs: the same request through two clients, to several servers, call by call.

    python benchmarks/paired_clients.py            # the service, the strong peer and the floor, ~30 s

Measured one server after another, a client's cost over the raw-socket loop moves with the
machine's state from one minute to the next by as much as it differs between servers. Here every
call goes to the next (server, client) pair in turn, each on its own keep-alive connection, so all
pairs see the same moments: ``penalty_ms`` (httpx p50 minus the raw loop's, on the same server)
is then what httpx costs with that server. A server whose penalty is far above the floor's makes
ordinary clients wait for something the raw loop does not trigger (a stall between reads, a
delayed ACK); the same penalty everywhere is httpx's own work.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads, servers  # noqa: E402
from benchmarks.compare_trees import HttpClient  # noqa: E402


class HttpxClient:
    """``POST /v1/forecast`` through one ``httpx.Client`` (its connection pool keeps the connection)."""

    def __init__(self, address: str, k: int):
        import httpx

        self.client = httpx.Client(base_url=f"http://{address}")
        self.body = payloads.forecast_body(k)

    def __call__(self) -> None:
        answer = self.client.post("/v1/forecast", content=self.body, headers={"content-type": "application/json"})
        if answer.status_code != 200:
            raise RuntimeError(f"HTTP {answer.status_code}: {answer.text[:200]}")

    def close(self) -> None:
        self.client.close()


def measure(addresses: dict[str, str], k: int = 8, calls: int = 500, warmup: int = 50) -> dict[str, dict]:
    """{server: {raw_p50_ms, httpx_p50_ms, penalty_ms}} for the HTTP ``addresses`` given by name."""
    pairs = {}
    for name, address in addresses.items():
        pairs[name, "raw"] = HttpClient(address, k)
        pairs[name, "httpx"] = HttpxClient(address, k)
    try:
        for _ in range(warmup):
            for call in pairs.values():
                call()
        seconds = {pair: [] for pair in pairs}
        for _ in range(calls):
            for pair, call in pairs.items():
                started = time.perf_counter()
                call()
                seconds[pair].append(time.perf_counter() - started)
    finally:
        for client in pairs.values():
            client.close()
    p50 = {pair: float(np.median(s)) * 1e3 for pair, s in seconds.items()}
    return {name: {"raw_p50_ms": p50[name, "raw"], "httpx_p50_ms": p50[name, "httpx"],
                   "penalty_ms": p50[name, "httpx"] - p50[name, "raw"], "calls": calls}
            for name in addresses}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=500, help="calls per server and client")
    parser.add_argument("-k", "--candidates", type=int, default=8)
    args = parser.parse_args(argv)
    with servers.start_service() as service, servers.start_strong_peers() as peer, servers.start_floor() as floor:
        addresses = {"service": service.http, "strong-peers": peer.http, "floor": floor.http}
        print(json.dumps(measure(addresses, args.candidates, args.calls)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
