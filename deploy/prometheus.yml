# Prometheus for the compose stack (docker-compose.yml); every target is a compose service name.
global:
  scrape_interval: 5s
  scrape_timeout: 4s
  evaluation_interval: 15s

scrape_configs:
  # The run's one endpoint, served by the driver (python -m a2cper_dist.launch
  # --metrics-host 0.0.0.0 --metrics-port 9095): training, replay, learner and worker metrics.
  - job_name: a2cper
    metrics_path: /metrics
    static_configs:
      - targets: ["trainer:9095"]

  # Ray's own metrics (ray start --metrics-export-port=8080): the head node ... With token auth on,
  # Ray answers these only with the cluster's token (HTTP 401 otherwise); the compose entrypoint
  # writes $RAY_AUTH_TOKEN to this file.
  - job_name: ray-head
    authorization:
      type: Bearer
      credentials_file: /tmp/ray-auth-token
    static_configs:
      - targets: ["ray-head:8080"]

  # ... and every ray-worker container: Docker's embedded DNS answers the service name with one
  # A record per replica, so `docker compose up --scale ray-worker=N` needs no change here.
  # (The tasks.<service> name is Docker Swarm's; plain compose answers the service name.)
  - job_name: ray-worker
    authorization:
      type: Bearer
      credentials_file: /tmp/ray-auth-token
    dns_sd_configs:
      - names: ["ray-worker"]
        type: A
        port: 8080
        refresh_interval: 15s
