"""The service of two checkouts side by side, under the same load at the same moment (an A/B on a shared machine).

    git worktree add /tmp/base <commit>
    python benchmarks/compare_trees.py --base /tmp/base            # this checkout against <commit>
    python benchmarks/compare_trees.py --base /tmp/base --streams 24 --rounds 3 --out /tmp/ab.json

On a machine whose other tenants take the CPU for seconds at a time, two runs a minute apart differ
by more than most code changes, so a figure from one run is no baseline for another. Here both
servers (each its own code and model store, on free loopback ports) run at once:

- unary: one client alternates calls between the two servers, call by call (gRPC ``Forecast`` with
  the blocking stub and HTTP ``POST /v1/forecast`` on a keep-alive socket, K = 8), so both see the
  same machine; latency percentiles and each server's CPU time per call;
- streams: ``stream_load.py`` against one server, then the other, ``--rounds`` times, alternating
  which goes first; p50/p99 per run, and the server's CPU time per observation, the figure the
  machine's noise moves least.

Prints a table, and writes the figures as JSON to ``--out`` if given.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads, servers  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


class HttpClient:
    """``POST /v1/forecast`` on one keep-alive connection; the answer read to its last byte."""

    def __init__(self, address: str, k: int, headers: dict[str, str] | None = None):
        host, port = address.rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.request = payloads.http_request("POST", "/v1/forecast", payloads.forecast_body(k), headers)

    def __call__(self) -> None:
        self.sock.sendall(self.request)
        data = b""
        while b"\r\n\r\n" not in data:
            data += self._recv()
        head, body = data.split(b"\r\n\r\n", 1)
        if not head.startswith(b"HTTP/1.1 200"):
            raise RuntimeError(head.split(b"\r\n", 1)[0].decode())
        lines = head.split(b"\r\n")
        length = next(int(line.split(b":", 1)[1]) for line in lines if line.lower().startswith(b"content-length"))
        while len(body) < length:
            body += self._recv()

    def _recv(self) -> bytes:
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise ConnectionError("server closed the connection")
        return chunk

    def close(self) -> None:
        self.sock.close()


def _grpc_client(address: str, k: int):
    import grpc

    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

    channel = grpc.insecure_channel(address)
    call, request = pb_grpc.ForecastServiceStub(channel).Forecast, payloads.grpc_request(k)
    return (lambda: call(request)), channel.close


def _summary(seconds: list[float], cpu_s: float) -> dict:
    ms = np.asarray(seconds) * 1e3
    p50, p90, p99 = np.percentile(ms, [50, 90, 99])
    return {"calls": len(ms), "p50_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
            "server_cpu_us_per_call": cpu_s / len(ms) * 1e6}


def unary(pair: dict[str, servers.Server], interface: str, calls: int, warmup: int, k: int) -> dict[str, dict]:
    """Calls alternating between the servers, one at a time."""
    clients = {}
    for name, server in pair.items():
        if interface == "grpc":
            clients[name] = _grpc_client(server.grpc, k)
        else:
            client = HttpClient(server.http, k)
            clients[name] = (client, client.close)
    try:
        for _ in range(warmup):
            for call, _ in clients.values():
                call()
        seconds = {name: [] for name in pair}
        cpu = {name: server.cpu_s() for name, server in pair.items()}
        for _ in range(calls):
            for name, (call, _) in clients.items():
                started = time.perf_counter()
                call()
                seconds[name].append(time.perf_counter() - started)
        return {name: _summary(seconds[name], server.cpu_s() - cpu[name]) for name, server in pair.items()}
    finally:
        for _, close in clients.values():
            close()


def streams(server: servers.Server, count: int, duration_s: float) -> dict:
    command = [sys.executable, str(REPO / "benchmarks" / "stream_load.py"), "--address", server.grpc,
               "--streams", str(count), "--duration", str(duration_s), "--warmup", "2"]
    cpu = server.cpu_s()
    done = subprocess.run(command, capture_output=True, text=True, timeout=duration_s + 120, cwd=REPO)
    if done.returncode != 0:
        raise RuntimeError(f"stream_load.py failed ({done.returncode}): {done.stderr[-2000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["server_cpu_us_per_observation"] = (server.cpu_s() - cpu) / max(1, result["observations_sent"]) * 1e6
    return result


def _commit(root: Path) -> str:
    done = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, required=True, help="the other checkout (e.g. a git worktree)")
    parser.add_argument("--head", type=Path, default=REPO, help="this checkout by default")
    parser.add_argument("--calls", type=int, default=1000, help="unary calls per server and interface")
    parser.add_argument("-k", "--candidates", type=int, default=8)
    parser.add_argument("--streams", type=int, default=16, help="streams per run (0: no stream runs)")
    parser.add_argument("--duration", type=float, default=5.0, help="measured seconds per stream run")
    parser.add_argument("--rounds", type=int, default=2, help="stream runs per server")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)

    results: dict = {"base": _commit(args.base), "head": _commit(args.head),
                     "load_average_start": [round(x, 2) for x in os.getloadavg()],
                     "unary": {}, "streams": {"base": [], "head": []}}
    with (servers.start_service(root=args.base, name="base") as base,
          servers.start_service(root=args.head, name="head") as head):
        pair = {"base": base, "head": head}
        for interface in ("grpc", "http"):
            results["unary"][interface] = unary(pair, interface, args.calls, max(50, args.calls // 10), args.candidates)
            for name, row in results["unary"][interface].items():
                print(f"{interface:4s} c=1 {name:4s}: p50 {row['p50_ms']:.3f} ms, p99 {row['p99_ms']:.3f} ms, "
                      f"server CPU {row['server_cpu_us_per_call']:.0f} us per call", flush=True)
        for round_ in range(args.rounds if args.streams else 0):
            order = ("base", "head") if round_ % 2 == 0 else ("head", "base")
            for name in order:
                row = streams(pair[name], args.streams, args.duration)
                results["streams"][name].append(row)
                print(f"{args.streams} streams {name:4s}: p50 {row.get('p50_ms', 0):.1f} ms, "
                      f"p99 {row.get('p99_ms', 0):.1f} ms, forecasts {row['forecasts']}/{row['expected_forecasts']}, "
                      f"server CPU {row['server_cpu_us_per_observation']:.0f} us per observation", flush=True)
    results["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
