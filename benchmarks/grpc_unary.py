"""What a unary gRPC forecast costs on top of the model itself.

    python -m server --grpc-port 50051 &            # a running server
    python benchmarks/grpc_unary.py --target 127.0.0.1:50051 --candidates 8 --calls 200

Sends ``--calls`` sequential `Forecast` calls (after a warm-up), each followed by one run of the same
graph in this process with ONNX Runtime directly (the server's thread settings), and prints
percentiles of both and of the server's own timing fields.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import grpc
import numpy as np
import onnxruntime as ort

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads  # noqa: E402
from server.config import REPO_ROOT  # noqa: E402
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc  # noqa: E402
from server.model_store import session_options  # noqa: E402


def percentiles(samples_s: list[float]) -> str:
    p = np.percentile(np.asarray(samples_s) * 1e3, [50, 90, 99])
    return f"p50 {p[0]:6.2f} ms   p90 {p[1]:6.2f} ms   p99 {p[2]:6.2f} ms"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="127.0.0.1:50051")
    parser.add_argument("--model", default="interact")
    parser.add_argument("--graph", type=Path, default=REPO_ROOT / "model_store" / "interact" / "1" / "model.onnx")
    parser.add_argument("--candidates", type=int, default=8)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--intra-threads", type=int, default=1, help="as the server's ort_intra_threads")
    args = parser.parse_args(argv)

    request = payloads.grpc_request(args.candidates)
    request.model = args.model
    session = ort.InferenceSession(str(args.graph), session_options(args.intra_threads, 1), providers=["CPUExecutionProvider"])
    names = {node.name for node in session.get_inputs()}
    feeds = {name: value for name, value in payloads.feeds(args.candidates).items() if name in names}
    # The two are interleaved call by call, so that load from elsewhere on the machine hits both alike.
    wall, compute, total, raw = [], [], [], []
    with grpc.insecure_channel(args.target) as channel:
        stub = pb_grpc.ForecastServiceStub(channel)
        for i in range(args.warmup + args.calls):
            started = time.perf_counter()
            reply = stub.Forecast(request, timeout=10)
            between = time.perf_counter()
            session.run(None, feeds)
            finished = time.perf_counter()
            if i >= args.warmup:
                wall.append(between - started)
                raw.append(finished - between)
                compute.append(reply.timing.compute_ms / 1e3)
                total.append(reply.timing.total_ms / 1e3)

    print(f"K={args.candidates}, {args.calls} sequential calls, target {args.target}")
    print(f"gRPC Forecast, client wall  {percentiles(wall)}")
    print(f"  server total (timing)     {percentiles(total)}")
    print(f"  server compute (timing)   {percentiles(compute)}")
    print(f"ONNX Runtime session.run    {percentiles(raw)}")
    print(f"overhead at p50             {(np.median(wall) - np.median(raw)) * 1e3:6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
