# The servers: replica N of the StatefulSet serves shard N/COUNT of the scenes in the shared volume
# (the scenes whose id the router's consistent hash sends to relight-N). COUNT is the most replicas
# the autoscaler may run (autoscaler.yaml) and the router's upstream lists all of them; at least
# RELIGHT_MIN_SHARDS run, and each replica holds every scene it can be sent whatever the number
# running (`--min-shards`, docs/DEPLOY.md "Autoscaling"). settings.env holds both once.
apiVersion: v1
kind: Service
metadata:
  name: relight
  labels:
    app.kubernetes.io/name: relight
spec:
  # Headless: each pod gets its own stable name, relight-N.relight.relight.svc.cluster.local,
  # which the router's upstream lists. Only ready pods are published: a member joins the router's
  # ring once its shard is loaded and leaves it when it stops, and nginx (`resolve`) routes on the
  # ring of the members it finds.
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: relight
  ports:
    - name: http
      port: 8080
      targetPort: http
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: relight
  labels:
    app.kubernetes.io/name: relight
spec:
  serviceName: relight
  # The autoscaler's minimum (RELIGHT_MIN_SHARDS); it manages the count from here.
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: relight
  template:
    metadata:
      labels:
        app.kubernetes.io/name: relight
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # The server closes WebSocket sessions (1001) on SIGTERM and finishes in-flight requests.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: relight
          image: relight:latest
          imagePullPolicy: IfNotPresent
          args:
            - serve
            - --scenes=/scenes
            - --addr=0.0.0.0:8080
            - --keys=/etc/relight/keys.toml
            - --web=/usr/share/relight/web
            - --environments=/usr/share/relight/envs
            - --families=/var/cache/relight/brdf-families
            - --backend=cpu
            - --shard=$(POD_INDEX)/$(RELIGHT_SHARD_COUNT)
            - --shard-members=$(RELIGHT_SHARD_MEMBERS)
            - --min-shards=$(RELIGHT_MIN_SHARDS)
            - --max-messages-per-second=$(RELIGHT_MAX_MESSAGES_PER_SECOND)
          env:
            - name: POD_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
          envFrom:
            - configMapRef:
                name: relight-settings
          ports:
            - name: http
              containerPort: 8080
          # The server listens once its shard is loaded: startup allows a large shard 10 minutes.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            failureThreshold: 120
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 2
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 8Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: scenes
              mountPath: /scenes
              readOnly: true
            - name: api-keys
              mountPath: /etc/relight
              readOnly: true
            - name: cache
              mountPath: /var/cache/relight
            - name: tmp
              mountPath: /tmp
      volumes:
        # The scene catalogue: transport files (ID.rlt, ID.triple.rlt) on shared storage, written
        # by the bake Job (bake-job.yaml) and read by every replica.
        - name: scenes
          persistentVolumeClaim:
            claimName: relight-scenes
            readOnly: true
        - name: api-keys
          secret:
            secretName: relight-api-keys
        - name: cache
          emptyDir: {}
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: relight-scenes
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 100Gi
