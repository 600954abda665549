apiVersion: v1
kind: ConfigMap
metadata:
  name: interact-forecast-config
data:
  INTERACT_WORKERS: "2"
  INTERACT_MAX_QUEUE: "64"
  # Forecasts that cannot be answered within 50 ms are not computed (the planner has moved on).
  INTERACT_DEFAULT_DEADLINE_MS: "50"
