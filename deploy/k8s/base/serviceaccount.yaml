# The server never talks to the Kubernetes API: no token in the pod.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: interact-forecast
automountServiceAccountToken: false
