apiVersion: v1
kind: ConfigMap
metadata:
  name: interact-forecast-config
data:
  # One server process per CPU of the request (two event loops, two model sessions, one port pair);
  # queue, in-flight and stream limits are per process.
  INTERACT_PROCESSES: "2"
  # Forecasts that cannot be answered within 50 ms are not computed (the planner has moved on).
  INTERACT_DEFAULT_DEADLINE_MS: "50"
