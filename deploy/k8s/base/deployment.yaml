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
          # Sized from the benchmarks: a forecast costs ~2 ms of one core at K=1 (~5 ms at K=64), so one
          # inference worker is one core's worth; request that (the HPA's utilisation is measured
          # against it) and allow bursts to two for the event loop, parsing and gRPC threads beside
          # the worker. Memory: the ONNX session itself is ~60 MB, the whole process (both bundled
          # model versions, Pinocchio, HTTP and gRPC servers) peaks near 270 MB RSS; a 512Mi request
          # leaves room for a new model version loading beside the old, and the 1Gi limit stops a
          # leak long before the node suffers. tests/test_deploy_docker.py checks the peak against
          # the request.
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
