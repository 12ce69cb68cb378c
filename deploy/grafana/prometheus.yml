# Prometheus scrape config for `taskanchor serve`: the metrics are on each server's HTTP port at
# /metrics (no API key needed there, even with --api-key on: keep that port on a private network).
# Run: prometheus --config.file=deploy/grafana/prometheus.yml; then import taskanchor.json.
global:
  scrape_interval: 5s      # the dashboard's rate() windows need at least 4 samples in them
  evaluation_interval: 15s

scrape_configs:
  - job_name: taskanchor
    metrics_path: /metrics
    scheme: http
    static_configs:
      - targets:
          - 127.0.0.1:8000   # HOST:HTTP_PORT of each server; the dashboard's "server" picks one
