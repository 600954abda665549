# Scale on CPU: the service is compute-bound (ONNX Runtime), so CPU tracks load. Utilisation is against
# the 1-CPU request. New pods take new connections only: existing gRPC streams stay where they are until
# they reconnect.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: interact-forecast
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: interact-forecast
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
    # Queue depth per pod, through a custom-metrics adapter (e.g. prometheus-adapter exposing
    # interact_queue_depth as a pods metric). Uncomment once the adapter serves it:
    # - type: Pods
    #   pods:
    #     metric:
    #       name: interact_queue_depth
    #     target:
    #       type: AverageValue
    #       averageValue: "4"
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 30
    scaleDown:
      # Scaling down cuts streams (they reconnect elsewhere): do it slowly.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
