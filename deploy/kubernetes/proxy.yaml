# HAProxy in front of the replicas: the ConfigMap is deploy/haproxy/haproxy.cfg as it is (a test
# checks), the replicas found by DNS through the headless Service of kubernetes/replicas.yaml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: taskanchor-proxy
data:
  haproxy.cfg: |
    # HAProxy in front of TaskAnchor replicas that share sessions in Redis (docs/scaling.md).
    #
    # A session's calls hash to one replica (consistent hashing on the session id: the path of
    # /v1/sessions/{id}/..., else the X-TaskAnchor-Session header), so its memory stays in that
    # replica's cache; when the replica dies, or /readyz fails, only its sessions move, and the
    # replica they move to reads them from Redis. An act step is idempotent, so a call the dead
    # replica never answered is retried on the next one; creating a session is not, and is not retried.
    #
    # Environment: TASKANCHOR_PROXY_BIND (e.g. :8080), and either TASKANCHOR_REPLICAS_DNS (a name
    # whose A records are the replicas, e.g. Kubernetes' headless Service, plus :PORT) or
    # TASKANCHOR_REPLICA_1..3 (HOST:PORT of each, as compose and the tests run them).

    global
        # A whole act body (two 96x96 images, about 60 KB of msgpack) fits one buffer, as retries need.
        tune.bufsize 262144
        log stdout format raw local0

    resolvers dns
        parse-resolv-conf
        hold valid 5s

    defaults
        mode http
        log global
        # One line a request: the replica that answered, its status, retries, the request line.
        log-format "%s %ST %rc %{+Q}r"
        timeout connect 1s
        timeout client 60s
        timeout server 60s
        timeout http-request 10s
        retry-on conn-failure empty-response response-timeout
        retries 2
        option redispatch 1
        default-server check inter 1s fall 2 rise 1 init-addr last,libc,none resolvers dns

    frontend taskanchor
        bind "${TASKANCHOR_PROXY_BIND}"
        http-request set-var(txn.session) path,field(4,/) if { path_beg /v1/sessions/ }
        http-request set-var(txn.session) req.hdr(x-taskanchor-session) if !{ var(txn.session) -m found }
        http-request disable-l7-retry if { method POST } { path /v1/sessions }
        http-error status 503 content-type application/json string "{\"error\":{\"code\":\"not_ready\",\"message\":\"no replica behind the proxy is ready (model loading, or the session store unreachable); retry once GET /readyz answers 200\"}}"
        default_backend replicas

    backend replicas
        balance hash var(txn.session)
        hash-type consistent
        option httpchk GET /readyz
        http-check expect status 200
    .if defined(TASKANCHOR_REPLICAS_DNS)
        server-template replica 16 "${TASKANCHOR_REPLICAS_DNS}"
    .else
        server replica1 "${TASKANCHOR_REPLICA_1}"
        server replica2 "${TASKANCHOR_REPLICA_2}"
        server replica3 "${TASKANCHOR_REPLICA_3}"
    .endif
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: taskanchor-proxy
spec:
  replicas: 2
  selector:
    matchLabels:
      app: taskanchor-proxy
  template:
    metadata:
      labels:
        app: taskanchor-proxy
    spec:
      containers:
        - name: haproxy
          image: haproxy:2.6
          env:
            - name: TASKANCHOR_PROXY_BIND
              value: ":8080"
            - name: TASKANCHOR_REPLICAS_DNS
              value: taskanchor-replicas.default.svc.cluster.local:8000
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            tcpSocket:
              port: http
            periodSeconds: 2
          livenessProbe:
            tcpSocket:
              port: http
            periodSeconds: 10
          volumeMounts:
            - name: config
              mountPath: /usr/local/etc/haproxy
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: taskanchor-proxy
---
apiVersion: v1
kind: Service
metadata:
  name: taskanchor
spec:
  selector:
    app: taskanchor-proxy
  ports:
    - name: http
      port: 80
      targetPort: http
