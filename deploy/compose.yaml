# Three TaskAnchor replicas sharing sessions in Redis, behind HAProxy (docs/scaling.md).
#
#   docker build -t taskanchor .          # from the repository root
#   docker compose -f deploy/compose.yaml up
#   taskanchor-sim eval --server http://127.0.0.1:8080 --task all --episodes 2 --workers 4 --out out
#
# Kill a replica (`docker compose -f deploy/compose.yaml kill replica-2`): its episodes go on on
# the others. More replicas: copy a replica-N service and add its server line to haproxy.cfg.

x-replica: &replica
  image: taskanchor:latest
  command: ["taskanchor", "serve"]
  environment:
    TASKANCHOR_SESSION_STORE: redis://redis:6379/0
    TASKANCHOR_HTTP_PORT: "8000"
  depends_on:
    redis:
      condition: service_healthy
  restart: unless-stopped
  healthcheck:
    test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"]
    interval: 5s
    timeout: 5s
    start_period: 60s
    retries: 3

services:
  redis:
    image: redis:7
    # Append-only file, fsync every second: a restarted Redis still holds the open sessions.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 2s
      retries: 10

  replica-1: *replica
  replica-2: *replica
  replica-3: *replica

  proxy:
    image: haproxy:2.6
    volumes:
      - ./haproxy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    environment:
      TASKANCHOR_PROXY_BIND: ":8080"
      TASKANCHOR_REPLICA_1: replica-1:8000
      TASKANCHOR_REPLICA_2: replica-2:8000
      TASKANCHOR_REPLICA_3: replica-3:8000
    ports:
      - "8080:8080"
    depends_on:
      replica-1:
        condition: service_started
      replica-2:
        condition: service_started
      replica-3:
        condition: service_started

volumes:
  redis-data:
