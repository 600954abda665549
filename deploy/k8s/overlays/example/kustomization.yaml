# An example environment: its own namespace, a registry image at a fixed tag, three replicas, two
# server processes per pod on bigger pods.
#   kubectl kustomize deploy/k8s/overlays/example
#   kubectl apply -k deploy/k8s/overlays/example
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

namespace: interact

resources:
  - namespace.yaml
  - ../../base

images:
  - name: interact-forecast
    newName: registry.example.com/robotics/interact-forecast
    newTag: 0.1.0

replicas:
  - name: interact-forecast
    count: 3

patches:
  - path: deployment-patch.yaml
  - path: configmap-patch.yaml
  - target:
      kind: HorizontalPodAutoscaler
      name: interact-forecast
    patch: |-
      - op: replace
        path: /spec/minReplicas
        value: 3
      - op: replace
        path: /spec/maxReplicas
        value: 20
