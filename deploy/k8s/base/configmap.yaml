# Server settings (server/config.py: every field is an INTERACT_<FIELD> variable).
# The Deployment loads these with envFrom; change them here or patch them in an overlay.
apiVersion: v1
kind: ConfigMap
metadata:
  name: interact-forecast-config
data:
  INTERACT_HTTP_HOST: "0.0.0.0"
  INTERACT_HTTP_PORT: "8000"
  INTERACT_GRPC_HOST: "0.0.0.0"
  INTERACT_GRPC_PORT: "50051"
  # Open StreamForecast calls per pod; more are refused (RESOURCE_EXHAUSTED) and the client retries.
  INTERACT_MAX_STREAMS: "64"
  INTERACT_MODEL_STORE: /app/model_store
  INTERACT_DEFAULT_MODEL: interact
  # One inference thread of one ORT thread: a forecast costs about 2 ms of one core, so one worker
  # serves a few hundred requests per second; the second core of the CPU limit is for the event loop,
  # JSON/protobuf parsing and gRPC. Scale out with replicas, not threads.
  INTERACT_WORKERS: "1"
  INTERACT_ORT_INTRA_THREADS: "1"
  INTERACT_ORT_INTER_THREADS: "1"
  # Requests past this many waiting are refused at once (HTTP 503, gRPC RESOURCE_EXHAUSTED);
  # deploy/monitoring/alerts.yaml's queue alert assumes this value.
  INTERACT_MAX_QUEUE: "32"
  INTERACT_MAX_CANDIDATES: "256"
  # In-flight work gets this long after SIGTERM; terminationGracePeriodSeconds covers the preStop
  # sleep plus this plus a margin.
  INTERACT_SHUTDOWN_GRACE_S: "30"
  INTERACT_LOG_LEVEL: info
