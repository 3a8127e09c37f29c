# Pod INDEX of COUNT bakes shard INDEX/COUNT of the scene's receivers (`relight bake --shard`).
# Set the scene, COUNT (completions and parallelism, and the --shard argument) and the bake
# settings; every part must be baked with the same ones, or the merge refuses it.
apiVersion: batch/v1
kind: Job
metadata:
  name: relight-bake-parts
  labels:
    app.kubernetes.io/name: relight-bake
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: relight-bake
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: bake
          image: relight:latest
          args:
            - bake
            - --scene=/sources/demo/scene.toml
            - --resolution=32
            - --samples=2
            - --shard=$(JOB_COMPLETION_INDEX)/8
            - --out=/scenes/parts/demo/part-$(JOB_COMPLETION_INDEX).rlt
          resources:
            requests:
              cpu: "8"
              memory: 8Gi
          volumeMounts:
            - name: sources
              mountPath: /sources
              readOnly: true
            - name: scenes
              mountPath: /scenes
      volumes:
        # Scene manifests and their models and textures.
        - name: sources
          persistentVolumeClaim:
            claimName: relight-sources
            readOnly: true
        - name: scenes
          persistentVolumeClaim:
            claimName: relight-scenes
