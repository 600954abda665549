"""Clients that vanish mid-request or mid-stream: the server must keep nothing of them.

    python benchmarks/vanishing_clients.py --clients 1000

Each client does one of these and disappears (round robin):

- HTTP, half a body: the headers promise 20 kB, 100 bytes come, the connection closes;
- HTTP, no wait for the answer: a whole forecast request (K=64), then the connection closes;
- HTTP, nothing at all: connect, close;
- gRPC unary, cancelled: a forecast call (K=64) cancelled right after it is sent;
- gRPC stream, cancelled: observations and a candidate set sent, then the call cancelled;
- gRPC stream, connection dropped: a stream on its own channel, the channel closed under it.

Afterwards the server must be back where it started: no open streams, nothing in flight, no more
threads or file descriptors than before (the warm-up round creates what is created lazily), and a
normal request works. Prints a JSON summary.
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

from benchmarks.payloads import forecast_body, grpc_request, http_request  # noqa: E402
from benchmarks.reliability_harness import (  # noqa: E402
    event_loop_runner,
    metric_sum,
    proc_stats,
    scrape,
    start_server,
)

KINDS = ("http_half_body", "http_no_wait", "http_nothing", "grpc_unary_cancel", "grpc_stream_cancel", "grpc_stream_drop")


def _stream_messages():
    from forecast_proto.interact.v1 import forecast_pb2 as pb

    def tensor(a):
        a = np.asarray(a, np.float32)
        return pb.Tensor(shape=a.shape, data=a.ravel().tolist())

    candidates = pb.CandidateSet(candidates=[pb.Candidate(id=str(i), keypoints=tensor(np.full((2, 3), 0.1 * i)))
                                             for i in range(8)])
    messages = [pb.StreamRequest(candidate_set=candidates)]
    for i in range(20):
        messages.append(pb.StreamRequest(observation=pb.Observation(
            t=i / 15, human=tensor(np.full((9, 3), 0.5)), robot_keypoints=tensor(np.zeros((2, 3))))))
    return messages


class Vanisher:
    def __init__(self, http_port: int, grpc_target: str):
        import grpc

        from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

        self.grpc = grpc
        self.pb_grpc = pb_grpc
        self.http_port = http_port
        self.grpc_target = grpc_target
        body = forecast_body(64)
        self.full = http_request("POST", "/v1/forecast", body)
        head = http_request("POST", "/v1/forecast", b"")
        self.half = head.replace(b"Content-Length: 0", b"Content-Length: 20000") + b'{"human_history": [' + b"0," * 40
        self.unary = grpc_request(64)
        self.stream = _stream_messages()
        self.channel = None

    async def __aenter__(self):
        self.channel = self.grpc.aio.insecure_channel(self.grpc_target)
        return self

    async def __aexit__(self, *exc):
        await self.channel.close()

    async def _tcp(self, data: bytes | None) -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", self.http_port)
        if data:
            writer.write(data)
            await writer.drain()
        writer.transport.abort()  # a reset, not a polite close: the client is gone

    async def http_half_body(self):
        await self._tcp(self.half)

    async def http_no_wait(self):
        await self._tcp(self.full)

    async def http_nothing(self):
        await self._tcp(None)

    async def grpc_unary_cancel(self):
        call = self.pb_grpc.ForecastServiceStub(self.channel).Forecast(self.unary, timeout=10)
        await asyncio.sleep(0.001)
        call.cancel()

    async def _stream(self, channel, drop: bool):
        call = self.pb_grpc.ForecastServiceStub(channel).StreamForecast(timeout=10)
        for message in self.stream[:8]:
            await call.write(message)
        try:
            await asyncio.wait_for(call.read(), 1.0)  # a status or a forecast: the server holds the stream now
        except asyncio.TimeoutError:
            pass
        if drop:
            await channel.close(grace=None)
        else:
            call.cancel()

    async def grpc_stream_cancel(self):
        await self._stream(self.channel, drop=False)

    async def grpc_stream_drop(self):
        channel = self.grpc.aio.insecure_channel(self.grpc_target)
        try:
            await self._stream(channel, drop=True)
        finally:
            await channel.close()


async def _vanish(port: int, target: str, clients: int, concurrency: int) -> dict:
    counts = dict.fromkeys(KINDS, 0)
    errors: list[str] = []
    async with Vanisher(port, target) as vanisher:
        semaphore = asyncio.Semaphore(concurrency)

        async def one(i: int):
            kind = KINDS[i % len(KINDS)]
            async with semaphore:
                try:
                    await getattr(vanisher, kind)()
                    counts[kind] += 1
                except Exception as error:  # the client's own failure (e.g. refused): noted, not fatal
                    errors.append(f"{kind}: {type(error).__name__}: {error}"[:200])

        await asyncio.gather(*(one(i) for i in range(clients)))
    return {"by_kind": counts, "client_errors": len(errors), "client_error_examples": errors[:5]}


def _settled(server, timeout_s: float = 15.0) -> dict:
    """Wait until the server holds nothing; returns the gauges as last read."""
    end = time.monotonic() + timeout_s
    while True:
        metrics = scrape(server.url)
        gauges = {
            "open_streams": metric_sum(metrics, "interact_grpc_open_streams"),
            "in_flight": metric_sum(metrics, "interact_inflight_requests"),
            "queue_depth": metric_sum(metrics, "interact_queue_depth"),
        }
        if not any(gauges.values()) or time.monotonic() > end:
            return gauges
        time.sleep(0.05)


def _back_to(pid: int, before: dict, timeout_s: float = 5.0) -> dict:
    """The process's threads and descriptors once they are back to ``before`` (a transient helper
    thread or a socket closing may take a moment), or as they are after ``timeout_s``: a leak stays."""
    end = time.monotonic() + timeout_s
    time.sleep(0.5)
    while True:
        now = proc_stats(pid)
        if (now["threads"] <= before["threads"] and now["fds"] <= before["fds"]) or time.monotonic() > end:
            return now
        time.sleep(0.2)


def run(clients: int = 1000, concurrency: int = 16) -> dict:
    with start_server({"INTERACT_MAX_QUEUE": "64", "INTERACT_MAX_STREAMS": "256"}) as server, \
            event_loop_runner() as runner:
        # warm-up at the measured concurrency: threads created lazily under load exist before counting
        runner.run(_vanish(server.http_port, server.grpc, max(3 * len(KINDS), 2 * concurrency), concurrency))
        _settled(server)
        time.sleep(0.5)
        before = proc_stats(server.pid)
        started = time.perf_counter()
        result = runner.run(_vanish(server.http_port, server.grpc, clients, concurrency))
        elapsed = time.perf_counter() - started
        gauges = _settled(server)
        after = _back_to(server.pid, before)
        status = server.status("/v2/health/ready")
        import urllib.request

        request = urllib.request.Request(server.url + "/v1/forecast", data=forecast_body(4),
                                         headers={"content-type": "application/json"})
        with urllib.request.urlopen(request, timeout=10) as response:
            forecast_status = response.status
        metrics = scrape(server.url)
        internal = metric_sum(metrics, "interact_requests_total", code="internal")
        tracebacks = server.logs().count("Traceback")
        code = server.stop()
    return {
        "clients": clients,
        "seconds": round(elapsed, 2),
        **result,
        "after": gauges,
        "threads": {"before": before["threads"], "after": after["threads"]},
        "fds": {"before": before["fds"], "after": after["fds"]},
        "rss_kb": {"before": before["rss_kb"], "after": after["rss_kb"]},
        "ready_status": status,
        "forecast_status": forecast_status,
        "internal_errors": internal,
        "tracebacks_in_log": tracebacks,
        "exit_code": code,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=1000)
    parser.add_argument("--concurrency", type=int, default=16)
    args = parser.parse_args(argv)
    summary = run(args.clients, args.concurrency)
    print(json.dumps(summary, indent=2))
    leaked = any(summary["after"].values()) or summary["threads"]["after"] > summary["threads"]["before"] \
        or summary["fds"]["after"] > summary["fds"]["before"]
    return 1 if leaked else 0


if __name__ == "__main__":
    raise SystemExit(main())
