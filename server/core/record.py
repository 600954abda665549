"""Recording: every request's outcome goes to the Prometheus metrics and the latency statistics."""

from __future__ import annotations

import asyncio
import time

from server.errors import error_code
from server.metrics import Metrics
from server.model_store import ModelVersion
from server.stats import LatencyTracker


class Recorder:
    def __init__(self, metrics: Metrics, stats: LatencyTracker):
        self.metrics = metrics
        self.stats = stats

    def failure(self, error: BaseException, protocol: str, received: float, model: ModelVersion | None = None) -> None:
        """Count a request that failed, at any step (a body that is not JSON included)."""
        code = "cancelled" if isinstance(error, asyncio.CancelledError) else error_code(error)
        name, version = (model.name, str(model.version)) if model is not None else ("", "")
        total = time.monotonic() - received
        self.metrics.observe_request(model=name, version=version, protocol=protocol, code=code, total_s=total)
        self.stats.record(model=name, version=version, protocol=protocol, ok=False, total_s=total)

    def success(
        self, model: ModelVersion, protocol: str, total_s: float, queue_s: float, compute_s: float, candidates: int,
        filled_points: int = 0,
    ) -> None:
        """Count a request answered with ``candidates`` forecasts, its histories' lost points filled."""
        measured = dict(
            model=model.name, version=str(model.version), protocol=protocol, total_s=total_s,
            queue_s=queue_s, compute_s=compute_s, candidates=candidates,
        )
        self.metrics.observe_request(code="ok", **measured)
        self.stats.record(ok=True, **measured)
        if filled_points:
            self.metrics.lost_points_filled.labels(protocol).inc(filled_points)
