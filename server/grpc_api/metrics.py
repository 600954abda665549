"""Stream metrics, registered on the runtime's registry so `/metrics` shows them next to the rest.

- ``interact_grpc_open_streams``: StreamForecast calls open now (state held for each).
- ``interact_grpc_streams_refused_total``: calls refused because ``max_streams`` were open.
- ``interact_grpc_stream_responses_total{status}``: stream responses by status (``ok`` = a forecast).
- ``interact_grpc_stream_skipped_total``: due forecasts superseded by newer state (latest wins).

Requests themselves (unary and streamed forecasts alike) are counted by the runtime's request
metrics with ``protocol="grpc"``.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge


class StreamMetrics:
    def __init__(self, registry: CollectorRegistry):
        self.open_streams = Gauge("interact_grpc_open_streams", "Open StreamForecast calls", registry=registry)
        self.refused = Counter(
            "interact_grpc_streams_refused", "StreamForecast calls refused at the stream limit", registry=registry
        )
        self.responses = Counter(
            "interact_grpc_stream_responses", "StreamForecast responses by status", ["status"], registry=registry
        )
        self.skipped = Counter(
            "interact_grpc_stream_skipped", "Due stream forecasts superseded by newer state", registry=registry
        )
