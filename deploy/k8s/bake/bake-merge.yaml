# Merges the parts into the scene's transport file once all of them exist; `relight merge` checks
# each (checksum, same scene version and settings, every shard exactly once) before writing.
apiVersion: batch/v1
kind: Job
metadata:
  name: relight-bake-merge
  labels:
    app.kubernetes.io/name: relight-bake
spec:
  backoffLimit: 2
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
      initContainers:
        - name: wait-for-parts
          image: relight:latest
          command: ["sh", "-c", "until [ \"$(ls /scenes/parts/demo/part-*.rlt 2>/dev/null | wc -l)\" -ge 8 ]; do sleep 10; done"]
          volumeMounts:
            - name: scenes
              mountPath: /scenes
              readOnly: true
      containers:
        - name: merge
          image: relight:latest
          command: ["sh", "-c", "relight merge /scenes/parts/demo/part-*.rlt --out /scenes/demo.rlt"]
          volumeMounts:
            - name: scenes
              mountPath: /scenes
      volumes:
        - name: scenes
          persistentVolumeClaim:
            claimName: relight-scenes
