# A2CPER on a small Ray cluster in containers, with Prometheus and Grafana.
#
#   echo "RAY_AUTH_TOKEN=$(python3 -c 'import secrets; print(secrets.token_hex(32))')" > .env
#   docker compose up -d --build --scale ray-worker=2
#
# Without a registry (no image can be pulled): deploy/offline/prepare.sh, then
#   docker compose -f docker-compose.yml -f docker-compose.offline.yml up -d --build --scale ray-worker=2
#
# See deploy/README.md. Every published port is bound to 127.0.0.1 on the host; the Ray ports
# (GCS 6379, raylets, object managers, metrics 8080) are reachable only on the compose network.

x-a2cper-image: &a2cper-image
  image: ${A2CPER_IMAGE:-a2cper-dist:latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile

# Ray token authentication (Ray >= 2.52): RAY_AUTH_MODE=token turns it on and RAY_AUTH_TOKEN is
# the shared secret, highest in Ray's token precedence (then RAY_AUTH_TOKEN_PATH, then
# ~/.ray/auth_token). Every Ray process (head, workers, the trainer's node and its driver) must
# see the same pair. Ray 2.60 turns token auth on by itself only for a local ray.init() cluster,
# and for `ray start` only when it finds a token, so the mode is set here explicitly.
x-ray-auth: &ray-auth
  RAY_AUTH_MODE: token
  RAY_AUTH_TOKEN: "${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN in .env or the environment, see deploy/README.md}"
  RAY_USAGE_STATS_ENABLED: "0"

services:
  ray-head:
    <<: *a2cper-image
    hostname: ray-head
    command:
      - ray
      - start
      - --head
      - --block
      - --port=6379
      # The head holds the learner and the replay (2 CPUs, and the a2cper_head resource they ask
      # for, see the trainer's --set flags), so losing a ray-worker loses env workers only.
      - --num-cpus=${RAY_HEAD_CPUS:-2}
      - '--resources={"a2cper_head": 2}'
      - --include-dashboard=false
      - --metrics-export-port=8080
      - --disable-usage-stats
    environment:
      <<: *ray-auth
    shm_size: 2gb  # Ray's object store lives in /dev/shm; Docker's default 64 MB is too small
    init: true
    restart: unless-stopped
    # The run directories, shared with the trainer and the ray-workers: a trial of `python -m
    # a2cper_dist.tune --address` runs on whichever node has room, and writes its runs and Ray Tune's
    # files there. On one host the named volume is that shared storage; across hosts, mount one
    # shared filesystem (NFS, for example) on /app/runs of every node, as Ray Tune needs.
    volumes:
      - runs:/app/runs
    healthcheck:
      test: ["CMD", "ray", "status"]
      interval: 10s
      timeout: 20s
      retries: 12
      start_period: 30s
    # No ports published: nothing outside the compose network talks to Ray.

  ray-worker:  # docker compose up --scale ray-worker=N
    <<: *a2cper-image
    command:
      - ray
      - start
      - --address=ray-head:6379
      - --block
      - --num-cpus=${RAY_WORKER_CPUS:-2}
      - --metrics-export-port=8080
      - --disable-usage-stats
    environment:
      <<: *ray-auth
    shm_size: 2gb
    init: true
    restart: unless-stopped
    volumes:
      - runs:/app/runs  # shared with the head and the trainer (see ray-head)
    depends_on:
      ray-head:
        condition: service_healthy

  trainer:
    <<: *a2cper-image
    # deploy/trainer-entrypoint.sh joins the cluster as a zero-CPU node (a Ray driver needs a
    # raylet on its own machine; no actor is placed on it), runs the launcher given in `command`
    # (SIGTERM from `docker compose stop`, forwarded by init, reaches it and ends the run cleanly),
    # and leaves the cluster with `ray stop` when it ends. Add launcher flags in `command`, or in
    # A2CPER_EXTRA_ARGS (split at spaces, e.g. "--no-early-stop --set worker.unhealthy_after_s=10").
    entrypoint: ["sh", "/app/deploy/trainer-entrypoint.sh"]
    command:
      - python
      - -m
      - a2cper_dist.launch
      - --address
      - ray-head:6379
      - --env
      - ${A2CPER_ENV:-CartPole-v1}
      - --workers
      - ${A2CPER_WORKERS:-4}
      # Bind all interfaces inside the container so Prometheus reaches it on the compose
      # network; the host side is published on 127.0.0.1 only (ports, below).
      - --metrics-host
      - 0.0.0.0
      - --metrics-port
      - "9095"
      # A re-used name appends to that run's progress.csv: give each run its own name.
      - --run-dir
      - /app/runs/${A2CPER_RUN_NAME:-compose}
      # The learner and the replay on the head (its a2cper_head resource), one CPU each, which
      # fills the head's 2: the env workers go to the ray-worker nodes.
      - --set
      - 'resources.learner_resources={"a2cper_head": 1}'
      - --set
      - 'resources.replay_resources={"a2cper_head": 1}'
      - --set
      - resources.replay_cpus=1
    environment:
      <<: *ray-auth
      A2CPER_EXTRA_ARGS: ${A2CPER_EXTRA_ARGS:-}
    shm_size: 1gb  # the trainer's node has an object store too
    init: true
    restart: "no"  # a finished run stays finished
    # SIGTERM (docker compose stop) ends the run with a final checkpoint: give it time to write
    # one before Docker's SIGKILL (its default is 10 s).
    stop_grace_period: 60s
    depends_on:
      ray-head:
        condition: service_healthy
    ports:
      - "127.0.0.1:${A2CPER_METRICS_HOST_PORT:-9095}:9095"
    volumes:
      - runs:/app/runs
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9095/metrics', timeout=5).read()"
      interval: 15s
      timeout: 10s
      retries: 5
      start_period: 120s

  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v3.5.0}
    # Ray's metrics endpoints ask for the token too (401 without it): the entrypoint writes it to a
    # file only this user can read, which deploy/prometheus.yml sends as a Bearer token.
    entrypoint:
      - /bin/sh
      - -c
      - 'umask 077 && printf "%s" "$$RAY_AUTH_TOKEN" > /tmp/ray-auth-token && exec prometheus "$$@"'
      - prometheus
    environment:
      RAY_AUTH_TOKEN: "${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN in .env or the environment, see deploy/README.md}"
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=${PROMETHEUS_RETENTION:-15d}
      - --web.listen-address=0.0.0.0:9090
    volumes:
      - ./deploy/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:${PROMETHEUS_HOST_PORT:-9090}:9090"
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/healthy"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 10s

  grafana:
    image: ${GRAFANA_IMAGE:-grafana/grafana:11.6.0}
    # No admin/admin: the admin gets GRAFANA_ADMIN_PASSWORD or, where it is unset, a random password
    # generated here (set one later with `grafana cli admin reset-admin-password`); everyone else
    # views the dashboards anonymously, read-only (the Viewer role). See deploy/README.md.
    entrypoint:
      - /bin/sh
      - -c
      - >-
        if [ -z "$$GF_SECURITY_ADMIN_PASSWORD" ]; then
        GF_SECURITY_ADMIN_PASSWORD="$$(head -c 24 /dev/urandom | base64 | tr -d '/+=\n')";
        export GF_SECURITY_ADMIN_PASSWORD; fi; exec /run.sh "$$@"
      - grafana
    environment:
      GF_SECURITY_ADMIN_USER: ${GRAFANA_ADMIN_USER:-admin}
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_ANALYTICS_REPORTING_ENABLED: "false"
      GF_ANALYTICS_CHECK_FOR_UPDATES: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/a2cper.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/etc/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:${GRAFANA_HOST_PORT:-3000}:3000"
    depends_on:
      prometheus:
        condition: service_healthy
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 20s

volumes:
  runs:
  prometheus-data:
  grafana-data:
