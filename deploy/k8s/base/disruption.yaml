# A voluntary disruption (a node drain, an upgrade) takes down at most one server, whose scenes are
# unavailable until it is back, and leaves at least one router.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: relight
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: relight
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: relight-router
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: relight-router
