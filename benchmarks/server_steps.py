"""What each step of a forecast costs inside the running server, under load: CPU time per step.

    python benchmarks/server_steps.py                      # ~1 min; prints one JSON object
    python benchmarks/server_steps.py --concurrency 1,16 --duration 8

``request_steps.py`` times the steps warm, one at a time, in process. Inside a server under load
each costs more (colder caches, the other threads on the same two cores), and the server does
work no step names (uvicorn or grpc.aio, the middlewares, the hand-off to the inference thread).
So here the server itself runs, in its own process (``--serve``: ``server.main`` with the
functions of each step wrapped in a timer of the calling thread's CPU time), and ``loadgen.py``
drives it. Per answered request, for HTTP ``POST /v1/forecast`` and gRPC ``Forecast`` at each
concurrency:

- each step's CPU time, on whichever thread ran it (the model runs on the event loop's thread for
  a lone HTTP request, on the inference thread otherwise);
- the event loop thread's and the inference thread's whole CPU time (``/proc``), and what the loop
  spent outside the timed steps;
- Python's garbage collections in the run.

A timer reads the thread's clock on entry and exit (~1 us a step).
"""

from __future__ import annotations

import argparse
import collections
import functools
import gc
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import servers  # noqa: E402

SNAPSHOT_ENV = "SERVER_STEPS_SNAPSHOT"  # where the serving process writes its counters on SIGUSR1
# step -> the (module, attribute) pairs whose calls it is made of, as the request path reaches them
STEPS = {
    "parse": [("server.http.routers.forecast", "parse_json")],
    "decode": [("server.http.codec", "model_of"), ("server.http.codec", "query_of"),
               ("server.grpc_api.convert", "request_to_query")],
    "check": [("server.core.checks", "RequestChecks.request")],
    "model": [("server.model_store", "ModelVersion.run")],
    "score": [("server.core.service", "score")],
    "record": [("server.core.record", "Recorder.success")],
    "encode": [("server.http.codec", "result_document"), ("server.http.routers.forecast", "json_response"),
               ("server.grpc_api.convert", "result_to_response")],
}  # fmt: skip
STEP_NAMES = {
    "parse": "parse the body (orjson, depth check)",
    "decode": "decode into the core's query (JSON or protobuf)",
    "check": "check the arrays",
    "model": "the model (ONNX Runtime)",
    "score": "clearances and ranking",
    "record": "metrics and statistics",
    "encode": "the answer (JSON document and bytes, or protobuf message)",
}


# --- the serving side --------------------------------------------------------------------------------


def serve(argv: list[str]) -> int:
    """``python -m server`` with every step timed; counters written to $SERVER_STEPS_SNAPSHOT on SIGUSR1."""
    import importlib

    cpu = collections.defaultdict(float)  # "step/loop" or "step/other" (the thread that ran it) -> CPU seconds
    inference_threads: set[int] = set()
    loop = threading.main_thread().native_id
    inside = threading.local()  # a timed function called by another (query_of calls model_of) counts once

    def timed(step: str, function):
        @functools.wraps(function)
        def wrapper(*args, **kwargs):
            if getattr(inside, "step", None) is not None:
                return function(*args, **kwargs)
            inside.step, started = step, time.thread_time()
            try:
                return function(*args, **kwargs)
            finally:
                thread = threading.get_native_id()
                cpu[f"{step}/{'loop' if thread == loop else 'other'}"] += time.thread_time() - started
                inside.step = None
                if thread != loop:
                    inference_threads.add(thread)

        return wrapper

    for step, places in STEPS.items():
        for module_name, attribute in places:
            owner = importlib.import_module(module_name)
            *outer, name = attribute.split(".")
            for part in outer:
                owner = getattr(owner, part)
            setattr(owner, name, timed(step, getattr(owner, name)))

    collections_by_generation = collections.Counter()
    gc.callbacks.append(lambda phase, info: phase == "stop" and collections_by_generation.update([info["generation"]]))

    def snapshot(*_) -> None:
        path = Path(os.environ[SNAPSHOT_ENV])
        figures = {"cpu_s": dict(cpu), "loop_thread": loop,
                   "inference_threads": sorted(inference_threads), "gc": dict(collections_by_generation)}
        path.with_suffix(".tmp").write_text(json.dumps(figures))
        path.with_suffix(".tmp").replace(path)

    signal.signal(signal.SIGUSR1, snapshot)
    from server.main import main

    return main(argv)


