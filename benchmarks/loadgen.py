"""A closed-loop load generator: C clients, each sending its next request as soon as the last is answered.

    python benchmarks/loadgen.py --target http-v1 --address 127.0.0.1:8000 -k 8 -c 16 --duration 5

Prints one JSON object: latency percentiles (ms), throughput (requests/s), and error counts.

It runs in its own process so that its cost is not the server's. The clients are chosen to cost as
little as possible per call, so that the figures are the server's and not the client's:

- HTTP: raw keep-alive connections on a uvloop event loop (``asyncio.Protocol``): the request is
  prebuilt bytes, and a response is complete once ``Content-Length`` bytes of body arrived. About
  15 us of client time per call, against ~1 ms for an ``httpx`` call on this machine.
- gRPC: ``grpc.aio`` on one channel (one HTTP/2 connection, calls multiplexed; ``--channels N``:
  the clients spread over N channels, each its own connection, as N robots would be), or at
  concurrency 1 the blocking stub, which is the lower-latency client for sequential calls.

``--client`` picks the clients people use instead, to see the service as they do: ``httpx`` (one
keep-alive ``httpx.Client`` per client thread) for HTTP; for gRPC ``stub`` (the generated blocking
stub, one thread per client) or ``aio`` (``grpc.aio``, one channel).

Latency is from the request's first byte written to its last byte read (for ``--client`` clients:
from the call to its return). Only calls that start after
the warm-up and end before the measurement window closes are counted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads  # noqa: E402

TARGETS = ("http-v1", "http-v1-binary", "http-kserve-json", "http-kserve-binary", "grpc")
# http-v1-binary: the same /v1/forecast request, asking for the compact answer (forecasts as raw float32)
COMPACT_ANSWER = {"Accept": "application/octet-stream"}
CLIENTS = ("raw", "httpx", "stub", "aio")  # raw: the prebuilt-bytes HTTP loop; stub/aio: gRPC
# every (target, client) pair the benchmark compares servers with
CLIENT_RUNS = (("http-v1", "raw"), ("http-v1", "httpx"), ("grpc", "stub"), ("grpc", "aio"))


class Window:
    """The measurement window and the samples inside it."""

    def __init__(self, warmup_s: float, duration_s: float):
        self.created = now = time.perf_counter()
        self.start = now + warmup_s
        self.end = self.start + duration_s
        self.latencies: list[float] = []
        self.errors: dict[str, int] = {}
        self.answered = 0  # every answer, warm-up included (what the server spent its CPU on)

    def restart(self) -> None:
        """Start the warm-up and the measured seconds now (after the clients' own set-up)."""
        warmup_s, duration_s = self.start - self.created, self.end - self.start
        self.created = time.perf_counter()
        self.start = self.created + warmup_s
        self.end = self.start + duration_s

    def record(self, started: float, finished: float, error: str | None = None) -> None:
        self.answered += 1
        if started < self.start or finished > self.end:
            return
        if error is None:
            self.latencies.append(finished - started)
        else:
            self.errors[error] = self.errors.get(error, 0) + 1

    @property
    def over(self) -> bool:
        return time.perf_counter() >= self.end

    def summary(self) -> dict:
        seconds = self.end - self.start
        if not self.latencies:
            return {"requests": 0, "answered": self.answered, "errors": self.errors, "throughput_rps": 0.0}
        ms = np.asarray(self.latencies) * 1e3
        p50, p90, p99, p999 = np.percentile(ms, [50, 90, 99, 99.9])
        return {
            "requests": len(ms),
            "answered": self.answered,
            "errors": self.errors,
            "throughput_rps": len(ms) / seconds,
            "p50_ms": float(p50),
            "p90_ms": float(p90),
            "p99_ms": float(p99),
            "p999_ms": float(p999),
            "mean_ms": float(ms.mean()),
            "max_ms": float(ms.max()),
        }


# --- HTTP -----------------------------------------------------------------------------------------


class _HttpClient(asyncio.Protocol):
    """One keep-alive connection sending the same request over and over."""

    def __init__(self, request: bytes, window: Window, done: asyncio.Future):
        self.request = request
        self.window = window
        self.done = done
        self.buffer = bytearray()
        self.started = 0.0
        self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport
        self._send()

    def _send(self) -> None:
        if self.window.over:
            self.transport.close()
            return
        self.started = time.perf_counter()
        self.transport.write(self.request)

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        end = self.buffer.find(b"\r\n\r\n")
        if end < 0:
            return
        length = 0
        for line in bytes(self.buffer[:end]).lower().split(b"\r\n"):
            if line.startswith(b"content-length:"):
                length = int(line[15:])
        if len(self.buffer) < end + 4 + length:
            return
        finished = time.perf_counter()
        status = int(self.buffer[9:12])
        del self.buffer[: end + 4 + length]
        self.window.record(self.started, finished, None if status == 200 else f"http_{status}")
        self._send()

    def connection_lost(self, exc) -> None:
        if not self.done.done():
            self.done.set_result(exc)


async def _run_http(host: str, port: int, request: bytes, concurrency: int, window: Window) -> None:
    loop = asyncio.get_running_loop()
    finished = []
    for _ in range(concurrency):
        done = loop.create_future()
        await loop.create_connection(lambda done=done: _HttpClient(request, window, done), host, port)
        finished.append(done)
    await asyncio.gather(*finished)


# --- gRPC -----------------------------------------------------------------------------------------


def _run_httpx(url: str, request: bytes, concurrency: int, window: Window) -> None:
    """``concurrency`` threads, each with its own keep-alive ``httpx.Client``; the request's head and
    body are those of the prebuilt bytes."""
    import httpx

    head, body = request.split(b"\r\n\r\n", 1)
    lines = head.decode().split("\r\n")
    path = lines[0].split(" ")[1]
    headers = dict(line.split(": ", 1) for line in lines[1:] if not line.lower().startswith(("host:", "content-length:")))

    # made before the clock starts: a client's set-up costs tens of milliseconds
    opened = [httpx.Client(base_url=url, timeout=10.0) for _ in range(concurrency)]
    window.restart()

    def client() -> None:
        http = opened.pop()
        with http:
            while not window.over:
                started = time.perf_counter()
                try:
                    answer = http.post(path, content=body, headers=headers)
                    error = None if answer.status_code == 200 else f"http_{answer.status_code}"
                except httpx.HTTPError as failure:
                    error = type(failure).__name__
                window.record(started, time.perf_counter(), error)

    _in_threads(client, concurrency)


def _in_threads(client, concurrency: int) -> None:
    threads = [threading.Thread(target=client) for _ in range(concurrency)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()


def _run_grpc_blocking(address: str, request, window: Window, concurrency: int = 1) -> None:
    """``concurrency`` threads calling the generated blocking stub on one channel."""
    import grpc

    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

    with grpc.insecure_channel(address) as channel:
        call = pb_grpc.ForecastServiceStub(channel).Forecast

        def client() -> None:
            while not window.over:
                started = time.perf_counter()
                try:
                    call(request, timeout=10)
                    error = None
                except grpc.RpcError as failure:
                    error = f"grpc_{failure.code().name.lower()}"
                window.record(started, time.perf_counter(), error)

        _in_threads(client, concurrency)


def grpc_channel_options(separate: bool) -> list[tuple[str, int]]:
    """``separate``: a connection of the channel's own, not one shared with other channels to the
    same address (grpc shares them by default)."""
    return [("grpc.use_local_subchannel_pool", 1)] if separate else []


async def _run_grpc_async(address: str, request, concurrency: int, window: Window, channels: int = 1) -> None:
    import grpc

    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

    opened = [grpc.aio.insecure_channel(address, options=grpc_channel_options(channels > 1)) for _ in range(channels)]
    try:
        calls = [pb_grpc.ForecastServiceStub(channel).Forecast for channel in opened]

        async def client(call) -> None:
            while not window.over:
                started = time.perf_counter()
                try:
                    await call(request, timeout=10)
                    error = None
                except grpc.aio.AioRpcError as failure:
                    error = f"grpc_{failure.code().name.lower()}"
                window.record(started, time.perf_counter(), error)

        await asyncio.gather(*(client(calls[i % channels]) for i in range(concurrency)))
    finally:
        for channel in opened:
            await channel.close()


# --- entry ----------------------------------------------------------------------------------------


def http_request_for(target: str, k: int, model: str = "interact") -> bytes:
    if target in ("http-v1", "http-v1-binary"):
        headers = COMPACT_ANSWER if target == "http-v1-binary" else None
        return payloads.http_request("POST", "/v1/forecast", payloads.forecast_body(k), headers)
    if target == "http-kserve-json":
        return payloads.http_request("POST", f"/v2/models/{model}/infer", payloads.kserve_json_body(k))
    if target == "http-kserve-binary":
        body, header = payloads.kserve_binary_body(k)
        return payloads.http_request(
            "POST", f"/v2/models/{model}/infer", body, {payloads.HEADER_LENGTH: str(header)}
        )
    raise ValueError(target)


def run(target: str, address: str, k: int, concurrency: int, duration_s: float, warmup_s: float,
        channels: int = 1, client: str | None = None) -> dict:
    """One closed-loop run; the summary dict that ``main`` prints. ``client`` None: the cheapest
    client (raw bytes for HTTP; for gRPC the blocking stub at concurrency 1, else grpc.aio)."""
    host, port = address.rsplit(":", 1)
    window = Window(warmup_s, duration_s)
    if target == "grpc":
        client = client or ("stub" if concurrency == 1 else "aio")
        if client not in ("stub", "aio"):
            raise ValueError(f"gRPC clients are stub and aio, not {client}")
        request = payloads.grpc_request(k)
        if client == "stub":
            _run_grpc_blocking(address, request, window, concurrency)
        else:
            _event_loop(_run_grpc_async(address, request, concurrency, window, channels))
    else:
        client = client or "raw"
        if client not in ("raw", "httpx"):
            raise ValueError(f"HTTP clients are raw and httpx, not {client}")
        if client == "httpx":
            _run_httpx(f"http://{address}", http_request_for(target, k), concurrency, window)
        else:
            _event_loop(_run_http(host, int(port), http_request_for(target, k), concurrency, window))
    out = {"target": target, "k": k, "concurrency": concurrency, "client": client, **window.summary()}
    if client == "aio":
        out["channels"] = channels
    return out


def _event_loop(coroutine) -> None:
    try:
        import uvloop
    except ImportError:
        asyncio.run(coroutine)
        return
    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        runner.run(coroutine)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", choices=TARGETS, default="http-v1")
    parser.add_argument("--address", default="127.0.0.1:8000", help="host:port (the gRPC port for grpc)")
    parser.add_argument("-k", "--candidates", type=int, default=8)
    parser.add_argument("-c", "--concurrency", type=int, default=1)
    parser.add_argument("--duration", type=float, default=5.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=1.0, help="seconds before measuring")
    parser.add_argument("--channels", type=int, default=1, help="gRPC channels (connections) the clients share")
    parser.add_argument("--client", choices=CLIENTS, help="default: the cheapest (raw for HTTP, stub or aio for gRPC)")
    args = parser.parse_args(argv)
    result = run(args.target, args.address, args.candidates, args.concurrency, args.duration, args.warmup,
                 args.channels, args.client)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
