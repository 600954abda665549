"""Request statistics for humans and dashboards that do not run Prometheus.

Two views of the same requests:
- a sliding window (the last ``window_s`` seconds, at most ``max_samples`` requests per model and
  protocol) with latency percentiles and request rates: ``/v1/stats``;
- cumulative counters per model version in the shape of Triton's statistics extension
  (``model_stats[].inference_stats.{success,fail,queue,compute_infer}``): ``/v2/models/{name}/stats``.
Recording is one lock, one deque append and a few additions.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

PERCENTILES = (50, 90, 99)


@dataclass
class _Totals:
    """Cumulative counts and nanoseconds of one model version (Triton's field names)."""

    success_count: int = 0
    success_ns: int = 0
    fail_count: int = 0
    fail_ns: int = 0
    queue_count: int = 0
    queue_ns: int = 0
    compute_count: int = 0
    compute_ns: int = 0
    inference_count: int = 0  # candidates forecast (Triton counts batch items)
    execution_count: int = 0  # model runs
    last_inference_ms: int = 0


class LatencyTracker:
    """Sliding-window latency percentiles and rates, plus cumulative per-version totals. Thread-safe."""

    def __init__(self, window_s: float = 60.0, max_samples: int = 10000, clock: Callable[[], float] = time.monotonic):
        self.window_s = float(window_s)
        self.max_samples = int(max_samples)
        self._clock = clock
        self._started = clock()
        self._lock = threading.Lock()
        # (model, protocol) -> deque of (t, ok, total_s, queue_s, compute_s)
        self._windows: dict[tuple[str, str], deque] = {}
        self._totals: dict[tuple[str, str], _Totals] = {}

    def record(
        self,
        *,
        model: str,
        version: str,
        protocol: str,
        ok: bool,
        total_s: float,
        queue_s: float = 0.0,
        compute_s: float = 0.0,
        candidates: int = 0,
    ) -> None:
        now = self._clock()
        with self._lock:
            window = self._windows.get((model, protocol))
            if window is None:
                window = self._windows[(model, protocol)] = deque(maxlen=self.max_samples)
            window.append((now, ok, total_s, queue_s, compute_s))
            if not model:
                return
            totals = self._totals.get((model, version))
            if totals is None:
                totals = self._totals[(model, version)] = _Totals()
            if ok:
                totals.success_count += 1
                totals.success_ns += int(total_s * 1e9)
                totals.queue_count += 1
                totals.queue_ns += int(queue_s * 1e9)
                totals.compute_count += 1
                totals.compute_ns += int(compute_s * 1e9)
                totals.inference_count += candidates
                totals.execution_count += 1
                totals.last_inference_ms = int(time.time() * 1000)
            else:
                totals.fail_count += 1
                totals.fail_ns += int(total_s * 1e9)

    # --- the sliding window --------------------------------------------------------------------------

    def window(self) -> dict[str, Any]:
        """Percentiles (ms) and rates (requests/s) per model and protocol over the window."""
        now = self._clock()
        horizon = now - self.window_s
        span = max(1e-9, min(self.window_s, now - self._started))
        with self._lock:
            samples = {key: [s for s in window if s[0] >= horizon] for key, window in self._windows.items()}
        entries = []
        for (model, protocol), rows in sorted(samples.items()):
            if not rows:
                continue
            ok = [r for r in rows if r[1]]
            entry: dict[str, Any] = {
                "model": model or None,
                "protocol": protocol,
                "requests": len(rows),
                "failures": len(rows) - len(ok),
                "rate_per_s": len(rows) / span,
            }
            if ok:
                values = np.asarray([r[2:] for r in ok]) * 1e3
                for column, name in enumerate(("latency_ms", "queue_ms", "compute_ms")):
                    entry[name] = _summary(values[:, column])
            entries.append(entry)
        return {"window_s": self.window_s, "span_s": span, "percentiles": list(PERCENTILES), "entries": entries}

    # --- cumulative, Triton style --------------------------------------------------------------------

    def model_stats(self, versions: list[tuple[str, str]]) -> dict[str, Any]:
        """``{"model_stats": [...]}`` for the given (name, version) pairs, in Triton's layout."""
        with self._lock:
            totals = {key: _Totals(**vars(value)) for key, value in self._totals.items()}
        stats = []
        for name, version in versions:
            t = totals.get((name, version), _Totals())
            stats.append(
                {
                    "name": name,
                    "version": version,
                    "last_inference": t.last_inference_ms,
                    "inference_count": t.inference_count,
                    "execution_count": t.execution_count,
                    "inference_stats": {
                        "success": {"count": t.success_count, "ns": t.success_ns},
                        "fail": {"count": t.fail_count, "ns": t.fail_ns},
                        "queue": {"count": t.queue_count, "ns": t.queue_ns},
                        "compute_input": {"count": 0, "ns": 0},
                        "compute_infer": {"count": t.compute_count, "ns": t.compute_ns},
                        "compute_output": {"count": 0, "ns": 0},
                        "cache_hit": {"count": 0, "ns": 0},
                        "cache_miss": {"count": 0, "ns": 0},
                    },
                    "batch_stats": [],
                }
            )
        return {"model_stats": stats}


def _summary(values_ms: np.ndarray) -> dict[str, float]:
    points = np.percentile(values_ms, PERCENTILES)
    out = {f"p{p}": round(float(v), 4) for p, v in zip(PERCENTILES, points)}
    out["mean"] = round(float(values_ms.mean()), 4)
    out["max"] = round(float(values_ms.max()), 4)
    return out
