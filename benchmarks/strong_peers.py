"""The strong peers: the forecasting service a careful engineer writes in an afternoon, for the
benchmark to beat on equal terms.

    python benchmarks/strong_peers.py --port 8300 --grpc-port 50300

One process, as the service is, with the service's graph (``model_store/<model>/<version>``) in one
ONNX Runtime session at 1 intra-op thread:

- HTTP: FastAPI on uvicorn (uvloop, httptools, no access log). ``POST /v1/forecast`` reads the raw
  body, parses it with orjson, stacks numpy arrays, runs the session in the thread pool and answers
  with orjson (numpy arrays serialised natively). No pydantic model, no validation beyond what numpy
  and the session reject, no clearance or ranking.
- gRPC: a plain ``grpc.aio`` servicer of ``interact.v1.ForecastService/Forecast`` that decodes the
  same request with the protobuf library, runs the same session in the default executor and answers
  with the forecasts only.

These are the peers of the service's own code path: what the domain endpoint adds over them
(validation, kinematics, clearance, ranking, metrics, logs, admission) must pay for itself.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import orjson
from fastapi import FastAPI, Request, Response
from starlette.concurrency import run_in_threadpool

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.floor_service import serve_both  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2 as pb  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc  # noqa: E402


def open_session(model: str, version: int) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    graph = REPO / "model_store" / model / str(version) / "model.onnx"
    return ort.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])


def run_graph(session: ort.InferenceSession, human, robot, candidates) -> np.ndarray:
    """[K, 15, 9, 3] from one scene."""
    feeds = {"human_history": human[None], "robot_history": robot[None], "candidates": candidates[None]}
    return session.run(["human_future"], feeds)[0][0]


def create_app(session: ort.InferenceSession) -> FastAPI:
    app = FastAPI(title="strong peer", openapi_url=None, docs_url=None, redoc_url=None)

    @app.get("/health")
    async def health() -> Response:
        return Response(b'{"ok":true}', media_type="application/json")

    @app.post("/v1/forecast")
    async def forecast(request: Request) -> Response:
        doc = orjson.loads(await request.body())
        human = np.asarray(doc["human_history"], np.float32)
        robot = np.asarray(doc["robot_history"]["keypoints"], np.float32)
        candidates = doc["candidates"]
        goals = np.asarray([c["keypoints"] for c in candidates], np.float32)
        future = await run_in_threadpool(run_graph, session, human, robot, goals)
        answer = {"forecasts": [{"id": c["id"], "human_future": f} for c, f in zip(candidates, future)]}
        return Response(orjson.dumps(answer, option=orjson.OPT_SERIALIZE_NUMPY), media_type="application/json")

    return app


def _array(tensor: pb.Tensor) -> np.ndarray:
    return np.asarray(tensor.data, np.float32).reshape(tuple(tensor.shape))


class PlainServicer(pb_grpc.ForecastServiceServicer):
    def __init__(self, session: ort.InferenceSession):
        self.session = session

    async def Forecast(self, request: pb.ForecastRequest, context) -> pb.ForecastResponse:
        human = _array(request.human_history)
        robot = _array(request.robot_history.keypoints)
        goals = np.stack([_array(c.keypoints) for c in request.candidates])
        loop = asyncio.get_running_loop()
        future = await loop.run_in_executor(None, run_graph, self.session, human, robot, goals)
        forecasts = [pb.CandidateForecast(id=c.id, human_future=pb.Tensor(shape=f.shape, data=f.ravel()))
                     for c, f in zip(request.candidates, future)]
        return pb.ForecastResponse(forecasts=forecasts)


async def serve(args: argparse.Namespace) -> None:
    session = open_session(args.model, args.version)
    await serve_both(create_app(session), PlainServicer(session), args.host, args.port, args.grpc_port)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8300)
    parser.add_argument("--grpc-port", type=int, default=50300)
    parser.add_argument("--model", default="interact")
    parser.add_argument("--version", type=int, default=1)
    args = parser.parse_args(argv)
    import uvloop

    uvloop.run(serve(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
