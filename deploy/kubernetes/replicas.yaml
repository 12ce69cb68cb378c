# The policy server replicas: any of them can carry any session on (its memory is in Redis).
# The headless Service publishes every pod, ready or not, to HAProxy, whose own /readyz checks
# decide where calls go (kubernetes/proxy.yaml).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: taskanchor
spec:
  replicas: 3
  selector:
    matchLabels:
      app: taskanchor
  template:
    metadata:
      labels:
        app: taskanchor
    spec:
      terminationGracePeriodSeconds: 15
      containers:
        - name: taskanchor
          image: taskanchor:latest
          args: ["taskanchor", "serve"]
          env:
            - name: TASKANCHOR_SESSION_STORE
              value: redis://taskanchor-redis:6379/0
            - name: TASKANCHOR_HTTP_PORT
              value: "8000"
            - name: TASKANCHOR_GRPC_PORT
              value: "50051"
          ports:
            - name: http
              containerPort: 8000
            - name: grpc
              containerPort: 50051
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 60
            periodSeconds: 10
            failureThreshold: 3
---
apiVersion: v1
kind: Service
metadata:
  name: taskanchor-replicas
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app: taskanchor
  ports:
    - name: http
      port: 8000
      targetPort: http
