# One DNS record per ready pod, for gRPC clients that balance themselves
# (target "dns:///interact-forecast-headless.<namespace>.svc:50051" with the round_robin policy).
apiVersion: v1
kind: Service
metadata:
  name: interact-forecast-headless
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
