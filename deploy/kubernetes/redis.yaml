# Redis for the sessions: one primary with its append-only file on a persistent volume.
apiVersion: v1
kind: Service
metadata:
  name: taskanchor-redis
spec:
  selector:
    app: taskanchor-redis
  ports:
    - name: redis
      port: 6379
      targetPort: 6379
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: taskanchor-redis
spec:
  serviceName: taskanchor-redis
  replicas: 1
  selector:
    matchLabels:
      app: taskanchor-redis
  template:
    metadata:
      labels:
        app: taskanchor-redis
    spec:
      containers:
        - name: redis
          image: redis:7
          args: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
          ports:
            - containerPort: 6379
          readinessProbe:
            exec:
              command: ["redis-cli", "ping"]
            periodSeconds: 2
          volumeMounts:
            - name: data
              mountPath: /data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi
