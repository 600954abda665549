"""Refusing early, so that overload costs the server little and accepted requests stay fast.

Two bounds, checked when an inference request arrives (HTTP middleware, gRPC interceptor), before
its body is read or parsed:

- the executor is full (``workers + max_queue`` jobs in flight): it would refuse the job anyway,
  but only after the request had been read, decoded and validated, which under heavy overload is
  most of the event loop's time;
- ``max_inflight`` inference requests are already in progress in the process (received, and being
  parsed, queued, computed or answered; HTTP and gRPC together): past it the event loop itself is
  the bottleneck (parsing and answering), and admitting more would only lengthen every request's
  wait. An HTTP request is counted from the moment its body has arrived, so a client that sends
  slowly holds no slot.

The same count tells the executor when a request is alone in the process (``alone``: the only
inference request in progress and no forecast stream open), so that it may compute on the event
loop's thread instead of handing the job to a worker (``server.executor``).

Either way the answer is the executor's own refusal (HTTP 503 ``overloaded`` + Retry-After, gRPC
RESOURCE_EXHAUSTED + ``retry-after-ms``), counted in ``interact_requests_total{code="overloaded"}``.
Everything runs on the one event loop, so the counter needs no lock.
"""

from __future__ import annotations

INFER_GRPC_METHODS = frozenset(
    {
        "/interact.v1.ForecastService/Forecast",
        "/inference.GRPCInferenceService/ModelInfer",
    }
)


def saturated(executor) -> bool:
    """True when a new job would be refused now (``Executor.submit``'s own condition)."""
    return executor.in_flight >= executor.workers + executor.max_queue


def is_inference_path(method: str, path: str) -> bool:
    """The HTTP routes that queue inference: ``/v1/forecast`` and the KServe ``.../infer`` routes."""
    return method == "POST" and (path == "/v1/forecast" or (path.startswith("/v2/models/") and path.endswith("/infer")))


class Admission:
    """The process-wide count of inference requests in progress, and the decision to take one more."""

    def __init__(self, executor, limit: int):
        self.executor = executor
        self.limit = limit
        self.in_progress = 0
        self.streams = 0  # open StreamForecast calls (their forecasts are not counted in in_progress)

    def enter(self) -> bool:
        """Take the request (True; call ``leave`` when it is answered) or refuse it (False)."""
        if self.in_progress >= self.limit or saturated(self.executor):
            return False
        self.in_progress += 1
        return True

    def leave(self) -> None:
        self.in_progress -= 1

    def alone(self) -> bool:
        """At most one inference request (the caller's own) in progress, and no stream open."""
        return self.in_progress <= 1 and not self.streams
