"""The planner-facing client: one interface over HTTP or gRPC, sync or async.

    client = ForecastClient.http("http://127.0.0.1:8000")     # or ForecastClient.grpc("127.0.0.1:50051")
    result = client.forecast(human_history, robot_history, {"a": goal_a, "b": goal_b}, deadline_s=0.05)
    result.ranking[0], result["a"].human_future, result["a"].min_clearance_m

Requests are validated here first (shapes, finiteness, unique ids), so a typo fails before it costs
a round trip. Refusals (503 / UNAVAILABLE / RESOURCE_EXHAUSTED) are retried with backoff within the
deadline; see `retry.py`.
"""

from __future__ import annotations

import time
from dataclasses import replace

from .grpc_transport import AsyncGrpcTransport, GrpcTransport
from .http_transport import AsyncHttpTransport, HttpTransport
from .retry import Deadline, RetryPolicy, acall_with_retry, call_with_retry
from .types import ForecastRequest, ForecastResult, Health, ModelInfo

DEFAULT_HTTP_URL = "http://127.0.0.1:8000"
DEFAULT_GRPC_TARGET = "127.0.0.1:50051"


def _finish(result: ForecastResult, started: float, attempts: int) -> ForecastResult:
    return replace(result, round_trip_ms=(time.perf_counter() - started) * 1000.0, attempts=attempts)


