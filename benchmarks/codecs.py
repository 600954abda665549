"""Per-request costs outside the model, before and after each change (microseconds, in process).

    python benchmarks/codecs.py

Each pair times the earlier way and the current one on the benchmark's scene:
- gRPC tensor in: reading ``repeated float`` one value at a time vs ``np.frombuffer`` on the
  message's packed bytes (``server.grpc_api.convert.tensor_to_array``).
- gRPC forecast out: ``Tensor(data=array.tolist())`` per candidate vs wire bytes parsed in C
  (``convert.result_to_response``).
- clearance: broadcasting over a trailing axis of 3 in float64 vs coordinate-major float32
  (``server.core.scoring.clearance``).
- JSON out: orjson's own numpy writer vs a vectorised fixed-point writer (numpy digit tables, kept
  here only to show why it was not adopted: it is slower than orjson).
- the HTTP route: a FastAPI route vs a plain Starlette route, for an endpoint that reads the body
  and answers (one ASGI call in process, no network).
- the executor round trip from asyncio, for a model that does nothing: ``asyncio.wrap_future`` +
  ``asyncio.wait_for`` vs ``Executor.run`` (``call_soon_threadsafe`` and a deadline timer), and
  ``Executor.run`` for a caller alone (computed on the loop, after its settle turns).
- parsing a ``/v1/forecast`` document into arrays (``server.http.codec`` and ``server.core.checks``), after only.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from pathlib import Path

import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads  # noqa: E402


def median_us(fn, repeats: int = 2000, warmup: int = 50) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - started)
    return float(np.median(samples) * 1e6)


# --- the earlier ways ---------------------------------------------------------------------------


def clearance_broadcast(human_future, robot_last, candidates, rate_hz):
    k, horizon = human_future.shape[:2]
    start = robot_last.astype(np.float64)
    fraction = (np.arange(1, horizon + 1, dtype=np.float64) / horizon)[None, :, None, None]
    robot = start + fraction * (candidates.astype(np.float64)[:, None] - start)
    gaps = human_future[:, :, :, None, :] - robot[:, :, None, :, :]
    squared = np.einsum("khjpc,khjpc->khjp", gaps, gaps).reshape(k, horizon, -1).min(axis=2)
    frame = squared.argmin(axis=1)
    return np.sqrt(squared[np.arange(k), frame]), (frame + 1) / float(rate_hz)


_PAIRS = np.array([[48 + i // 10, 48 + i % 10] for i in range(100)], np.uint8)
_WHOLE = np.full((200, 3), 32, np.uint8)
for _negative in (0, 1):
    for _whole in range(100):
        _text = (("-" if _negative else "") + str(_whole)).encode()
        _WHOLE[_whole + 100 * _negative, 3 - len(_text):] = list(_text)


@functools.lru_cache(maxsize=8)
def _template(shape: tuple[int, ...]) -> tuple[bytes, np.ndarray]:
    """Fixed-width JSON for an array of ``shape``: brackets, commas, '.', padding (spaces)."""
    *lead, m = shape
    rows = int(np.prod(lead)) if lead else 1
    tails = []
    for r in range(rows):
        index = np.unravel_index(r, lead) if lead else ()
        closing = 0
        for axis in range(len(lead) - 1, -1, -1):
            if index[axis] != lead[axis] - 1:
                break
            closing += 1
        tails.append("]" * len(lead) if r == rows - 1 else "]" * closing + "," + "[" * closing)
    width = 1 + 12 * m + max(len(t) for t in tails)
    template = np.full((rows, width), 32, np.uint8)
    template[:, 0] = ord("[")
    values = template[:, 1:1 + 12 * m].reshape(rows, m, 12)
    values[:, :, 3] = ord(".")
    values[:, :, 11] = ord(",")
    values[:, -1, 11] = ord("]")
    for r, tail in enumerate(tails):
        template[r, 1 + 12 * m:1 + 12 * m + len(tail)] = list(tail.encode())
    return b"[" * len(lead), template


def fixed_point_json(array: np.ndarray) -> bytes:
    """JSON of a float array with 7 decimals, |values| < 100, built with numpy digit tables."""
    x = np.asarray(array, dtype=np.float64)
    head, template = _template(x.shape)
    scaled = np.rint(np.abs(x) * 1e7).astype(np.int64).reshape(template.shape[0], -1)
    whole = scaled // 10_000_000
    frac = scaled - whole * 10_000_000
    negative = (x.reshape(scaled.shape) < 0) & (scaled > 0)
    out = template.copy()
    values = out[:, 1:1 + 12 * scaled.shape[1]].reshape(scaled.shape[0], scaled.shape[1], 12)
    values[:, :, 0:3] = _WHOLE[whole + 100 * negative]
    first = frac // 1_000_000
    values[:, :, 4] = first + 48
    rest = frac - first * 1_000_000
    pair = rest // 10_000
    values[:, :, 5:7] = _PAIRS[pair]
    rest = rest - pair * 10_000
    pair = rest // 100
    values[:, :, 7:9] = _PAIRS[pair]
    values[:, :, 9:11] = _PAIRS[rest - pair * 100]
    return head + out.tobytes()


def grpc_response_lists(result):
    from forecast_proto.interact.v1 import forecast_pb2 as pb

    future = np.asarray(result.human_future, dtype=np.float32)
    return pb.ForecastResponse(
        model=result.model, version=result.version, rate_hz=result.rate_hz, joints=result.joints,
        forecasts=[
            pb.CandidateForecast(id=cid, human_future=pb.Tensor(shape=future.shape[1:], data=future[i].ravel().tolist()),
                                 min_clearance_m=float(result.min_clearance_m[i]),
                                 min_clearance_time_s=float(result.min_clearance_time_s[i]))
            for i, cid in enumerate(result.candidate_ids)
        ],
        ranking=result.ranking,
    )


def route_call_us(repeats: int) -> tuple[float, float]:
    """One in-process ASGI call through a FastAPI route and through a plain Starlette route."""
    import asyncio

    from fastapi import APIRouter, FastAPI, Request
    from fastapi.responses import Response
    from starlette.routing import Route

    body = payloads.forecast_body(8)

    async def endpoint(request: Request) -> Response:
        await request.body()
        return Response(b"{}", media_type="application/json")

    router = APIRouter()
    router.add_api_route("/fastapi", endpoint, methods=["POST"])
    router.routes.append(Route("/plain", endpoint, methods=["POST"]))
    app = FastAPI()
    app.include_router(router)

    async def call(path: str) -> None:
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
                 "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"", "root_path": "",
                 "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
                 "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80)}
        messages = [{"type": "http.request", "body": body, "more_body": False}]

        async def receive():
            return messages.pop() if messages else {"type": "http.disconnect"}

        async def send(message):
            pass

        await app(scope, receive, send)

    async def timed(path: str) -> float:
        for _ in range(50):
            await call(path)
        samples = []
        for _ in range(repeats):
            started = time.perf_counter()
            await call(path)
            samples.append(time.perf_counter() - started)
        return float(np.median(samples) * 1e6)

    async def both() -> tuple[float, float]:
        return await timed("/fastapi"), await timed("/plain")

    return asyncio.run(both())


def executor_round_trip_us(repeats: int) -> tuple[float, float, float]:
    """From a coroutine to a worker thread and back, for a model that does nothing."""
    import asyncio

    from server.executor import Executor

    class Nothing:
        name, version = "nothing", 1

        def run(self, feeds):
            return {"y": feeds["x"]}

    feeds, model = {"x": np.zeros((1, 3), np.float32)}, Nothing()

    async def timed(call) -> float:
        for _ in range(50):
            await call()
        samples = []
        for _ in range(repeats):
            started = time.perf_counter()
            await call()
            samples.append(time.perf_counter() - started)
        return float(np.median(samples) * 1e6)

    async def measure(executor: Executor) -> tuple[float, float, float]:
        def wrapped():
            future = asyncio.wrap_future(executor.submit(model, feeds, deadline=time.monotonic() + 1))
            return asyncio.wait_for(future, 1.0)

        return (await timed(wrapped),
                await timed(lambda: executor.run(model, feeds, deadline=time.monotonic() + 1)),
                await timed(lambda: executor.run(model, feeds, deadline=time.monotonic() + 1, alone=lambda: True)))

    executor = Executor().start()
    try:
        return asyncio.run(measure(executor))
    finally:
        executor.close(5)


# --- the comparison -----------------------------------------------------------------------------


def compare(ks: tuple[int, ...] = (8, 64), repeats: int = 1000) -> list[dict]:
    from server.config import Settings
    from server.core import ForecastResult, Forecaster, Timing
    from server.core.scoring import clearance, ranking
    from server.grpc_api import convert
    from server.http import codec

    service = Forecaster(Settings.from_env({}))
    service.load_models()
    entry = service.resolve()
    rows = []
    rng = np.random.default_rng(0)
    for k in ks:
        request = payloads.grpc_request(k)
        tensor = request.human_history
        rows.append({"step": "gRPC tensor in ([15,9,3])", "k": k,
                     "before_us": median_us(lambda: np.asarray(tensor.data, np.float32).reshape(15, 9, 3), repeats),
                     "after_us": median_us(lambda: convert.tensor_to_array(tensor, "h"), repeats)})
        rows.append({"step": "gRPC request to arrays", "k": k, "before_us": None,
                     "after_us": median_us(lambda: convert.request_to_query(request), repeats)})
        scene = payloads.scene(k)
        future = (scene["human_history"][None, :] + 0.01 * rng.standard_normal((k, 15, 9, 3))).astype(np.float32)
        distance, when = clearance(future, scene["robot_history"][-1], scene["candidates"], 15.0)
        ids = [f"c{i}" for i in range(k)]
        result = ForecastResult("interact", 1, 15.0, [f"j{i}" for i in range(9)], ids, future, distance, when,
                                ranking(ids, distance), Timing(0.1, 0.3, 0.5))
        rows.append({"step": "gRPC forecast out", "k": k,
                     "before_us": median_us(lambda: grpc_response_lists(result), repeats),
                     "after_us": median_us(lambda: convert.result_to_response(result), repeats)})
        args = (future, scene["robot_history"][-1], scene["candidates"], 15.0)
        rows.append({"step": "clearance", "k": k, "before_us": median_us(lambda: clearance_broadcast(*args), repeats),
                     "after_us": median_us(lambda: clearance(*args), repeats)})
        option = orjson.OPT_SERIALIZE_NUMPY
        rows.append({"step": "JSON human_future (orjson / fixed-point numpy, not adopted)", "k": k,
                     "before_us": median_us(lambda: orjson.dumps(future, option=option), repeats),
                     "after_us": median_us(lambda: fixed_point_json(future), repeats)})
        document = orjson.loads(payloads.forecast_body(k))
        rows.append({"step": "parse /v1/forecast document into arrays", "k": k, "before_us": None,
                     "after_us": median_us(lambda: service.checks.request(codec.query_of(document), entry, 0.0), repeats)})
    fastapi_us, plain_us = route_call_us(repeats)
    rows.append({"step": "HTTP route: FastAPI route / plain Starlette route (ASGI call)", "k": None,
                 "before_us": fastapi_us, "after_us": plain_us})
    wrapped_us, lean_us, inline_us = executor_round_trip_us(repeats)
    rows.append({"step": "executor round trip: wrap_future + wait_for / Executor.run", "k": None,
                 "before_us": wrapped_us, "after_us": lean_us})
    rows.append({"step": "executor round trip: Executor.run / alone, on the loop", "k": None,
                 "before_us": lean_us, "after_us": inline_us})
    return rows


def main() -> int:
    for row in compare():
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
