# CPU-only nodes: the base as it is (the servers run with --backend cpu).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
