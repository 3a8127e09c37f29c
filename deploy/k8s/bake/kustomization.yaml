# A distributed bake (docs/DEPLOY.md, "Baking on the cluster"): an Indexed Job whose pods each bake
# one contiguous range of a scene's receivers into a part file on the shared scenes volume, then a
# Job that validates and merges the parts into SCENE.rlt (atomically: a temporary file, renamed).
# Apply bake-parts.yaml, wait for it to complete, then apply bake-merge.yaml:
#   kubectl apply -k deploy/k8s/bake   (both; the merge's init container waits for every part)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: relight
resources:
  - bake-parts.yaml
  - bake-merge.yaml
