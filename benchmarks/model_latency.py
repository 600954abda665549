"""Model-level latency: ONNX Runtime vs torch eager, shared encoders vs K separate passes.

    python benchmarks/model_latency.py --out benchmarks/results/model_latency.md

"Shared" is the design: one forward pass with the K candidates on the decoder's query axis.
"Separate" is what a naive service does: K forward passes with one candidate each. Each figure is
the median of repeated calls on one scene (batch 1); the ratio column compares within one run.
``measure`` is what ``benchmarks/latency.py`` calls for its model-level table.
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


def timed(fn, repeats: int, warmup: int = 5, budget_s: float = 4.0) -> dict:
    """Percentiles of ``repeats`` calls, or of as many as fit in ``budget_s`` (at least 3)."""
    t = time.perf_counter()
    fn()
    if time.perf_counter() - t < 0.1:  # a slow call is warm after one run
        for _ in range(warmup - 1):
            fn()
    samples = []
    end = time.perf_counter() + budget_s
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
        if len(samples) >= 3 and t > end:
            break
    samples.sort()
    return {"p50_ms": statistics.median(samples) * 1e3,
            "p90_ms": samples[int(0.9 * (len(samples) - 1))] * 1e3,
            "p99_ms": samples[int(0.99 * (len(samples) - 1))] * 1e3}


def session(path: Path, threads: int) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def scene(k: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "human_history": (rng.normal(size=(1, 15, 9, 3)) * 0.2 + [0, 0, 1.2]).astype(np.float32),
        "robot_history": (rng.normal(size=(1, 15, 2, 3)) * 0.2 + [0.6, 0, 1]).astype(np.float32),
        "candidates": (rng.normal(size=(1, k, 2, 3)) * 0.2 + [0.6, 0, 1]).astype(np.float32),
    }


def measure(model: Path, ks: list[int], threads: list[int], repeats: int = 100, torch_model=None,
            log=print) -> list[dict]:
    """One row per (threads, K): ORT and (when given) torch eager, shared and separate, milliseconds."""
    rows = []
    for t in threads:
        sess = session(model, t)
        if torch_model is not None:
            import torch

            torch.set_num_threads(t)
        for k in ks:
            feeds = scene(k)
            shared = timed(lambda: sess.run(None, feeds), repeats)
            singles = [{**feeds, "candidates": feeds["candidates"][:, i:i + 1]} for i in range(k)]
            reps = max(5, repeats // max(1, k // 4))
            separate = timed(lambda: [sess.run(None, f) for f in singles], reps)
            row = {"threads": t, "K": k, "ort_shared_ms": shared["p50_ms"], "ort_shared_p90_ms": shared["p90_ms"],
                   "ort_shared_p99_ms": shared["p99_ms"], "ort_separate_ms": separate["p50_ms"]}
            if torch_model is not None:
                import torch

                tf = {n: torch.from_numpy(v) for n, v in feeds.items()}
                tsingles = [tf["candidates"][:, i:i + 1] for i in range(k)]
                h, r = tf["human_history"], tf["robot_history"]
                with torch.inference_mode():
                    eager = timed(lambda: torch_model(h, r, tf["candidates"]), max(10, repeats // 2))
                    eager_separate = timed(lambda: [torch_model(h, r, c) for c in tsingles],
                                           max(3, repeats // max(1, k // 2)))
                row["torch_shared_ms"] = eager["p50_ms"]
                row["torch_separate_ms"] = eager_separate["p50_ms"]
            rows.append(row)
            log(json.dumps({k2: round(v, 3) if isinstance(v, float) else v for k2, v in row.items()}))
    return rows


def torch_twin(onnx_path: Path):
    """The torch model behind the graph, for an eager comparison (None without torch).

    The bundled model's checkpoint (``checkpoints/<model>-<version>.pt``) when it is there, else a
    model of the card's architecture with random weights: a forward pass costs the same either way.
    """
    try:
        import torch

        from interact.model import InteRACT, ModelConfig
    except ImportError:
        return None
    card = json.loads((onnx_path.parent / "model.json").read_text())
    checkpoint = REPO / "checkpoints" / f"{card['name']}-{card['version']}.pt"
    if checkpoint.exists():
        from interact.checkpoint import load_checkpoint

        return load_checkpoint(checkpoint)[0].eval()
    torch.manual_seed(0)
    return InteRACT(ModelConfig(**card["config"])).eval()


def markdown(rows: list[dict], title: str = "# Model latency (batch 1, one scene)") -> list[str]:
    with_torch = "torch_shared_ms" in rows[0]
    k1 = {r["threads"]: r["ort_shared_ms"] for r in rows if r["K"] == 1}
    lines = [
        title,
        "",
        "Median (p50) of repeated calls, milliseconds. *shared*: one pass, K candidates on the decoder's "
        "query axis. *separate*: K passes of one candidate each.",
        "",
        "| threads | K | ORT shared | ORT shared p99 | vs K=1 | ORT separate | separate / shared |"
        + (" torch eager shared | torch eager separate | torch shared / ORT | torch separate / ORT |"
           if with_torch else ""),
        "|---|---|---|---|---|---|---|" + ("---|---|---|---|" if with_torch else ""),
    ]
    for r in rows:
        line = (f"| {r['threads']} | {r['K']} | {r['ort_shared_ms']:.3f} | {r['ort_shared_p99_ms']:.3f} | "
                f"{r['ort_shared_ms'] / k1.get(r['threads'], r['ort_shared_ms']):.2f}x | {r['ort_separate_ms']:.2f} | "
                f"{r['ort_separate_ms'] / r['ort_shared_ms']:.1f}x |")
        if with_torch:
            line += (f" {r['torch_shared_ms']:.2f} | {r['torch_separate_ms']:.2f} | "
                     f"{r['torch_shared_ms'] / r['ort_shared_ms']:.1f}x | {r['torch_separate_ms'] / r['ort_shared_ms']:.1f}x |")
        lines.append(line)
    return lines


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
    model = Path(args.model)
    rows = measure(model, [int(k) for k in args.ks.split(",")], [int(t) for t in args.threads.split(",")],
                   args.repeats, torch_twin(model) if args.torch else None)
    shown = model.relative_to(REPO) if model.is_relative_to(REPO) else model
    lines = markdown(rows)
    lines[1:1] = ["", "Command: `python benchmarks/model_latency.py --out benchmarks/results/model_latency.md`  ",
                  f"Machine: {platform.machine()}, {os.cpu_count()} cores; onnxruntime {ort.__version__}; "
                  f"model `{shown}`."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        out.with_suffix(".json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