# --- the measuring side ------------------------------------------------------------------------------


def _snapshot(server: servers.Server, path: Path) -> dict:
    path.unlink(missing_ok=True)
    os.kill(server.pid, signal.SIGUSR1)
    end = time.monotonic() + 10
    while not path.exists():
        if time.monotonic() > end:
            raise RuntimeError(f"no step counters from the server:\n{server.logs()[-2000:]}")
        time.sleep(0.01)
    figures = json.loads(path.read_text())
    figures["threads"] = {tid: servers._cpu_s(server.pid, tid)
                          for tid in [figures["loop_thread"], *figures["inference_threads"]]}
    figures["process_cpu_s"] = server.cpu_s()
    return figures


def run(server: servers.Server, path: Path, target: str, client: str, concurrency: int, duration: float) -> dict:
    """One load run, and what the server spent on it per answered request (microseconds)."""
    from benchmarks.latency import Bench

    before = _snapshot(server, path)
    load = Bench(duration, 1.0).load(server, target, 8, concurrency, client=client)
    after = _snapshot(server, path)
    answered = load["answered"]

    def per_request(key: str, inner: str) -> float:
        return (after[key].get(inner, 0) - before[key].get(inner, 0)) / answered * 1e6

    on_loop = {step: per_request("cpu_s", f"{step}/loop") for step in STEPS}
    elsewhere = {step: per_request("cpu_s", f"{step}/other") for step in STEPS}

    def thread_us(tid: int) -> float:
        return (after["threads"][tid] - before["threads"].get(tid, 0.0)) / answered * 1e6

    loop_us = thread_us(after["loop_thread"])
    inference_us = sum(thread_us(t) for t in after["inference_threads"])
    return {
        "target": target, "client": client, "concurrency": concurrency, "answered": answered,
        "p50_ms": load.get("p50_ms"), "throughput_rps": load["throughput_rps"],
        "steps_us": {step: round(on_loop[step] + elsewhere[step], 1) for step in STEPS},
        "model_on_loop_us": round(on_loop["model"], 1),
        "loop_thread_us": round(loop_us, 1), "inference_thread_us": round(inference_us, 1),
        "loop_outside_steps_us": round(loop_us - sum(on_loop.values()), 1),
        "process_us": round((after["process_cpu_s"] - before["process_cpu_s"]) / answered * 1e6, 1),
        "collections": {g: after["gc"].get(g, 0) - before["gc"].get(g, 0) for g in ("0", "1", "2")},
    }  # fmt: skip


def measure(concurrency: list[int], duration: float) -> list[dict]:
    import tempfile

    script = [sys.executable, str(Path(__file__).resolve()), "--serve"]
    with tempfile.TemporaryDirectory(prefix="server-steps-") as folder:
        path = Path(folder) / "counters.json"
        with servers.start_service({SNAPSHOT_ENV: str(path)}, launcher=script) as server:
            return [run(server, path, target, client, c, duration)
                    for target, client in (("http-v1", "raw"), ("grpc", "aio")) for c in concurrency]


def main() -> None:
    if sys.argv[1:2] == ["--serve"]:
        sys.exit(serve(sys.argv[2:]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--concurrency", type=lambda s: [int(x) for x in s.split(",")], default=[1, 16])
    parser.add_argument("--duration", type=float, default=6.0, help="measured seconds per run")
    args = parser.parse_args()
    print(json.dumps(measure(args.concurrency, args.duration)))


if __name__ == "__main__":
    main()
