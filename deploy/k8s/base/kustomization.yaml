# The InteRACT forecasting service: one Deployment, its Services, autoscaling and disruption budget.
#   kubectl kustomize deploy/k8s/base          # render
#   kubectl apply -k deploy/k8s/overlays/example
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

labels:
  - pairs:
      app.kubernetes.io/name: interact-forecast
      app.kubernetes.io/part-of: interact
    includeSelectors: true
    includeTemplates: true

resources:
  - serviceaccount.yaml
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml

images:
  - name: interact-forecast
    newTag: 0.1.0
