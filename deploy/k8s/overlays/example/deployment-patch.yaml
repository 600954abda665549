# Two server processes per pod (INTERACT_PROCESSES in configmap-patch.yaml): twice the CPU.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: interact-forecast
spec:
  template:
    spec:
      containers:
        - name: server
          resources:
            requests:
              cpu: "2"
              memory: 768Mi
            limits:
              cpu: "3"
              memory: 1536Mi
