"""Prometheus metrics in the style of Triton's: one registry per runtime, units in the names.

- ``interact_requests_total{model,version,protocol,code}``: every request, ``code`` = "ok" or the
  error code (``invalid_input``, ``model_not_found``, ``overloaded``, ...); failures are code != "ok".
- ``interact_request_duration_seconds``, ``interact_queue_duration_seconds``,
  ``interact_compute_duration_seconds``: histograms of successful requests.
- ``interact_candidates_per_request``: histogram of K.
- ``interact_batch_size``: histogram of the requests that shared one ONNX Runtime call (micro-batching).
- ``interact_queue_depth``, ``interact_inflight_requests``: executor gauges, read at scrape time.
- ``interact_model_load_state{model,version,state}``: 1 for the version's current state, else 0.
- ``interact_server_ready``: 1 when the server takes requests.
- ``interact_auth_failures_total{protocol}``: calls refused for a missing or wrong token.
- ``interact_lost_points_filled_total{protocol}``: history points sent as [0, 0, 0] (a tracker's lost
  marker) and filled before the model ran (``server.core.lost_points``); a stream's observations count
  once in every forecast whose window they fall in.
- ``interact_model_reloads_total{model,result}``: model repository loads and unloads (``ok``, ``failed``,
  ``unloaded``), by explicit call or by watching the store.
- ``interact_model_reload_duration_seconds``: how long a load (read, check, warm up) took.
- ``interact_model_store_polls_total``: looks at the store by ``model_control=poll`` (a stalled watch
  stops counting).
- ``python_gc_collections_total{generation}``, ``python_gc_objects_collected_total{generation}``:
  Python's garbage collections, each a pause of the event loop (``gc_threshold`` sets how often).
- ``interact_refusal_duration_seconds{protocol}``: from an inference request's arrival to its early
  refusal (overload) being sent: what a refusal costs the server.

Requests that fail before a model is known (a malformed body, an unknown model) are counted with
``model=""`` so that clients cannot grow the label space with made-up names.
"""

from __future__ import annotations

from typing import Callable

from prometheus_client import (
    CONTENT_TYPE_LATEST,  # noqa: F401  (re-exported for the /metrics route)
    CollectorRegistry,
    Counter,
    GCCollector,
    Gauge,
    Histogram,
    disable_created_metrics,
    generate_latest,
)

from server import request_context
from server.model_store import LoadState, ModelVersion

# Seconds: the hot path lives between 1 ms and 100 ms.
LATENCY_BUCKETS_S = (
    0.0005,
    0.001,
    0.002,
    0.003,
    0.005,
    0.0075,
    0.01,
    0.015,
    0.02,
    0.03,
    0.05,
    0.075,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
)
CANDIDATE_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
BATCH_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)

# The *_created series double every metric for no use here.
disable_created_metrics()


