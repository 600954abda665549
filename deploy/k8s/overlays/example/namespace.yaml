apiVersion: v1
kind: Namespace
metadata:
  name: interact
  labels:
    # The pods run as non-root with a read-only root and no capabilities: the restricted level holds.
    pod-security.kubernetes.io/enforce: restricted
