"""Where a ``POST /v1/forecast`` spends its time: the HTTP path rebuilt stage by stage on uvicorn.

    python benchmarks/http_stages.py            # ~1 min; prints a markdown table

Each stage is a bare ASGI app on uvicorn (httptools, uvloop), in its own process, driven at
concurrency 1 by the load generator (its own process) with the benchmark's K = 8 request:

- A  read the body, answer prebuilt bytes of a K = 8 answer's size (the transport floor);
- B  + decode the JSON and validate it into arrays (``server.http.codec``, ``server.core.checks``);
- C  + run the model through the executor (one thread hop each way);
- D  + clearances, ranking and the JSON answer (the service's real response);
- E  the service's own app (``server.http.app``: middlewares, request ids, metrics, the route).

Differences between neighbouring rows are what each stage costs; on a 2-core machine compare them
within one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STAGES = {
    "A": "read the body, answer prebuilt bytes (transport floor)",
    "B": "+ JSON decode and validation into arrays",
    "C": "+ the model through the executor",
    "D": "+ clearances, ranking, JSON answer",
    "E": "the service's app (middlewares, ids, metrics, route)",
}


def serve(stage: str, port: int) -> None:
    import uvicorn
    import uvloop

    from benchmarks.floor_service import answer, http_body, read_body
    from server.config import Settings
    from server.core import Forecaster
    from server.core.scoring import score
    from server.http import codec
    from server.http.wire import dumps, parse_json

    service = Forecaster(Settings.from_env())
    prebuilt = http_body()

    async def app(scope, receive, send):
        if scope["type"] != "http":
            return
        body = await read_body(receive)
        out = prebuilt
        if scope["path"] == "/v1/forecast" and stage > "A":
            received = time.monotonic()
            document = parse_json(body)
            request = codec.checked_request(service, document, received)
            if stage > "B":
                execution = await service.executor.run(request.model, request.feeds(), deadline=request.deadline)
                if stage > "C":
                    future = execution.outputs["human_future"][0]
                    result = score(request, future, execution.queue_s, execution.compute_s, received)
                    out = dumps(codec.result_document(result))
        await answer(send, out)

    async def main() -> None:
        await service.start()
        if stage == "E":
            from server.http.app import create_app

            target = create_app(service)
        else:
            target = app
        config = uvicorn.Config(target, host="127.0.0.1", port=port, http="httptools", loop="none",
                                lifespan="off", access_log=False, log_level="warning")
        await uvicorn.Server(config).serve()

    uvloop.run(main())


def measure(duration_s: float, warmup_s: float, rounds: int) -> list[dict]:
    from benchmarks import servers

    rows = {stage: [] for stage in STAGES}
    for _ in range(rounds):  # every stage once per round, so that a burst of load hits all stages alike
        for stage in STAGES:
            port = servers.free_port()
            command = [sys.executable, __file__, "--serve", stage, "--port", str(port)]
            with servers._process(f"stage-{stage}", command, servers._environment(None), port, None,
                                  "/v2/health/ready", 90.0):
                done = subprocess.run(
                    [sys.executable, str(REPO / "benchmarks" / "loadgen.py"), "--target", "http-v1",
                     "--address", f"127.0.0.1:{port}", "-k", "8", "-c", "1", "--duration", str(duration_s),
                     "--warmup", str(warmup_s)],
                    capture_output=True, text=True, timeout=duration_s + 60, check=True,
                )
                rows[stage].append(json.loads(done.stdout.strip().splitlines()[-1]))
    out = []
    for stage, runs in rows.items():
        p50 = sorted(r["p50_ms"] for r in runs)[len(runs) // 2]
        p99 = sorted(r["p99_ms"] for r in runs)[len(runs) // 2]
        out.append({"stage": stage, "what": STAGES[stage], "p50_ms": p50, "p99_ms": p99,
                    "errors": sum(sum(r["errors"].values()) for r in runs)})
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| stage | what | p50 (ms) | p99 (ms) | p50 over the stage before (ms) |", "|---|---|---|---|---|"]
    before = None
    for r in rows:
        step = "-" if before is None else f"{r['p50_ms'] - before:+.3f}"
        lines.append(f"| {r['stage']} | {r['what']} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | {step} |")
        before = r["p50_ms"]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--serve", choices=sorted(STAGES), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=3.0, help="measured seconds per stage and round")
    parser.add_argument("--warmup", type=float, default=1.0)
    parser.add_argument("--rounds", type=int, default=3, help="the median over rounds is reported")
    args = parser.parse_args()
    if args.serve:
        serve(args.serve, args.port)
        return 0
    rows = measure(args.duration, args.warmup, args.rounds)
    print(markdown(rows))
    return 0 if all(r["errors"] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
