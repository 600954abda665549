"""The reference every service figure is divided by: ONNX Runtime alone, on the same input.

- ``latency``: one session (the server's thread settings), the same scene, calls back to back, or
  one every ``gap_s`` seconds (a stream at 15 Hz calls the model every 67 ms, and a model called
  that rarely runs from cold caches: on this machine ~3x slower than back to back).
- ``throughput``: ``callers`` threads calling one shared session as fast as they can (ORT releases
  the GIL, so two callers use two cores): the most forecasts per second the model allows.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from benchmarks import payloads


def session(model: Path, intra_threads: int = 1) -> ort.InferenceSession:
    from server.model_store import session_options

    return ort.InferenceSession(str(model), session_options(intra_threads, 1), providers=["CPUExecutionProvider"])


def _feeds(sess: ort.InferenceSession, k: int) -> dict[str, np.ndarray]:
    names = {node.name for node in sess.get_inputs()}
    return {name: value for name, value in payloads.feeds(k).items() if name in names}


def latency(model: Path, k: int, repeats: int = 300, intra_threads: int = 1, gap_s: float = 0.0,
            warmup: int = 20) -> dict:
    """Percentiles (ms) of ``repeats`` calls on the benchmark's scene with K candidates."""
    sess = session(model, intra_threads)
    feeds = _feeds(sess, k)
    for _ in range(warmup):
        sess.run(None, feeds)
    samples, cpu_s = [], 0.0
    for _ in range(repeats):
        if gap_s:
            time.sleep(gap_s)
        cpu_started, started = time.process_time(), time.perf_counter()
        sess.run(None, feeds)
        samples.append(time.perf_counter() - started)
        cpu_s += time.process_time() - cpu_started
    ms = np.asarray(samples) * 1e3
    p50, p90, p99 = np.percentile(ms, [50, 90, 99])
    return {"k": k, "intra_threads": intra_threads, "gap_s": gap_s, "calls": repeats,
            "p50_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
            "cpu_us_per_call": cpu_s / repeats * 1e6}


def throughput(model: Path, k: int, callers: int, duration_s: float = 2.0, intra_threads: int = 1) -> dict:
    """Calls per second of ``callers`` threads sharing one session for ``duration_s``."""
    sess = session(model, intra_threads)
    feeds = _feeds(sess, k)
    for _ in range(20):
        sess.run(None, feeds)
    counts = [0] * callers
    start = threading.Event()
    end_at = [0.0]

    def call(i: int) -> None:
        start.wait()
        n = 0
        while time.perf_counter() < end_at[0]:
            sess.run(None, feeds)
            n += 1
        counts[i] = n

    threads = [threading.Thread(target=call, args=(i,)) for i in range(callers)]
    for thread in threads:
        thread.start()
    began = time.perf_counter()
    end_at[0] = began + duration_s
    start.set()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - began
    return {"k": k, "callers": callers, "intra_threads": intra_threads, "throughput_rps": sum(counts) / elapsed}


def batched(model: Path, k: int, batch: int, repeats: int = 200, intra_threads: int = 1) -> dict:
    """One call carrying ``batch`` scenes (what micro-batching makes of ``batch`` queued requests)."""
    sess = session(model, intra_threads)
    one = _feeds(sess, k)
    feeds = {name: np.concatenate([value] * batch) for name, value in one.items()}
    for _ in range(10):
        sess.run(None, feeds)
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        sess.run(None, feeds)
        samples.append(time.perf_counter() - started)
    p50 = float(np.median(samples) * 1e3)
    return {"k": k, "batch": batch, "p50_ms": p50, "per_request_ms": p50 / batch}
