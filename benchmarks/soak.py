"""Soak: minutes of moderate, mixed load; zero errors and flat memory.

    python benchmarks/soak.py --minutes 5

Open-loop traffic of every kind a planner (or an operator) sends, at fixed rates (``--scale``
multiplies them all):

- HTTP ``/v1/forecast`` at K=8 (40/s) and K=64 (10/s), KServe JSON infer (5/s);
- gRPC unary ``Forecast`` at K=8 (20/s);
- 4 gRPC ``StreamForecast`` streams with observations at 15 Hz (a forecast each);
- ``/metrics`` every 2 s, ``/v2/health/ready`` every second.

Every answer must be a success (streams: forecasts, after the first second's "insufficient
history" statuses). Resident memory is sampled every second; its growth is measured from the end
of the warm-up to the end. The warm-up is the first quarter of the run, at most 70 s: the
``/v1/stats`` window keeps the last 60 s of samples by design, so memory rises for a minute before
it can be flat. Prints a JSON summary, with the memory at every tenth of the run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.payloads import forecast_body, grpc_request, http_request, kserve_json_body, scene  # noqa: E402
from benchmarks.reliability_harness import (  # noqa: E402
    ClientSaturated,
    HttpError,
    HttpPool,
    event_loop_runner,
    metric_sum,
    percentiles,
    proc_stats,
    scrape,
    start_server,
)

STREAMS = 4


class Soak:
    def __init__(self, server, duration_s: float, scale: float):
        self.server = server
        self.duration_s = duration_s
        self.scale = scale
        self.latency: dict[str, list[float]] = defaultdict(list)
        self.outcomes: dict[str, Counter] = defaultdict(Counter)
        self.errors: list[str] = []
        self.memory: list[tuple[float, int]] = []

    def _note(self, kind: str, ok: bool, seconds: float, detail: str = "") -> None:
        self.outcomes[kind]["ok" if ok else "error"] += 1
        if ok:
            self.latency[kind].append(seconds)
        elif len(self.errors) < 20:
            self.errors.append(f"{kind}: {detail}"[:300])

    async def _paced(self, rate_hz: float, end: float, call) -> None:
        """Calls at a steady rate (open loop), each in its own task so slow answers do not slow it."""
        if rate_hz <= 0:
            return
        start, i, tasks = time.perf_counter(), 0, set()
        while True:
            due = start + i / rate_hz
            if due >= end:
                break
            await asyncio.sleep(max(0.0, due - time.perf_counter()))
            task = asyncio.create_task(call())
            tasks.add(task)
            task.add_done_callback(tasks.discard)
            i += 1
        if tasks:
            await asyncio.wait(tasks, timeout=30)

    def _http(self, kind: str, request: bytes, pool: HttpPool):
        async def call():
            sent = time.perf_counter()
            try:
                response = await pool.send(request)
                self._note(kind, response.status == 200, time.perf_counter() - sent,
                           f"{response.status} {response.body[:200]!r}")
            except (HttpError, OSError, ClientSaturated) as error:
                self._note(kind, False, 0.0, repr(error))

        return call

    def _grpc_unary(self, stub, request):
        import grpc

        async def call():
            sent = time.perf_counter()
            try:
                await stub.Forecast(request, timeout=10)
                self._note("grpc_forecast_k8", True, time.perf_counter() - sent)
            except grpc.aio.AioRpcError as error:
                self._note("grpc_forecast_k8", False, 0.0, f"{error.code().name} {error.details()}")

        return call

    async def _stream(self, stub, end: float, index: int) -> None:
        import grpc

        from forecast_proto.interact.v1 import forecast_pb2 as pb

        def tensor(a):
            a = np.asarray(a, np.float32)
            return pb.Tensor(shape=a.shape, data=a.ravel().tolist())

        s = scene(8, seed=index)
        candidates = pb.CandidateSet(candidates=[pb.Candidate(id=f"c{i}", keypoints=tensor(g))
                                                 for i, g in enumerate(s["candidates"])])
        call = stub.StreamForecast(timeout=self.duration_s + 60)
        sent_at: dict[int, float] = {}

        async def write():
            await call.write(pb.StreamRequest(candidate_set=candidates))
            start, i = time.perf_counter(), 0
            while time.perf_counter() < end:
                t = i / 15.0
                await asyncio.sleep(max(0.0, start + t - time.perf_counter()))
                sent_at[i + 1] = time.perf_counter()  # message 0 was the candidate set
                await call.write(pb.StreamRequest(observation=pb.Observation(
                    t=t, human=tensor(s["human_history"][i % 15]), robot_keypoints=tensor(s["robot_history"][i % 15]))))
                i += 1
            await call.done_writing()

        writer = asyncio.create_task(write())
        try:
            async for response in call:
                code = response.status.code
                if code == pb.STREAM_STATUS_OK:
                    sent = sent_at.pop(response.message_index, None)
                    self._note("grpc_stream", True, time.perf_counter() - sent if sent else 0.0)
                elif code == pb.STREAM_STATUS_INSUFFICIENT_HISTORY and response.observation_t < 1.0:
                    self.outcomes["grpc_stream"]["warming"] += 1
                else:
                    self._note("grpc_stream", False, 0.0, f"{code} {response.status.message}")
        except grpc.aio.AioRpcError as error:
            self._note("grpc_stream", False, 0.0, f"{error.code().name} {error.details()}")
        await writer

    async def _memory(self, end: float) -> None:
        start = time.perf_counter()
        while time.perf_counter() < end:
            self.memory.append((time.perf_counter() - start, proc_stats(self.server.pid)["rss_kb"]))
            await asyncio.sleep(1.0)
        self.memory.append((time.perf_counter() - start, proc_stats(self.server.pid)["rss_kb"]))

    async def run(self) -> None:
        import grpc

        from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

        port, scale = self.server.http_port, self.scale
        end = time.perf_counter() + self.duration_s
        pool = HttpPool(port, limit=256)
        async with grpc.aio.insecure_channel(self.server.grpc) as channel:
            stub = pb_grpc.ForecastServiceStub(channel)
            jobs = [
                self._paced(40 * scale, end, self._http("http_forecast_k8", http_request(
                    "POST", "/v1/forecast", forecast_body(8)), pool)),
                self._paced(10 * scale, end, self._http("http_forecast_k64", http_request(
                    "POST", "/v1/forecast", forecast_body(64)), pool)),
                self._paced(5 * scale, end, self._http("http_kserve_infer", http_request(
                    "POST", "/v2/models/interact/infer", kserve_json_body(8)), pool)),
                self._paced(20 * scale, end, self._grpc_unary(stub, grpc_request(8))),
                self._paced(0.5, end, self._http("metrics", http_request("GET", "/metrics"), pool)),
                self._paced(1.0, end, self._http("ready", http_request("GET", "/v2/health/ready"), pool)),
                self._memory(end),
                *(self._stream(stub, end, i) for i in range(max(1, round(STREAMS * min(scale, 1.0))))),
            ]
            await asyncio.gather(*jobs)
        pool.close()


def run(minutes: float = 5.0, scale: float = 1.0) -> dict:
    duration_s = minutes * 60.0
    with start_server({"INTERACT_MAX_QUEUE": "64"}) as server, event_loop_runner() as runner:
        soak = Soak(server, duration_s, scale)
        started = time.perf_counter()
        runner.run(soak.run())
        elapsed = time.perf_counter() - started
        metrics = scrape(server.url)
        server_failures = metric_sum(metrics, "interact_requests_total") - metric_sum(
            metrics, "interact_requests_total", code="ok")
        open_streams = metric_sum(metrics, "interact_grpc_open_streams")
        code = server.stop()
    warmup_s = min(70.0, 0.25 * duration_s)
    after_warmup = [rss for t, rss in soak.memory if t >= warmup_s]
    baseline = after_warmup[0] if after_warmup else soak.memory[0][1]
    final = soak.memory[-1][1]
    peak = max(rss for _, rss in soak.memory)
    return {
        "minutes": minutes,
        "scale": scale,
        "seconds": round(elapsed, 1),
        "answers": {kind: dict(counter) for kind, counter in sorted(soak.outcomes.items())},
        "errors": sum(counter["error"] for counter in soak.outcomes.values()),
        "error_examples": soak.errors,
        "server_counted_failures": server_failures,
        "latency_ms": {kind: percentiles(values, (50, 99)) for kind, values in sorted(soak.latency.items())},
        "rss_kb": {"start": soak.memory[0][1], "after_warmup": baseline, "end": final, "peak": peak},
        "rss_growth_after_warmup": round((final - baseline) / baseline, 4),
        "warmup_s": warmup_s,
        "rss_kb_by_tenth": [rss for _, rss in soak.memory[:: max(1, len(soak.memory) // 10)]],
        "open_streams_after": open_streams,
        "exit_code": code,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--scale", type=float, default=1.0, help="multiplies every request rate")
    args = parser.parse_args(argv)
    summary = run(args.minutes, args.scale)
    print(json.dumps(summary, indent=2))
    return 0 if summary["errors"] == 0 and summary["rss_growth_after_warmup"] < 0.10 else 1


if __name__ == "__main__":
    raise SystemExit(main())
