# Adds replicas (members of the ring, up to RELIGHT_SHARD_COUNT) when the servers' WebSocket
# sessions average above the target, removes them (highest ordinal first) when below. Needs the
# metric in the custom metrics API, e.g. the Prometheus Adapter with the rule
#   - seriesQuery: 'relight_sessions{namespace!="",pod!=""}'
#     resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
#     metricsQuery: 'avg_over_time(relight_sessions{<<.LabelMatchers>>}[2m])'
# A new replica takes about 1/k of the scenes (and their new sessions); sessions already open stay
# where they are until they reconnect.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: relight
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: StatefulSet
    name: relight
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Pods
      pods:
        metric:
          name: relight_sessions
        target:
          type: AverageValue
          averageValue: "6"
  behavior:
    # Scaling in closes the removed replica's sessions (1001, they reconnect): do it slowly.
    scaleDown:
      stabilizationWindowSeconds: 600
      policies:
        - type: Pods
          value: 1
          periodSeconds: 300
    scaleUp:
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
