"""What the reliability campaigns share: a server process, cheap clients, process and metric readings.

The campaigns (``overload.py``, ``soak.py``, ``fuzz_http.py``, ``vanishing_clients.py``,
``reload_under_load.py``) and their CI-size tests use these so that a figure in RELIABILITY.md and
the assertion in a test come from the same code:

- ``start_server(env)``: ``python -m server`` on free loopback ports (``benchmarks.servers``, as the
  benchmarks start it), ready, stopped with SIGTERM.
- ``RawHttp``: one keep-alive HTTP/1.1 connection on asyncio with prebuilt request bytes, so that
  the client costs tens of microseconds per call and the figures are the server's.
- ``proc_stats(pid)``: resident memory, threads and open file descriptors from ``/proc``.
- ``scrape(url)``: ``/metrics`` as a dict of series to values.

Everything binds to 127.0.0.1 and every loop is bounded in count and time.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import os
import shutil
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import orjson

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks import servers  # noqa: E402


# --- the server ---------------------------------------------------------------------------------------


def start_server(
    env: Mapping[str, str] | None = None, args: Sequence[str] = (), wait: bool = True, timeout: float = 60.0
):
    """``python -m server`` as the benchmarks start it (``benchmarks.servers``), with the campaigns'
    fast start (one warm-up run) unless ``env`` says otherwise."""
    return servers.start_service({"INTERACT_WARMUP_RUNS": "1", **(env or {})}, timeout, args, wait)


# --- model stores with faults -----------------------------------------------------------------------


def copy_store(dest: Path, source: Path = REPO / "model_store") -> Path:
    """A private copy of a model store (the bundled one by default) to break or change."""
    shutil.copytree(source, dest, ignore=shutil.ignore_patterns("examples"))
    return dest


def add_version(store: Path, source_model: str, source_version: int, version: int, *, model: str | None = None) -> Path:
    """``<source_model>/<source_version>`` copied to ``<model>/<version>``, its card renamed and
    renumbered to match (the graph is the same bytes, so its sha256 still matches)."""
    name = model or source_model
    source, dest = store / source_model / str(source_version), store / name / str(version)
    staging = store / f".staging-{name}-{version}"  # hidden from the store until complete
    shutil.copytree(source, staging)
    card = orjson.loads((staging / "model.json").read_bytes())
    card["name"], card["version"] = name, version
    (staging / "model.json").write_bytes(orjson.dumps(card, option=orjson.OPT_INDENT_2))
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.rename(staging, dest)
    return dest


def graph_path(version_dir: Path) -> Path:
    card = orjson.loads((version_dir / "model.json").read_bytes())
    return version_dir / card["graph"]["file"]


def tamper_graph(version_dir: Path) -> None:
    """Flip one byte in the middle of the graph: its sha256 no longer matches the card."""
    path = graph_path(version_dir)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def truncate_graph(version_dir: Path, keep: float = 0.5) -> None:
    path = graph_path(version_dir)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def break_card(version_dir: Path) -> None:
    """A card that is not JSON at all."""
    (version_dir / "model.json").write_text('{"schema_version": 1, "name": ')


def reseal_card(version_dir: Path) -> None:
    """Make the card's sha256 and size match whatever the graph file holds now (a consistent card
    around a graph that may not parse: the check after the hash has to catch it)."""
    card_path = version_dir / "model.json"
    card = orjson.loads(card_path.read_bytes())
    data = graph_path(version_dir).read_bytes()
    card["graph"]["sha256"] = hashlib.sha256(data).hexdigest()
    card["graph"]["bytes"] = len(data)
    card_path.write_bytes(orjson.dumps(card, option=orjson.OPT_INDENT_2))


# --- readings -----------------------------------------------------------------------------------------


def proc_stats(pid: int) -> dict[str, int]:
    """Resident memory (kB), threads and open file descriptors of a process, from /proc."""
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return {
        "rss_kb": int(fields["VmRSS"].split()[0]),
        "threads": int(fields["Threads"]),
        "fds": len(os.listdir(f"/proc/{pid}/fd")),
    }


def scrape(url: str) -> dict[str, float]:
    """``/metrics`` as {series with labels: value}."""
    with urllib.request.urlopen(url + "/metrics", timeout=5) as response:
        text = response.read().decode()
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            series, _, value = line.rpartition(" ")
            out[series] = float(value)
    return out


def metric_sum(metrics: Mapping[str, float], name: str, **labels: str) -> float:
    """Sum of every series of ``name`` whose labels include ``labels``."""
    total = 0.0
    for series, value in metrics.items():
        base, _, rest = series.partition("{")
        if base != name:
            continue
        if all(f'{k}="{v}"' in rest for k, v in labels.items()):
            total += value
    return total


def histogram_quantile(metrics: Mapping[str, float], name: str, q: float, **labels: str) -> float | None:
    """A quantile (ms) of a Prometheus histogram, as PromQL's histogram_quantile estimates it."""
    buckets = []
    for series, value in metrics.items():
        base, _, rest = series.partition("{")
        if base == name + "_bucket" and all(f'{k}="{v}"' in rest for k, v in labels.items()):
            bound = rest.split('le="', 1)[1].split('"', 1)[0]
            buckets.append((float("inf") if bound == "+Inf" else float(bound), value))
    buckets.sort()
    if not buckets or buckets[-1][1] == 0:
        return None
    rank, lower, below = q * buckets[-1][1], 0.0, 0.0
    for bound, count in buckets:
        if count >= rank:
            if bound == float("inf"):
                return round(lower * 1e3, 3)
            return round((lower + (bound - lower) * (rank - below) / max(count - below, 1e-12)) * 1e3, 3)
        lower, below = bound, count
    return None


