"""What each step of one forecast costs, in process: the HTTP and gRPC paths taken apart, warm.

    python benchmarks/request_steps.py        # ~15 s; prints one JSON object (microseconds per step)
    python benchmarks/request_steps.py --candidates 64

The benchmark's K = 8 request goes through the functions the adapters and the core call, one step
at a time, each timed as the best of five rounds (the machine's noise only adds):

- HTTP: ``parse`` (orjson, depth check), ``resolve`` (the model version), ``decode`` (JSON -> the
  core's query), ``check`` (arrays by field path, kinematics where the robot comes as joints),
  ``feeds`` (the graph's inputs), ``model`` (the executor's run, computed inline as a lone request
  is), ``score`` (clearances, ranking), ``record`` (Prometheus and /v1/stats), ``encode`` (the
  answer's document and its JSON bytes);
- gRPC: ``decode`` (protobuf -> the core's query) and ``encode`` (the result -> protobuf bytes); the
  core's steps are the same as HTTP's.

``raw_model`` is ``session.run`` alone on the same feeds, so ``model - raw_model`` is the executor's
own share. What is not here (uvicorn's and grpc.aio's transport, the middlewares, the access log)
is the service's latency minus the sum of these; ``make bench`` measures that end to end.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads  # noqa: E402


def measure(candidates: int = 8, number: int = 300, repeat: int = 5) -> dict:
    from server.config import Settings
    from server.core import Forecaster
    from server.core.scoring import score
    from server.grpc_api import convert
    from server.http import codec
    from server.http.wire import dumps, parse_json

    service = Forecaster(Settings.from_env({"INTERACT_WARMUP_RUNS": "1"}))
    body = payloads.forecast_body(candidates)
    message = payloads.grpc_request(candidates)

    async def run() -> dict:
        await service.start()

        def best(step) -> float:
            return min(timeit.repeat(step, number=number, repeat=repeat)) / number * 1e6

        async def best_awaited(step) -> float:
            rounds = []
            for _ in range(repeat):
                started = time.perf_counter()
                for _ in range(number):
                    await step()
                rounds.append((time.perf_counter() - started) / number * 1e6)
            return min(rounds)

        document = parse_json(body)
        model = service.resolve(*codec.model_of(document))
        query = codec.query_of(document)
        received = time.monotonic()
        request = service.checks.request(query, model, received)
        feeds = request.feeds()
        alone = lambda: True  # noqa: E731  (a lone request: computed on the loop, as the server does)
        execution = await service.executor.run(model, feeds, deadline=None, alone=alone)
        future = execution.outputs["human_future"][0]
        result = score(request, future, execution.queue_s, execution.compute_s, received)
        http = {
            "parse": best(lambda: parse_json(body)),
            "resolve": best(lambda: service.resolve(*codec.model_of(document))),
            "decode": best(lambda: codec.query_of(document)),
            "check": best(lambda: service.checks.request(query, model, received)),
            "feeds": best(lambda: request.feeds()),
            "model": await best_awaited(lambda: service.executor.run(model, feeds, deadline=None, alone=alone)),
            "score": best(lambda: score(request, future, execution.queue_s, execution.compute_s, received)),
            "record": best(lambda: service.recorder.success(model, "http", 0.002, 0.0, 0.001, candidates)),
            "encode": best(lambda: dumps(codec.result_document(result))),
        }
        grpc = {
            "decode": best(lambda: convert.request_to_query(message)),
            "encode": best(lambda: convert.result_to_response(result).SerializeToString()),
        }
        raw = best(lambda: model.run(feeds))
        await service.close(5)
        return {"http_us": http, "grpc_us": grpc, "raw_model_us": raw, "http_sum_us": sum(http.values()),
                "body_bytes": len(body)}

    figures = asyncio.run(run())
    return {k: round(v, 1) if isinstance(v, float) else
            {s: round(x, 1) for s, x in v.items()} if isinstance(v, dict) else v for k, v in figures.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=8, help="K, the candidates in the request")
    parser.add_argument("--number", type=int, default=300, help="calls per round")
    args = parser.parse_args()
    print(json.dumps(measure(args.candidates, number=args.number)))


if __name__ == "__main__":
    main()
