# Relight on Kubernetes: the base every overlay builds on (deploy/k8s/overlays/cpu, .../gpu).
#
# - relight.yaml: a StatefulSet of servers, one shard of the scene catalogue each
#   (`--shard ORDINAL/COUNT`), scenes from a shared read-only volume, and its headless Service.
# - router.yaml: nginx routing every request and WebSocket session by the scene id's consistent
#   hash (router/*.conf, the files server/tests/router.rs runs locally) to the replica holding it.
# - disruption.yaml: PodDisruptionBudgets (one server and one router down at a time at most).
# - autoscaler.yaml: a HorizontalPodAutoscaler on the servers' active sessions (relight_sessions).
# - settings.env: the shard count and member names both sides agree on; api-keys.toml: the
#   Secret of API keys (replace the example tokens before deploying).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: relight
labels:
  - pairs:
      app.kubernetes.io/part-of: relight
    includeSelectors: false
resources:
  - namespace.yaml
  - relight.yaml
  - router.yaml
  - disruption.yaml
  - autoscaler.yaml
configMapGenerator:
  - name: relight-settings
    envs:
      - settings.env
  - name: relight-router
    files:
      - nginx.conf
      - router/scene-key.conf
      - router/upstream-hash.conf
      - router/locations.conf
secretGenerator:
  - name: relight-api-keys
    files:
      - keys.toml=api-keys.toml