def percentiles(values: Sequence[float], qs: Sequence[float] = (50, 90, 99, 99.9)) -> dict[str, float]:
    """Percentiles in milliseconds of values in seconds (empty: {})."""
    if not len(values):
        return {}
    array = np.asarray(values) * 1e3
    out = {f"p{q:g}": round(float(np.percentile(array, q)), 3) for q in qs}
    out["max"] = round(float(array.max()), 3)
    return out


# --- a cheap HTTP client --------------------------------------------------------------------------------


class HttpError(Exception):
    """The connection broke before a whole response arrived."""


class ClientSaturated(Exception):
    """The load generator itself ran out of connections (the server was too slow to free them):
    no request was sent, so this is not an answer of the server's."""


@dataclass
class Response:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self):
        return orjson.loads(self.body)


class RawHttp:
    """One keep-alive HTTP/1.1 connection; one request at a time; Content-Length responses only."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        self.reader = reader
        self.writer = writer

    @classmethod
    async def open(cls, port: int, host: str = "127.0.0.1") -> "RawHttp":
        reader, writer = await asyncio.open_connection(host, port)
        return cls(reader, writer)

    async def send(self, request: bytes) -> Response:
        self.writer.write(request)
        try:
            head = await self.reader.readuntil(b"\r\n\r\n")
        except (asyncio.IncompleteReadError, ConnectionError) as error:
            raise HttpError(f"connection closed before a response: {error!r}") from None
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split(" ", 2)[1])
        headers = {}
        for line in lines[1:]:
            if ":" in line:
                key, _, value = line.partition(":")
                headers[key.strip().lower()] = value.strip()
        length = int(headers.get("content-length", "0"))
        try:
            body = await self.reader.readexactly(length) if length else b""
        except (asyncio.IncompleteReadError, ConnectionError) as error:
            raise HttpError(f"connection closed mid-body: {error!r}") from None
        if headers.get("connection", "").lower() == "close":
            self.close()
        return Response(status, headers, body)

    @property
    def closed(self) -> bool:
        return self.writer.is_closing()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.writer.close()


class HttpPool:
    """Keep-alive connections to one server, reused; a broken one is dropped and replaced.

    Like any HTTP client's pool, it does not reuse a connection that has been idle long enough for
    the server to close it (uvicorn's keep-alive is 5 s): that would be a race of the client's."""

    MAX_IDLE_S = 2.0

    def __init__(self, port: int, limit: int = 256):
        self.port = port
        self.limit = limit
        self.idle: list[tuple[RawHttp, float]] = []
        self.open = 0

    async def prewarm(self, n: int) -> None:
        """Open ``n`` connections now, so that a load run measures requests, not a storm of connects."""
        opened = await asyncio.gather(*(RawHttp.open(self.port) for _ in range(min(n, self.limit - self.open))))
        now = time.monotonic()
        self.idle.extend((conn, now) for conn in opened)
        self.open += len(opened)

    def _reusable(self) -> RawHttp | None:
        now = time.monotonic()
        while self.idle:
            conn, since = self.idle.pop()
            if now - since < self.MAX_IDLE_S and not conn.closed and not conn.reader.at_eof():
                return conn
            conn.close()
            self.open -= 1
        return None

    async def send(self, request: bytes) -> Response:
        conn = self._reusable()
        if conn is None:
            if self.open >= self.limit:
                raise ClientSaturated(f"all {self.limit} client connections busy")
            self.open += 1
            try:
                conn = await RawHttp.open(self.port)
            except OSError:
                self.open -= 1
                raise
        try:
            response = await conn.send(request)
        except BaseException:
            conn.close()
            self.open -= 1
            raise
        if conn.closed:
            self.open -= 1
        else:
            self.idle.append((conn, time.monotonic()))
        return response

    def close(self) -> None:
        for conn, _ in self.idle:
            conn.close()
        self.idle.clear()


@dataclass
class Sample:
    """One request of a load run (times from time.perf_counter(), seconds)."""

    scheduled: float
    sent: float
    done: float
    status: int  # 0: no response (transport error)
    code: str = ""  # the error body's code, for non-200 answers

    @property
    def latency(self) -> float:
        return self.done - self.sent


def error_code(response: Response) -> str:
    if response.status == 200:
        return ""
    try:
        return str(response.json().get("code", ""))
    except Exception:
        return "unparsed"


async def closed_loop(port: int, request: bytes, concurrency: int, duration_s: float) -> list[Sample]:
    """``concurrency`` clients, each sending its next request as soon as the last is answered."""
    pool = HttpPool(port, limit=concurrency + 4)
    end = time.perf_counter() + duration_s
    samples: list[Sample] = []

    async def client():
        while time.perf_counter() < end:
            sent = time.perf_counter()
            try:
                response = await pool.send(request)
                samples.append(Sample(sent, sent, time.perf_counter(), response.status, error_code(response)))
            except (HttpError, OSError, ClientSaturated) as error:
                samples.append(Sample(sent, sent, time.perf_counter(), 0, type(error).__name__))

    await asyncio.gather(*(client() for _ in range(concurrency)))
    pool.close()
    return samples


async def open_loop(port: int, request: bytes, rate_hz: float, duration_s: float, max_connections: int = 512,
                    prewarm: int = 256) -> list[Sample]:
    """Requests sent at ``rate_hz`` whatever the answers (as many connections as that takes; the
    first ``prewarm`` are opened before the clock starts, as a fleet of long-lived clients would)."""
    pool = HttpPool(port, limit=max_connections)
    await pool.prewarm(prewarm)
    samples: list[Sample] = []
    tasks = set()
    start = time.perf_counter()
    count = int(rate_hz * duration_s)

    async def one(scheduled: float):
        sent = time.perf_counter()
        try:
            response = await pool.send(request)
            samples.append(Sample(scheduled, sent, time.perf_counter(), response.status, error_code(response)))
        except (HttpError, OSError, ClientSaturated) as error:
            samples.append(Sample(scheduled, sent, time.perf_counter(), 0, type(error).__name__))

    for i in range(count):
        scheduled = start + i / rate_hz
        delay = scheduled - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        task = asyncio.create_task(one(scheduled))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
    if tasks:
        await asyncio.wait(tasks, timeout=30)
    pool.close()
    return samples


class GrpcLoad:
    """The gRPC counterpart of the HTTP loops: unary Forecast calls over a few channels. A sample's
    status is 200 for OK and 503 (code ``overloaded``) for RESOURCE_EXHAUSTED, as over HTTP."""

    def __init__(self, target: str, request, channels: int = 4):
        self.target = target
        self.request = request
        self.channels_n = channels

    async def _call(self, stub, scheduled: float, samples: list) -> None:
        import grpc

        sent = time.perf_counter()
        try:
            await stub.Forecast(self.request, timeout=30)
            samples.append(Sample(scheduled, sent, time.perf_counter(), 200))
        except grpc.aio.AioRpcError as error:
            if error.code() is grpc.StatusCode.RESOURCE_EXHAUSTED:
                samples.append(Sample(scheduled, sent, time.perf_counter(), 503, "overloaded"))
            elif error.code() is grpc.StatusCode.UNAVAILABLE and "RST_STREAM" in (error.details() or ""):
                # HTTP/2 refused the stream (past the server's max_concurrent_streams): a refusal too
                samples.append(Sample(scheduled, sent, time.perf_counter(), 503, "refused_stream"))
            else:
                samples.append(Sample(scheduled, sent, time.perf_counter(), 0, error.code().name))

    async def _stubs(self):
        import grpc

        from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

        channels = [grpc.aio.insecure_channel(self.target) for _ in range(self.channels_n)]
        return channels, [pb_grpc.ForecastServiceStub(c) for c in channels]

    async def closed_loop(self, concurrency: int, duration_s: float) -> list[Sample]:
        channels, stubs = await self._stubs()
        samples: list[Sample] = []
        end = time.perf_counter() + duration_s

        async def client(i: int):
            while time.perf_counter() < end:
                await self._call(stubs[i % len(stubs)], time.perf_counter(), samples)

        await asyncio.gather(*(client(i) for i in range(concurrency)))
        for channel in channels:
            await channel.close()
        return samples

    async def open_loop(self, rate_hz: float, duration_s: float) -> list[Sample]:
        channels, stubs = await self._stubs()
        samples: list[Sample] = []
        tasks = set()
        start = time.perf_counter()
        for i in range(int(rate_hz * duration_s)):
            scheduled = start + i / rate_hz
            delay = scheduled - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            task = asyncio.create_task(self._call(stubs[i % len(stubs)], scheduled, samples))
            tasks.add(task)
            task.add_done_callback(tasks.discard)
        if tasks:
            await asyncio.wait(tasks, timeout=30)
        for channel in channels:
            await channel.close()
        return samples


def event_loop_runner():
    """uvloop when it is installed (a cheaper client), else asyncio's loop."""
    try:
        import uvloop
    except ImportError:
        return asyncio.Runner()
    return asyncio.Runner(loop_factory=uvloop.new_event_loop)


def summary(samples: Sequence[Sample]) -> dict:
    """Counts by status/code and latency percentiles of the 200s and of the refusals."""
    by_status: dict[str, int] = {}
    for s in samples:
        key = str(s.status) + (f" {s.code}" if s.code else "")
        by_status[key] = by_status.get(key, 0) + 1
    ok = [s.latency for s in samples if s.status == 200]
    refused = [s.latency for s in samples if s.status == 503]
    span = (max(s.done for s in samples) - min(s.sent for s in samples)) if samples else 0.0
    return {
        "requests": len(samples),
        "by_status": dict(sorted(by_status.items())),
        "ok_per_s": round(len(ok) / span, 1) if span else 0.0,
        "ok_ms": percentiles(ok),
        "refused_ms": percentiles(refused),
    }