class ForecastClient:
    """Blocking client. Thread-safe: share one per process (connections are pooled)."""

    def __init__(self, transport, *, retry: RetryPolicy | None = None, deadline_s: float | None = None):
        self.transport = transport
        self.retry = retry or RetryPolicy()
        self.deadline_s = deadline_s  # used when a call gives none

    @classmethod
    def http(cls, url: str = DEFAULT_HTTP_URL, *, token: str | None = None, timeout_s: float = 10.0,
             retry: RetryPolicy | None = None, deadline_s: float | None = None,
             compact: bool = False) -> "ForecastClient":
        """``compact``: ask for forecasts as raw float32 bytes instead of JSON text (the same result,
        float32 arrays; cheaper for both sides at large K)."""
        transport = HttpTransport(url, token=token, timeout_s=timeout_s, compact=compact)
        return cls(transport, retry=retry, deadline_s=deadline_s)

    @classmethod
    def grpc(cls, target: str = DEFAULT_GRPC_TARGET, *, token: str | None = None, timeout_s: float = 10.0,
             retry: RetryPolicy | None = None, deadline_s: float | None = None, credentials=None) -> "ForecastClient":
        transport = GrpcTransport(target, token=token, timeout_s=timeout_s, credentials=credentials)
        return cls(transport, retry=retry, deadline_s=deadline_s)

    @property
    def protocol(self) -> str:
        return "grpc" if isinstance(self.transport, GrpcTransport) else "http"

    def _deadline(self, deadline_s: float | None) -> Deadline:
        return Deadline(self.deadline_s if deadline_s is None else deadline_s)

    def forecast(self, human_history, robot_history, candidates, *, model: str | None = None,
                 version: int | None = None, robot_base_pose=None, deadline_s: float | None = None,
                 robot: str | None = None, safety_margin_m: float | None = None) -> ForecastResult:
        """Forecast the person's next second for each candidate action.

        human_history: [15, 9, 3]; robot_history: keypoints [15, 2, 3] or joint angles [15, 7];
        candidates: a mapping id -> keypoints [2, 3] | joint angles [7] | Pose, or Candidate objects.
        robot: the server's robot description for joint and pose inputs (GET /v1/robots); with joint
        angles in the history the answer carries each candidate's whole-arm clearance too.
        safety_margin_m: each forecast then says ``unsafe`` when its clearance is below it.
        """
        request = ForecastRequest.build(
            human_history, robot_history, candidates, model=model, version=version, robot_base_pose=robot_base_pose,
            robot=robot, safety_margin_m=safety_margin_m,
        )
        return self.send(request, deadline_s=deadline_s)

    def send(self, request: ForecastRequest, *, deadline_s: float | None = None) -> ForecastResult:
        """Send an already built request (saves re-validating it in a tight loop)."""
        started = time.perf_counter()
        tries = []

        def attempt(deadline, n):
            tries.append(n)
            return self.transport.forecast(request, deadline)

        result = call_with_retry(attempt, self.retry, self._deadline(deadline_s))
        return _finish(result, started, len(tries))

    def health(self, *, deadline_s: float | None = 5.0) -> Health:
        return self.transport.health(Deadline(deadline_s))

    def models(self, *, deadline_s: float | None = None) -> list[ModelInfo]:
        return call_with_retry(lambda d, n: self.transport.models(d), self.retry, self._deadline(deadline_s))

    def stream(self, candidates=None, **settings):
        """A `ForecastStream` (gRPC only): push observations, read forecasts; see `stream.py`.
        Settings: model, version, max_rate_hz, max_gap_s, robot_base_pose, robot, safety_margin_m, keep_s,
        reconnect_timeout_s."""
        if not isinstance(self.transport, GrpcTransport):
            raise TypeError("streaming needs the gRPC transport: use ForecastClient.grpc(...)")
        from .stream import ForecastStream

        return ForecastStream(self.transport, candidates=candidates, **settings)

    def close(self) -> None:
        self.transport.close()

    def __enter__(self) -> "ForecastClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AsyncForecastClient:
    """The same interface for asyncio code: every call is a coroutine."""

    def __init__(self, transport, *, retry: RetryPolicy | None = None, deadline_s: float | None = None):
        self.transport = transport
        self.retry = retry or RetryPolicy()
        self.deadline_s = deadline_s

    @classmethod
    def http(cls, url: str = DEFAULT_HTTP_URL, *, token: str | None = None, timeout_s: float = 10.0,
             retry: RetryPolicy | None = None, deadline_s: float | None = None,
             compact: bool = False) -> "AsyncForecastClient":
        transport = AsyncHttpTransport(url, token=token, timeout_s=timeout_s, compact=compact)
        return cls(transport, retry=retry, deadline_s=deadline_s)

    @classmethod
    def grpc(cls, target: str = DEFAULT_GRPC_TARGET, *, token: str | None = None, timeout_s: float = 10.0,
             retry: RetryPolicy | None = None, deadline_s: float | None = None,
             credentials=None) -> "AsyncForecastClient":
        transport = AsyncGrpcTransport(target, token=token, timeout_s=timeout_s, credentials=credentials)
        return cls(transport, retry=retry, deadline_s=deadline_s)

    @property
    def protocol(self) -> str:
        return "grpc" if isinstance(self.transport, AsyncGrpcTransport) else "http"

    def _deadline(self, deadline_s: float | None) -> Deadline:
        return Deadline(self.deadline_s if deadline_s is None else deadline_s)

    async def forecast(self, human_history, robot_history, candidates, *, model: str | None = None,
                       version: int | None = None, robot_base_pose=None, deadline_s: float | None = None,
                       robot: str | None = None, safety_margin_m: float | None = None) -> ForecastResult:
        request = ForecastRequest.build(
            human_history, robot_history, candidates, model=model, version=version, robot_base_pose=robot_base_pose,
            robot=robot, safety_margin_m=safety_margin_m,
        )
        return await self.send(request, deadline_s=deadline_s)

    async def send(self, request: ForecastRequest, *, deadline_s: float | None = None) -> ForecastResult:
        started = time.perf_counter()
        tries = []

        async def attempt(deadline, n):
            tries.append(n)
            return await self.transport.forecast(request, deadline)

        result = await acall_with_retry(attempt, self.retry, self._deadline(deadline_s))
        return _finish(result, started, len(tries))

    async def health(self, *, deadline_s: float | None = 5.0) -> Health:
        return await self.transport.health(Deadline(deadline_s))

    async def models(self, *, deadline_s: float | None = None) -> list[ModelInfo]:
        async def attempt(d, n):
            return await self.transport.models(d)

        return await acall_with_retry(attempt, self.retry, self._deadline(deadline_s))

    def stream(self, candidates=None, **settings):
        """An `AsyncForecastStream` (gRPC only); call it inside the running event loop."""
        if not isinstance(self.transport, AsyncGrpcTransport):
            raise TypeError("streaming needs the gRPC transport: use AsyncForecastClient.grpc(...)")
        from .stream import AsyncForecastStream

        return AsyncForecastStream(self.transport, candidates=candidates, **settings)

    async def close(self) -> None:
        await self.transport.close()

    async def __aenter__(self) -> "AsyncForecastClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()
