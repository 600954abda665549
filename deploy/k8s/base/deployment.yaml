apiVersion: apps/v1
kind: Deployment
metadata:
  name: interact-forecast
spec:
  replicas: 2
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0   # a new pod must be ready (model loaded and warmed) before an old one goes
  selector:
    matchLabels:
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/component: server
      annotations:
        # For Prometheus set-ups that discover pods by annotation; deploy/monitoring/prometheus.yml
        # selects by label and port name instead.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: interact-forecast
      automountServiceAccountToken: false
      # preStop sleep (10 s) + INTERACT_SHUTDOWN_GRACE_S (30 s) + 5 s margin. Streams that are still
      # open after that are cut; clients reconnect to another pod and re-send their last second.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: interact-forecast
              app.kubernetes.io/component: server
      containers:
        - name: server
          image: interact-forecast
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          envFrom:
            - configMapRef:
                name: interact-forecast-config
          # Sized from the latency benchmark: ~2 ms per forecast on one core, ~60 MB RSS for the ONNX
          # Runtime session plus Python. Request one core (one inference worker's worth, which is what
          # the HPA's utilisation is measured against) and allow bursts to two (event loop, parsing,
          # gRPC threads beside the worker). 512Mi request leaves room for the runtime libraries and
          # a second model version loading beside the first; 1Gi limit stops a leak long before the
          # node suffers.
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          # Loading and warming the model takes seconds; allow up to 2 minutes before liveness counts.
          startupProbe:
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          # Ready: the model is loaded and warmed and the server is not shutting down. A not-ready pod
          # leaves the Service's endpoints but is not restarted.
          readinessProbe:
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # Live: the process answers at all. Failing this restarts the container.
          livenessProbe:
            httpGet:
              path: /v2/health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          lifecycle:
            preStop:
              # Keep serving while the endpoint removal reaches every kube-proxy and client; SIGTERM
              # comes after this.
              exec:
                command: ["sleep", "10"]
          securityContext:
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
