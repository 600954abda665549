# The cluster address for HTTP and gRPC. kube-proxy balances connections, not requests: a gRPC channel
# (and every stream on it) stays on the pod it first reached. See deploy/README.md, "Stream balancing".
apiVersion: v1
kind: Service
metadata:
  name: interact-forecast
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
