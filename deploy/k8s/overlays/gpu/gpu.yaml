apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: relight
spec:
  template:
    spec:
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: relight
          args:
            - serve
            - --scenes=/scenes
            - --addr=0.0.0.0:8080
            - --keys=/etc/relight/keys.toml
            - --web=/usr/share/relight/web
            - --environments=/usr/share/relight/envs
            - --families=/var/cache/relight/brdf-families
            - --backend=gpu
            - --gpu-memory-mib=60000
            - --shard=$(POD_INDEX)/$(RELIGHT_SHARD_COUNT)
            - --shard-members=$(RELIGHT_SHARD_MEMBERS)
            - --min-shards=$(RELIGHT_MIN_SHARDS)
            - --max-messages-per-second=$(RELIGHT_MAX_MESSAGES_PER_SECOND)
          env:
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: compute,graphics,utility
          resources:
            requests:
              cpu: "4"
              memory: 16Gi
            limits:
              memory: 32Gi
              nvidia.com/gpu: 1
