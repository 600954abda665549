# Prometheus: scrape every pod of the InteRACT forecasting service, found through the Kubernetes API.
# Merge the scrape job into an existing configuration, or run with this file as it is:
#   promtool check config deploy/monitoring/prometheus.yml
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - alerts.yaml

scrape_configs:
  - job_name: interact-forecast
    metrics_path: /metrics
    scheme: http
    # Latency histograms are rates over minutes: 15 s resolution is plenty.
    scrape_interval: 15s
    scrape_timeout: 5s
    kubernetes_sd_configs:
      - role: pod
        # Limit discovery to the service's namespace (deploy/k8s/overlays/example uses "interact").
        namespaces:
          names: [interact]
    relabel_configs:
      # The service's pods (labels from deploy/k8s/base) ...
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
        regex: interact-forecast
        action: keep
      # ... on their HTTP port, which serves /metrics (one target per pod, not one per port).
      - source_labels: [__meta_kubernetes_pod_container_port_name]
        regex: http
        action: keep
      # Only running pods: a pending or finished pod has no address to scrape.
      - source_labels: [__meta_kubernetes_pod_phase]
        regex: Running
        action: keep
      - source_labels: [__meta_kubernetes_namespace]
        target_label: namespace
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: pod
      - source_labels: [__meta_kubernetes_pod_node_name]
        target_label: node
