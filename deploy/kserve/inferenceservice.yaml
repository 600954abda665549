# KServe: the service's image as a custom predictor speaking the Open Inference Protocol (KServe v2).
# The server answers /v2/health/live, /v2/health/ready, /v2/models/interact[/ready|/infer] on HTTP and
# the v2 GRPCInferenceService on gRPC, so KServe's probes, its v2 clients and tritonclient all work.
#
# The container speaks the protocol itself: no KServe runtime, storage initializer or protocolVersion is
# involved, and the model store is the one baked into the image.
#
# Knative (KServe's Serverless mode) routes one container port per service, so HTTP and gRPC are two
# InferenceServices on the same image. RawDeployment mode (annotation below) gives a plain Deployment
# + Service + HPA with no scale-to-zero: a planner in a control loop should not wait for a cold start.
#
#   kubectl apply -f deploy/kserve/inferenceservice.yaml
#   curl http://<host of interact>/v2/models/interact/ready
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: interact
  annotations:
    serving.kserve.io/deploymentMode: RawDeployment
    serving.kserve.io/autoscalerClass: hpa
    serving.kserve.io/metric: cpu
    serving.kserve.io/targetUtilizationPercentage: "70"
spec:
  predictor:
    minReplicas: 2
    maxReplicas: 10
    containers:
      - name: kserve-container
        image: registry.example.com/robotics/interact-forecast:0.1.0
        env:
          - name: INTERACT_HTTP_HOST
            value: "0.0.0.0"
          - name: INTERACT_HTTP_PORT
            value: "8000"
          - name: INTERACT_MODEL_STORE
            value: /app/model_store
        ports:
          # KServe's REST v2 port; the name tells Knative the protocol (http1 or h2c).
          - name: http1
            containerPort: 8000
            protocol: TCP
        readinessProbe:
          httpGet:
            path: /v2/health/ready
            port: 8000
          periodSeconds: 5
        livenessProbe:
          httpGet:
            path: /v2/health/live
            port: 8000
          periodSeconds: 10
        resources:
          requests:
            cpu: "1"
            memory: 512Mi
          limits:
            cpu: "2"
            memory: 1Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities:
            drop: ["ALL"]
        volumeMounts:
          - name: tmp
            mountPath: /tmp
    volumes:
      - name: tmp
        emptyDir:
          medium: Memory
          sizeLimit: 64Mi
---
# The same image over gRPC (interact.v1.ForecastService and the v2 GRPCInferenceService).
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: interact-grpc
  annotations:
    serving.kserve.io/deploymentMode: RawDeployment
    serving.kserve.io/autoscalerClass: hpa
    serving.kserve.io/metric: cpu
    serving.kserve.io/targetUtilizationPercentage: "70"
spec:
  predictor:
    minReplicas: 2
    maxReplicas: 10
    containers:
      - name: kserve-container
        image: registry.example.com/robotics/interact-forecast:0.1.0
        env:
          - name: INTERACT_HTTP_HOST
            value: "0.0.0.0"
          - name: INTERACT_HTTP_PORT
            value: "8000"
          - name: INTERACT_GRPC_HOST
            value: "0.0.0.0"
          - name: INTERACT_GRPC_PORT
            value: "50051"
          - name: INTERACT_MODEL_STORE
            value: /app/model_store
        ports:
          # h2c: HTTP/2 without TLS, i.e. gRPC.
          - name: h2c
            containerPort: 50051
            protocol: TCP
        # Probes still use the HTTP port inside the pod.
        readinessProbe:
          httpGet:
            path: /v2/health/ready
            port: 8000
          periodSeconds: 5
        livenessProbe:
          httpGet:
            path: /v2/health/live
            port: 8000
          periodSeconds: 10
        resources:
          requests:
            cpu: "1"
            memory: 512Mi
          limits:
            cpu: "2"
            memory: 1Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities:
            drop: ["ALL"]
        volumeMounts:
          - name: tmp
            mountPath: /tmp
    volumes:
      - name: tmp
        emptyDir:
          medium: Memory
          sizeLimit: 64Mi
