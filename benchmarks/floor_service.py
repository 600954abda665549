"""The transport floor: what uvicorn and grpc.aio cost alone, with the service's own messages.

    python benchmarks/floor_service.py --port 8200 --grpc-port 50200

One process, as the service is: HTTP on uvicorn (httptools, uvloop) with a bare ASGI app that reads
the whole ``POST /v1/forecast`` body and answers with prebuilt response bytes, and a grpc.aio server
whose ``Forecast`` returns a prebuilt ``ForecastResponse`` and whose ``StreamForecast`` answers each
observation due a forecast (at most the settings' ``max_rate_hz``, on the observations' clock, as the
service decides) with the same prebuilt forecast. No validation, no model, no executor: the
responses are built once at start, of the size a K = 8 answer has (random float32 values, so the
JSON numbers are as long as real ones). The service's latency minus this one is the part that is
the service's own code; this one is what no code in the service can remove.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from pathlib import Path

import grpc
import numpy as np
import orjson
import uvicorn

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from server.grpc_api import convert  # noqa: E402  (used once at start, to build the answer)
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc  # noqa: E402

K, HORIZON, JOINTS = 8, 15, 9


def _future(k: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return (np.array([1.0, 0.0, 1.2]) + 0.1 * rng.standard_normal((k, HORIZON, JOINTS, 3))).astype(np.float32)


def http_body(k: int = K) -> bytes:
    future = _future(k)
    document = {
        "model": "interact", "version": 1, "rate_hz": 15.0, "joints": [f"joint{j}" for j in range(JOINTS)],
        "forecasts": [{"id": f"c{i}", "human_future": future[i], "min_clearance_m": 0.4123456,
                       "min_clearance_time_s": 0.6} for i in range(k)],
        "ranking": [f"c{i}" for i in range(k)],
        "timing_ms": {"queue": 0.012, "compute": 0.345, "total": 0.678},
    }
    return orjson.dumps(document, option=orjson.OPT_SERIALIZE_NUMPY)


def grpc_response(k: int = K) -> pb.ForecastResponse:
    future = _future(k)
    response = pb.ForecastResponse(model="interact", version=1, rate_hz=15.0,
                                   joints=[f"joint{j}" for j in range(JOINTS)], ranking=[f"c{i}" for i in range(k)],
                                   timing=pb.Timing(queue_ms=0.012, compute_ms=0.345, total_ms=0.678))
    for i in range(k):
        response.forecasts.add(id=f"c{i}", min_clearance_m=0.41, min_clearance_time_s=0.6).human_future.MergeFromString(
            convert.tensor_bytes(future[i]))
    return response


async def read_body(receive) -> bytes:
    """The whole request body, as the service reads it."""
    body, more = b"", True
    while more:
        message = await receive()
        body += message.get("body", b"")
        more = message.get("more_body", False)
    return body


async def answer(send, body: bytes) -> None:
    """A 200 with a JSON body."""
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": 200, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def asgi_app(body: bytes):
    async def app(scope, receive, send):
        if scope["type"] != "http":
            return
        await read_body(receive)
        await answer(send, body)

    return app


class Floor(pb_grpc.ForecastServiceServicer):
    def __init__(self):
        self.response = grpc_response()

    async def Forecast(self, request, context):
        return self.response

    async def StreamForecast(self, request_iterator, context):
        """One read and at most one write per message, on the handler's own task."""
        period, last = 0.0, None
        ok = pb.StreamStatus(code=pb.STREAM_STATUS_OK)
        index = -1
        async for request in request_iterator:
            index += 1
            if request.HasField("settings") and request.settings.max_rate_hz > 0:
                period = 1.0 / request.settings.max_rate_hz
            if request.HasField("observation"):
                t = request.observation.t
            elif request.HasField("observations") and request.observations.t:
                t = request.observations.t[-1]  # a burst: answered for its newest observation
            else:
                continue
            if last is not None and t - last < period - 1e-9:
                continue
            last = t
            yield pb.StreamResponse(status=ok, message_index=index, observation_t=t, forecast=self.response)


async def serve_both(app, servicer, host: str, port: int, grpc_port: int) -> None:
    """``app`` on uvicorn (httptools, this loop, no access log) and ``servicer`` on grpc.aio, in one
    process, until SIGTERM or SIGINT."""
    server = grpc.aio.server()
    pb_grpc.add_ForecastServiceServicer_to_server(servicer, server)
    server.add_insecure_port(f"{host}:{grpc_port}")
    await server.start()
    http = uvicorn.Server(uvicorn.Config(app, host=host, port=port, http="httptools",
                                         loop="none", lifespan="off", access_log=False, log_level="warning"))
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, lambda: setattr(http, "should_exit", True))
    http.install_signal_handlers = lambda: None
    try:
        await http.serve()
    finally:
        await server.stop(0)


async def serve(host: str, port: int, grpc_port: int) -> None:
    await serve_both(asgi_app(http_body()), Floor(), host, port, grpc_port)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8200)
    parser.add_argument("--grpc-port", type=int, default=50200)
    args = parser.parse_args()
    import uvloop

    uvloop.run(serve(args.host, args.port, args.grpc_port))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
