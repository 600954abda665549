"""Hot reload under load: new model versions go live (and old ones leave) while clients keep asking.

    python benchmarks/reload_under_load.py --rounds 5

A server on a private copy of the model store (``INTERACT_MODEL_CONTROL=explicit``) is kept busy
by HTTP and gRPC clients asking for the default model's latest version. Meanwhile, each round:

1. a new version folder appears and ``POST /v2/repository/models/interact/load`` brings it in
   (read, checked, warmed up, then swapped in at once);
2. the same version's files are touched, and a load replaces it with a fresh copy of itself (a
   reload of a serving version);
3. the previous version's folder is removed and a load unloads it, while requests on it finish.

Every request must succeed; each client's answers must move from each version to the next. Prints a JSON
summary (requests, failures, versions seen in order, load call timings).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.payloads import forecast_body, grpc_request, http_request  # noqa: E402
from benchmarks.reliability_harness import (  # noqa: E402
    HttpError,
    HttpPool,
    add_version,
    copy_store,
    event_loop_runner,
    percentiles,
    start_server,
)


async def _http_client(port: int, stop: asyncio.Event, out: dict) -> None:
    """One request at a time; records the versions that answered, in the order this client saw them
    (answers to different clients' concurrent requests have no order between them)."""
    pool = HttpPool(port, limit=2)
    request = http_request("POST", "/v1/forecast", forecast_body(8))
    order: list[int] = []
    out["order"].append(order)
    while not stop.is_set():
        try:
            response = await pool.send(request)
        except (HttpError, OSError) as error:
            out["failures"].append(f"http: {error}")
            continue
        if response.status != 200:
            out["failures"].append(f"http {response.status}: {response.body[:200]!r}")
            continue
        version = response.json()["version"]
        out["versions"][version] += 1
        if not order or order[-1] != version:
            order.append(version)
    pool.close()


async def _grpc_client(target: str, stop: asyncio.Event, out: dict) -> None:
    import grpc

    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

    request = grpc_request(8)
    async with grpc.aio.insecure_channel(target) as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        while not stop.is_set():
            try:
                response = await stub.Forecast(request, timeout=10)
            except grpc.aio.AioRpcError as error:
                out["failures"].append(f"grpc {error.code().name}: {error.details()}")
                continue
            out["versions"][response.version] += 1


async def _post(port: int, path: str) -> tuple[int, dict, float]:
    pool = HttpPool(port, limit=1)
    started = time.perf_counter()
    response = await pool.send(http_request("POST", path))
    pool.close()
    return response.status, response.json(), time.perf_counter() - started


def run(rounds: int = 3, http_clients: int = 3, grpc_clients: int = 1, settle_s: float = 0.5) -> dict:
    with tempfile.TemporaryDirectory(prefix="interact-reload-") as tmp:
        store = copy_store(Path(tmp) / "store")
        env = {"INTERACT_MODEL_STORE": str(store), "INTERACT_MODEL_CONTROL": "explicit", "INTERACT_MAX_QUEUE": "64"}
        with start_server(env) as server, event_loop_runner() as runner:
            out = {"failures": [], "versions": Counter(), "order": [], "loads": []}

            async def scenario():
                stop = asyncio.Event()
                clients = [asyncio.create_task(_http_client(server.http_port, stop, out)) for _ in range(http_clients)]
                clients += [asyncio.create_task(_grpc_client(server.grpc, stop, out)) for _ in range(grpc_clients)]
                await asyncio.sleep(settle_s)
                current = 1
                for _ in range(rounds):
                    new = current + 1
                    await asyncio.to_thread(add_version, store, "interact", current, new)
                    out["loads"].append(("add", *await _post(server.http_port, "/v2/repository/models/interact/load")))
                    await asyncio.sleep(settle_s)
                    for path in (store / "interact" / str(new)).iterdir():
                        os.utime(path)  # same bytes, new mtime: the version is reloaded in place
                    out["loads"].append(("touch", *await _post(server.http_port, "/v2/repository/models/interact/load")))
                    await asyncio.sleep(settle_s)
                    await asyncio.to_thread(shutil.rmtree, store / "interact" / str(current))
                    out["loads"].append(("remove", *await _post(server.http_port, "/v2/repository/models/interact/load")))
                    await asyncio.sleep(settle_s)
                    current = new
                stop.set()
                await asyncio.gather(*clients)
                return current

            last = runner.run(scenario())
            code = server.stop()
    loads = out["loads"]
    return {
        "rounds": rounds,
        "requests": sum(out["versions"].values()) + len(out["failures"]),
        "failures": len(out["failures"]),
        "failure_examples": out["failures"][:5],
        "answers_by_version": dict(sorted(out["versions"].items())),
        "http_version_order": out["order"],  # one list per HTTP client
        "final_version": last,
        "load_calls": [{"step": step, "status": status, "result": [v.get("result") for v in body.get("versions", [])]}
                       for step, status, body, _ in loads],
        "load_call_ms": percentiles([t for *_, t in loads]),
        "exit_code": code,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--http-clients", type=int, default=3)
    parser.add_argument("--grpc-clients", type=int, default=1)
    args = parser.parse_args(argv)
    summary = run(args.rounds, args.http_clients, args.grpc_clients)
    print(json.dumps(summary, indent=2))
    return 0 if summary["failures"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
