# Alerting rules for the InteRACT forecasting service (metrics: server/metrics.py).
#   promtool check rules deploy/monitoring/alerts.yaml
#   promtool test rules deploy/monitoring/alerts_test.yaml
#
# Outcome codes of interact_requests_total: "ok"; the client's fault: malformed_body, invalid_input,
# model_not_found, cancelled; the server's: overloaded, deadline_exceeded, not_ready, internal.
groups:
  - name: interact-forecast.rules
    rules:
      - record: interact:requests:rate5m
        expr: sum by (namespace, model, protocol) (rate(interact_requests_total[5m]))
      - record: interact:requests_failed:rate5m
        expr: >-
          sum by (namespace, model, protocol)
          (rate(interact_requests_total{code=~"overloaded|deadline_exceeded|not_ready|internal"}[5m]))
      - record: interact:request_duration_seconds:p99_5m
        expr: >-
          histogram_quantile(0.99,
          sum by (namespace, model, protocol, le) (rate(interact_request_duration_seconds_bucket[5m])))

  - name: interact-forecast.alerts
    rules:
      - alert: InteractHighErrorRate
        expr: >-
          sum by (namespace) (rate(interact_requests_total{code=~"overloaded|deadline_exceeded|not_ready|internal"}[5m]))
          / sum by (namespace) (rate(interact_requests_total{code!~"malformed_body|invalid_input|model_not_found|cancelled"}[5m]))
          > 0.05
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: More than 5% of forecasts fail on the server's side
          description: >-
            {{ $value | humanizePercentage }} of well-formed requests in {{ $labels.namespace }} ended
            overloaded, past their deadline, not ready or with an internal error over the last 5 minutes.

      - alert: InteractInternalErrors
        expr: sum by (namespace, pod) (rate(interact_requests_total{code="internal"}[5m])) > 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: The server answers with internal errors
          description: "{{ $labels.pod }} returned internal errors for 5 minutes: read its log."

      - alert: InteractP99LatencyHigh
        expr: >-
          histogram_quantile(0.99,
          sum by (namespace, le) (rate(interact_request_duration_seconds_bucket[5m]))) > 0.05
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: p99 forecast latency above 50 ms
          description: >-
            p99 request duration in {{ $labels.namespace }} is {{ $value | humanizeDuration }}.
            A forecast costs a few ms of compute: compare interact_queue_duration_seconds (waiting,
            scale out) with interact_compute_duration_seconds (slow CPU, too many candidates).

      - alert: InteractQueueSaturated
        # Half of INTERACT_MAX_QUEUE (32 in deploy/k8s/base/configmap.yaml) waiting on average.
        expr: avg_over_time(interact_queue_depth[5m]) > 16
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: The inference queue stays half full
          description: "{{ $labels.pod }} has {{ $value }} requests waiting on average: add replicas."

      - alert: InteractRequestsRefused
        expr: sum by (namespace, pod) (rate(interact_requests_total{code="overloaded"}[5m])) > 0.1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: Requests refused because the queue is full
          description: "{{ $labels.pod }} refuses {{ $value }} requests/s with 503 / RESOURCE_EXHAUSTED."

      - alert: InteractStreamsRefused
        expr: sum by (namespace, pod) (rate(interact_grpc_streams_refused_total[5m])) > 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: StreamForecast calls refused at the stream limit
          description: >-
            {{ $labels.pod }} is at INTERACT_MAX_STREAMS and refuses new streams. Streams stay on the pod
            they opened on, so new replicas only help new connections.

      - alert: InteractNotReady
        expr: interact_server_ready == 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: A server has not been ready for 5 minutes
          description: "{{ $labels.pod }} reports not ready: its model is not loaded or it is shutting down."

      - alert: InteractModelLoadFailed
        expr: interact_model_load_state{state="failed"} == 1
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: A model version failed to load
          description: >-
            {{ $labels.model }} version {{ $labels.version }} on {{ $labels.pod }} failed its checks
            (card, sha256, tensors) or its load; /v1/models gives the reason.

      - alert: InteractTargetDown
        expr: up{job="interact-forecast"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: Prometheus cannot scrape a server
          description: "{{ $labels.pod }} has not answered /metrics for 2 minutes."