class Metrics:
    """The runtime's metrics; ``observe_request`` is the one call the request path makes."""

    def __init__(self, registry: CollectorRegistry | None = None):
        self.registry = registry or CollectorRegistry()
        r = self.registry
        GCCollector(registry=r)  # python_gc_collections_total{generation} and objects collected: loop pauses
        self.requests = Counter(
            "interact_requests", "Requests by outcome", ["model", "version", "protocol", "code"], registry=r
        )
        self.request_duration = Histogram(
            "interact_request_duration_seconds",
            "Time from receiving a request to its answer being ready (successful requests)",
            ["model", "version", "protocol"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.queue_duration = Histogram(
            "interact_queue_duration_seconds",
            "Time a request waited for an inference worker",
            ["model", "version"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.compute_duration = Histogram(
            "interact_compute_duration_seconds",
            "Time of the ONNX Runtime call",
            ["model", "version"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.candidates = Histogram(
            "interact_candidates_per_request",
            "Candidate actions per request",
            ["model", "version"],
            buckets=CANDIDATE_BUCKETS,
            registry=r,
        )
        self.batch_size = Histogram(
            "interact_batch_size",
            "Requests that shared one ONNX Runtime call",
            ["model", "version"],
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self._batch_children: dict[tuple, Histogram] = {}
        self.queue_depth = Gauge("interact_queue_depth", "Requests waiting for an inference worker", registry=r)
        self.in_flight = Gauge("interact_inflight_requests", "Requests waiting or running", registry=r)
        self.model_state = Gauge(
            "interact_model_load_state",
            "1 for the current load state of each model version",
            ["model", "version", "state"],
            registry=r,
        )
        self.ready = Gauge("interact_server_ready", "1 when the server is ready for requests", registry=r)
        self.auth_failures = Counter(
            "interact_auth_failures", "Calls refused for a missing or wrong bearer token", ["protocol"], registry=r
        )
        self.lost_points_filled = Counter(
            "interact_lost_points_filled", "History points sent as [0, 0, 0] (lost markers) and filled", ["protocol"],
            registry=r,
        )
        self.reloads = Counter(
            "interact_model_reloads", "Model repository loads and unloads by result", ["model", "result"], registry=r
        )
        self.store_polls = Counter("interact_model_store_polls", "Looks at the model store by the poll watch", registry=r)
        self.refusal_duration = Histogram(
            "interact_refusal_duration_seconds",
            "Time from an inference request's arrival to its early refusal (overload) being sent",
            ["protocol"],
            buckets=(0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.1),
            registry=r,
        )
        self.reload_duration = Histogram(
            "interact_model_reload_duration_seconds",
            "Time to read, check and warm up a model version",
            buckets=(0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0),
            registry=r,
        )
        self._children: dict[tuple, tuple] = {}
        # Several server processes (server.processes): this one's exposition in, everyone's out.
        self.combine: Callable[[bytes], bytes] | None = None

    def bind(
        self, *, queue_depth: Callable[[], float], in_flight: Callable[[], float], ready: Callable[[], bool]
    ) -> None:
        """Gauges read at scrape time from the live objects."""
        self.queue_depth.set_function(queue_depth)
        self.in_flight.set_function(in_flight)
        self.ready.set_function(lambda: 1.0 if ready() else 0.0)

    def observe_request(
        self,
        *,
        model: str,
        version: str,
        protocol: str,
        code: str,
        total_s: float,
        queue_s: float | None = None,
        compute_s: float | None = None,
        candidates: int | None = None,
    ) -> None:
        """Count one request; durations and K are recorded for successful ones."""
        self.requests.labels(model, version, protocol, code).inc()
        info = request_context.current()
        if info is not None:  # the request's log line and span name what the service resolved
            info.observe(model, version, code, candidates)
        if code != "ok":
            return
        key = (model, version, protocol)
        children = self._children.get(key)
        if children is None:
            children = (
                self.request_duration.labels(model, version, protocol),
                self.queue_duration.labels(model, version),
                self.compute_duration.labels(model, version),
                self.candidates.labels(model, version),
            )
            self._children[key] = children
        request, queue, compute, per_request = children
        request.observe(total_s)
        if queue_s is not None:
            queue.observe(queue_s)
        if compute_s is not None:
            compute.observe(compute_s)
        if candidates is not None:
            per_request.observe(candidates)

    def observe_batch(self, model: ModelVersion, jobs: int, rows: int) -> None:
        """Executor listener: one ONNX Runtime call shared by ``jobs`` requests (``rows`` batch rows)."""
        key = (model.name, model.version)
        child = self._batch_children.get(key)
        if child is None:
            child = self._batch_children[key] = self.batch_size.labels(model.name, str(model.version))
        child.observe(jobs)

    def set_model_state(self, entry: ModelVersion) -> None:
        """Store listener: flip the state-set gauge of one version."""
        for state in LoadState:
            self.model_state.labels(entry.name, str(entry.version), state.value).set(
                1.0 if entry.state is state else 0.0
            )

    def exposition(self) -> bytes:
        """The Prometheus text format of every metric (of every server process, when there are several)."""
        own = self.own_exposition()
        return own if self.combine is None else self.combine(own)

    def own_exposition(self) -> bytes:
        """This process's metrics only."""
        return generate_latest(self.registry)
