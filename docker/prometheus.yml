# Prometheus for docker/compose.yaml (profile "monitoring"): scrape every replica directly.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: cloudvision
    metrics_path: /metrics
    static_configs:
      - targets: ["server-1:8000", "server-2:8000"]
        labels:
          service: cloudvision
