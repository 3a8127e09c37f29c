# GPU nodes: each server gets one NVIDIA GPU, runs --backend gpu (Vulkan through the NVIDIA
# container toolkit, which needs the graphics capability), and lands only on GPU nodes.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - path: gpu.yaml
    target:
      kind: StatefulSet
      name: relight
