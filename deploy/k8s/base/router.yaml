# The router: nginx sending each scene's requests and sessions to the replica holding it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: relight-router
  labels:
    app.kubernetes.io/name: relight-router
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: relight-router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: relight-router
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 101
        runAsGroup: 101
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: nginx
          image: nginxinc/nginx-unprivileged:1.27-alpine
          args: ["nginx", "-c", "/etc/nginx/relight/nginx.conf", "-g", "daemon off;"]
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /router/healthz
              port: http
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /router/healthz
              port: http
            periodSeconds: 10
          # Let open sessions drain after the endpoint is removed before nginx quits.
          lifecycle:
            preStop:
              exec:
                command: ["sh", "-c", "sleep 5 && nginx -c /etc/nginx/relight/nginx.conf -s quit"]
          resources:
            requests:
              cpu: 250m
              memory: 128Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/nginx/relight
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: relight-router
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: relight-router
  labels:
    app.kubernetes.io/name: relight-router
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: relight-router
  ports:
    - name: http
      port: 80
      targetPort: http
