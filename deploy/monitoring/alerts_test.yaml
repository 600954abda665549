# Unit tests of alerts.yaml on synthetic series: promtool test rules deploy/monitoring/alerts_test.yaml
rule_files:
  - alerts.yaml

evaluation_interval: 1m

tests:
  # 10 forecasts/s succeed and 1/s is refused: 9% server-side failures.
  - interval: 1m
    input_series:
      - series: 'interact_requests_total{namespace="interact",pod="a",model="interact",version="1",protocol="http",code="ok"}'
        values: '0+600x30'
      - series: 'interact_requests_total{namespace="interact",pod="a",model="interact",version="1",protocol="http",code="overloaded"}'
        values: '0+60x30'
      # client errors do not count against the server
      - series: 'interact_requests_total{namespace="interact",pod="a",model="",version="",protocol="http",code="invalid_input"}'
        values: '0+6000x30'
    alert_rule_test:
      - eval_time: 4m
        alertname: InteractHighErrorRate
        exp_alerts: []
      - eval_time: 15m
        alertname: InteractHighErrorRate
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: interact
            exp_annotations:
              summary: 'More than 5% of forecasts fail on the server''s side'
              description: '9.091% of well-formed requests in interact ended overloaded, past their deadline, not ready or with an internal error over the last 5 minutes.'
      - eval_time: 15m
        alertname: InteractRequestsRefused
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: interact
              pod: a
            exp_annotations:
              summary: 'Requests refused because the queue is full'
              description: 'a refuses 1 requests/s with 503 / RESOURCE_EXHAUSTED.'
      - eval_time: 15m
        alertname: InteractInternalErrors
        exp_alerts: []

  # Only client errors: no server-side alert.
  - interval: 1m
    input_series:
      - series: 'interact_requests_total{namespace="interact",pod="a",model="",version="",protocol="grpc",code="invalid_input"}'
        values: '0+600x30'
      - series: 'interact_requests_total{namespace="interact",pod="a",model="interact",version="1",protocol="grpc",code="ok"}'
        values: '0+60x30'
    alert_rule_test:
      - eval_time: 20m
        alertname: InteractHighErrorRate
        exp_alerts: []

  # Internal errors.
  - interval: 1m
    input_series:
      - series: 'interact_requests_total{namespace="interact",pod="a",model="interact",version="1",protocol="grpc",code="internal"}'
        values: '0+1x30'
    alert_rule_test:
      - eval_time: 15m
        alertname: InteractInternalErrors
        exp_alerts:
          - exp_labels:
              severity: critical
              namespace: interact
              pod: a
            exp_annotations:
              summary: 'The server answers with internal errors'
              description: 'a returned internal errors for 5 minutes: read its log.'

  # Every request takes 50-100 ms: p99 ~ 99.5 ms.
  - interval: 1m
    input_series:
      - series: 'interact_request_duration_seconds_bucket{namespace="interact",pod="a",model="interact",version="1",protocol="http",le="0.05"}'
        values: '0+0x30'
      - series: 'interact_request_duration_seconds_bucket{namespace="interact",pod="a",model="interact",version="1",protocol="http",le="0.1"}'
        values: '0+600x30'
      - series: 'interact_request_duration_seconds_bucket{namespace="interact",pod="a",model="interact",version="1",protocol="http",le="+Inf"}'
        values: '0+600x30'
    alert_rule_test:
      - eval_time: 20m
        alertname: InteractP99LatencyHigh
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: interact
            exp_annotations:
              summary: 'p99 forecast latency above 50 ms'
              description: 'p99 request duration in interact is 99.5ms. A forecast costs a few ms of compute: compare interact_queue_duration_seconds (waiting, scale out) with interact_compute_duration_seconds (slow CPU, too many candidates).'
    promql_expr_test:
      - expr: interact:request_duration_seconds:p99_5m
        eval_time: 20m
        exp_samples:
          - labels: 'interact:request_duration_seconds:p99_5m{namespace="interact",model="interact",protocol="http"}'
            value: 0.0995

  # Every request under 5 ms: no latency alert.
  - interval: 1m
    input_series:
      - series: 'interact_request_duration_seconds_bucket{namespace="interact",pod="a",model="interact",version="1",protocol="http",le="0.005"}'
        values: '0+600x30'
      - series: 'interact_request_duration_seconds_bucket{namespace="interact",pod="a",model="interact",version="1",protocol="http",le="+Inf"}'
        values: '0+600x30'
    alert_rule_test:
      - eval_time: 20m
        alertname: InteractP99LatencyHigh
        exp_alerts: []

  # A pod at its stream limit.
  - interval: 1m
    input_series:
      - series: 'interact_grpc_streams_refused_total{namespace="interact",pod="a"}'
        values: '0+3x30'
      - series: 'interact_grpc_streams_refused_total{namespace="interact",pod="b"}'
        values: '0x30'
    alert_rule_test:
      - eval_time: 15m
        alertname: InteractStreamsRefused
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: interact
              pod: a
            exp_annotations:
              summary: 'StreamForecast calls refused at the stream limit'
              description: 'a is at INTERACT_MAX_STREAMS and refuses new streams. Streams stay on the pod they opened on, so new replicas only help new connections.'

  # Queue, readiness, model load and scrape failures.
  - interval: 1m
    input_series:
      - series: 'interact_queue_depth{namespace="interact",pod="a"}'
        values: '20x30'
      - series: 'interact_queue_depth{namespace="interact",pod="b"}'
        values: '2x30'
      - series: 'interact_server_ready{namespace="interact",pod="a"}'
        values: '0x30'
      - series: 'interact_server_ready{namespace="interact",pod="b"}'
        values: '1x30'
      - series: 'interact_model_load_state{namespace="interact",pod="a",model="interact",version="2",state="failed"}'
        values: '1x30'
      - series: 'interact_model_load_state{namespace="interact",pod="a",model="interact",version="1",state="failed"}'
        values: '0x30'
      - series: 'up{job="interact-forecast",namespace="interact",pod="c"}'
        values: '0x30'
      - series: 'up{job="interact-forecast",namespace="interact",pod="a"}'
        values: '1x30'
    alert_rule_test:
      - eval_time: 15m
        alertname: InteractQueueSaturated
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: interact
              pod: a
            exp_annotations:
              summary: 'The inference queue stays half full'
              description: 'a has 20 requests waiting on average: add replicas.'
      - eval_time: 10m
        alertname: InteractNotReady
        exp_alerts:
          - exp_labels:
              severity: critical
              namespace: interact
              pod: a
            exp_annotations:
              summary: 'A server has not been ready for 5 minutes'
              description: 'a reports not ready: its model is not loaded or it is shutting down.'
      - eval_time: 5m
        alertname: InteractModelLoadFailed
        exp_alerts:
          - exp_labels:
              severity: critical
              namespace: interact
              pod: a
              model: interact
              version: "2"
              state: failed
            exp_annotations:
              summary: 'A model version failed to load'
              description: 'interact version 2 on a failed its checks (card, sha256, tensors) or its load; /v1/models gives the reason.'
      - eval_time: 5m
        alertname: InteractTargetDown
        exp_alerts:
          - exp_labels:
              severity: critical
              job: interact-forecast
              namespace: interact
              pod: c
            exp_annotations:
              summary: 'Prometheus cannot scrape a server'
              description: 'c has not answered /metrics for 2 minutes.'
