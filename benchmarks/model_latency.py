"""Model-level latency: ONNX Runtime vs torch eager, shared encoders vs K separate passes.

    python benchmarks/model_latency.py --out benchmarks/results/model_latency.md

"Shared" is the design: one forward pass with the K candidates on the decoder's query axis.
"Separate" is what a naive service does: K forward passes with one candidate each. Each figure is
the median of repeated calls on one scene (batch 1); the ratio column compares within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

REPO = Path(__file__).resolve().parents[1]


def timed(fn, repeats: int, warmup: int = 5) -> dict:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    samples.sort()
    return {"p50_ms": statistics.median(samples) * 1e3,
            "p90_ms": samples[int(0.9 * (len(samples) - 1))] * 1e3}


def session(path: Path, threads: int) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def scene(k: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "human_history": (rng.normal(size=(1, 15, 9, 3)) * 0.2 + [0, 0, 1.2]).astype(np.float32),
        "robot_history": (rng.normal(size=(1, 15, 2, 3)) * 0.2 + [0.6, 0, 1]).astype(np.float32),
        "candidates": (rng.normal(size=(1, k, 2, 3)) * 0.2 + [0.6, 0, 1]).astype(np.float32),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--model", default=str(REPO / "model_store" / "interact" / "1" / "model.onnx"))
    p.add_argument("--ks", default="1,8,64,256")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--repeats", type=int, default=100)
    p.add_argument("--torch", action=argparse.BooleanOptionalAction, default=True,
                   help="also time torch eager (needs the [train] extra)")
    p.add_argument("--out", default=None, help="write a markdown table here (and .json beside it)")
    args = p.parse_args()
    ks = [int(k) for k in args.ks.split(",")]
    threads = [int(t) for t in args.threads.split(",")]

    torch_model = _torch_twin(Path(args.model)) if args.torch else None

    rows = []
    for t in threads:
        sess = session(Path(args.model), t)
        if torch_model is not None:
            import torch
            torch.set_num_threads(t)
        for k in ks:
            feeds = scene(k)
            shared = timed(lambda: sess.run(None, feeds), args.repeats)
            singles = [{**feeds, "candidates": feeds["candidates"][:, i:i + 1]} for i in range(k)]
            reps = max(5, args.repeats // max(1, k // 4))
            separate = timed(lambda: [sess.run(None, f) for f in singles], reps)
            row = {"threads": t, "K": k, "ort_shared_ms": shared["p50_ms"], "ort_shared_p90_ms": shared["p90_ms"],
                   "ort_separate_ms": separate["p50_ms"]}
            if torch_model is not None:
                import torch
                tf = {n: torch.from_numpy(v) for n, v in feeds.items()}
                with torch.inference_mode():
                    eager = timed(lambda: torch_model(tf["human_history"], tf["robot_history"], tf["candidates"]),
                                  max(10, args.repeats // 2))
                row["torch_shared_ms"] = eager["p50_ms"]
            rows.append(row)
            print(json.dumps({k2: round(v, 3) if isinstance(v, float) else v for k2, v in row.items()}), flush=True)

    k1 = {r["threads"]: r["ort_shared_ms"] for r in rows if r["K"] == 1}
    lines = [
        "# Model latency (batch 1, one scene)",
        "",
        f"Command: `python benchmarks/model_latency.py --out benchmarks/results/model_latency.md`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or 'cpu'}; "
        f"onnxruntime {ort.__version__}; model `{Path(args.model).relative_to(REPO) if Path(args.model).is_relative_to(REPO) else args.model}`.  ",
        "Median (p50) of repeated calls, milliseconds. *shared*: one pass, K candidates on the decoder's "
        "query axis. *separate*: K passes of one candidate each.",
        "",
        "| threads | K | ORT shared | ORT shared p90 | vs K=1 | ORT separate | separate / shared |"
        + (" torch eager shared | torch / ORT |" if torch_model is not None else ""),
        "|---|---|---|---|---|---|---|" + ("---|---|" if torch_model is not None else ""),
    ]
    for r in rows:
        line = (f"| {r['threads']} | {r['K']} | {r['ort_shared_ms']:.2f} | {r['ort_shared_p90_ms']:.2f} | "
                f"{r['ort_shared_ms'] / k1[r['threads']]:.2f}x | {r['ort_separate_ms']:.2f} | "
                f"{r['ort_separate_ms'] / r['ort_shared_ms']:.1f}x |")
        if torch_model is not None:
            line += f" {r['torch_shared_ms']:.2f} | {r['torch_shared_ms'] / r['ort_shared_ms']:.1f}x |"
        lines.append(line)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        out.with_suffix(".json").write_text(json.dumps(rows, indent=2) + "\n")


def _torch_twin(onnx_path: Path):
    """The torch model of the graph's architecture, for an eager comparison (None without torch).

    Its weights are random: the cost of a forward pass does not depend on their values.
    """
    try:
        import torch

        from interact.model import InteRACT, ModelConfig
    except ImportError:
        return None
    card = json.loads((onnx_path.parent / "model.json").read_text())
    torch.manual_seed(0)
    return InteRACT(ModelConfig(**card["config"])).eval()


if __name__ == "__main__":
    main()
