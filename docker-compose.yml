# Stereotax on one Linux GPU server. Copy .env.example to .env, fill in the secrets, then:
#   docker compose up -d          (COMPOSE_PROFILES in .env picks gpu or cpu, plus turn if needed)
# deploy/README.md explains installation, tokens, imports, upgrades, backups and scaling.
#
# Networking: every service uses the host's network and binds to 127.0.0.1, except the TLS proxy (80, 443)
# and the optional TURN relay. WebRTC media goes straight between the browser and the render service over UDP
# on the host's own addresses: on a Docker bridge its ICE candidates would name the bridge's private address,
# which no phone can reach (the classic failure), and aiortc cannot be limited to a port range to publish.

x-stereotax-env: &stereotax-env
  STEREOTAX_REDIS_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD in .env (openssl rand -hex 24)}@127.0.0.1:6379/0
  STEREOTAX_ADMIN_TOKEN: ${STEREOTAX_ADMIN_TOKEN:?set STEREOTAX_ADMIN_TOKEN in .env (openssl rand -hex 32)}
  STEREOTAX_KEY_PREFIX: stereotax
  STEREOTAX_MAX_REQUEST_BYTES: ${STEREOTAX_MAX_REQUEST_BYTES:-1048576}
  STEREOTAX_HEADER_TIMEOUT_S: ${STEREOTAX_HEADER_TIMEOUT_S:-10}
  STEREOTAX_BODY_IDLE_S: ${STEREOTAX_BODY_IDLE_S:-10}
  STEREOTAX_MIN_BODY_RATE: ${STEREOTAX_MIN_BODY_RATE:-1024}

x-render-env: &render-env
  <<: *stereotax-env
  STEREOTAX_CASE_SERVICE_URL: http://127.0.0.1:8000
  STEREOTAX_WORKERS: ${STEREOTAX_WORKERS:-2}
  STEREOTAX_ICE_SERVERS: ${STEREOTAX_ICE_SERVERS:-[]}
  STEREOTAX_VIDEO_CODEC: ${STEREOTAX_VIDEO_CODEC:-h264}
  STEREOTAX_BITRATE_KBPS: ${STEREOTAX_BITRATE_KBPS:-6000}
  STEREOTAX_MAX_SESSIONS_PER_TOKEN: ${STEREOTAX_MAX_SESSIONS_PER_TOKEN:-8}

x-render: &render
  image: stereotax/render-service:${STEREOTAX_VERSION:-0.1.0}
  build:
    context: .
    dockerfile: deploy/render-service.Dockerfile
  network_mode: host
  restart: unless-stopped
  command: ["uvicorn", "render_service.app:app", "--host", "127.0.0.1", "--port", "8100", "--proxy-headers",
             "--http", "stereotax_proto.server:Protocol", "--timeout-keep-alive", "5"]
  # Frames travel from the render workers through /dev/shm: two 11 MB buffers per 2560×1440 session, more than Docker's 64 MB.
  shm_size: 1gb
  healthcheck:
    test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8100/readyz').status != 200)"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 60s
  depends_on:
    redis:
      condition: service_healthy
    case-service:
      condition: service_healthy

services:
  redis:
    image: redis:7.4.2-bookworm
    network_mode: host
    restart: unless-stopped
    # Persistence on: the append-only file (fsync every second) plus snapshots; the catalogue and tokens live here.
    command: ["redis-server", "--bind", "127.0.0.1", "--port", "6379", "--appendonly", "yes", "--appendfsync", "everysec",
              "--save", "900 1 300 100", "--requirepass", "${REDIS_PASSWORD:?set REDIS_PASSWORD in .env (openssl rand -hex 24)}"]
    environment:
      REDISCLI_AUTH: ${REDIS_PASSWORD:?set REDIS_PASSWORD in .env (openssl rand -hex 24)}
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "redis-cli -h 127.0.0.1 ping | grep -q PONG"]
      interval: 10s
      timeout: 3s
      retries: 5

  case-service:
    image: stereotax/case-service:${STEREOTAX_VERSION:-0.1.0}
    build:
      context: .
      dockerfile: deploy/case-service.Dockerfile
    network_mode: host
    restart: unless-stopped
    command: ["uvicorn", "case_service.app:app", "--host", "127.0.0.1", "--port", "8000", "--proxy-headers",
               "--http", "stereotax_proto.server:Protocol", "--timeout-keep-alive", "5"]
    environment:
      <<: *stereotax-env
      STEREOTAX_DATA_DIR: /data
      STEREOTAX_IMPORT_CONCURRENCY: ${STEREOTAX_IMPORT_CONCURRENCY:-2}
      STEREOTAX_CASE_QUOTA_BYTES: ${STEREOTAX_CASE_QUOTA_BYTES:-68719476736}
      STEREOTAX_TOKEN_QUOTA_BYTES: ${STEREOTAX_TOKEN_QUOTA_BYTES:-1099511627776}
      STEREOTAX_MAX_DICOM_FILES: ${STEREOTAX_MAX_DICOM_FILES:-10000}
      STEREOTAX_MAX_UNZIPPED_BYTES: ${STEREOTAX_MAX_UNZIPPED_BYTES:-4294967296}
      STEREOTAX_DICOMWEB_URL: ${STEREOTAX_DICOMWEB_URL:-}
      STEREOTAX_DICOMWEB_USERNAME: ${STEREOTAX_DICOMWEB_USERNAME:-}
      STEREOTAX_DICOMWEB_PASSWORD: ${STEREOTAX_DICOMWEB_PASSWORD:-}
      STEREOTAX_UID_SALT: ${STEREOTAX_UID_SALT:-}
    volumes:
      - case-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz').status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s
    depends_on:
      redis:
        condition: service_healthy

  # The render service on the NVIDIA GPU: EGL for rendering ("graphics") and NVENC ("video") need the
  # NVIDIA container toolkit to mount more than CUDA; the image carries the glvnd EGL vendor file.
  render-service:
    <<: *render
    profiles: ["gpu"]
    environment:
      <<: *render-env
      NVIDIA_VISIBLE_DEVICES: ${NVIDIA_VISIBLE_DEVICES:-all}
      NVIDIA_DRIVER_CAPABILITIES: compute,utility,graphics,video
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu, compute, utility, graphics, video]

  # The same service without a GPU: Mesa llvmpipe renders on the CPU (small sessions only; see the README's figures).
  render-service-cpu:
    <<: *render
    profiles: ["cpu"]
    environment:
      <<: *render-env
      STEREOTAX_HARDWARE_ENCODER: "false"

  proxy:
    image: caddy:2.9.1
    network_mode: host
    restart: unless-stopped
    environment:
      STEREOTAX_SITE: ${STEREOTAX_SITE:?set STEREOTAX_SITE in .env (the name or IP address phones and workstations use)}
      STEREOTAX_TLS: ${STEREOTAX_TLS:-internal}
      STEREOTAX_RENDER_UPSTREAMS: ${STEREOTAX_RENDER_UPSTREAMS:-127.0.0.1:8100}
    volumes:
      - ./deploy/Caddyfile:/etc/caddy/Caddyfile:ro
      - caddy-data:/data
      - caddy-config:/config
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:2019/config/"]
      interval: 10s
      timeout: 3s
      retries: 3

  prometheus:
    image: prom/prometheus:v3.1.0
    network_mode: host
    restart: unless-stopped
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus",
              "--storage.tsdb.retention.time=30d", "--web.listen-address=127.0.0.1:9090"]
    volumes:
      - ./deploy/prometheus:/etc/prometheus:ro
      - prometheus-data:/prometheus
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/healthy"]
      interval: 10s
      timeout: 3s
      retries: 3

  grafana:
    image: grafana/grafana:11.4.0
    network_mode: host
    restart: unless-stopped
    environment:
      GF_SERVER_HTTP_ADDR: 127.0.0.1
      GF_SERVER_HTTP_PORT: "3000"
      GF_SERVER_ROOT_URL: https://${STEREOTAX_SITE:?set STEREOTAX_SITE in .env (the name or IP address phones and workstations use)}/grafana/
      GF_SERVER_SERVE_FROM_SUB_PATH: "true"
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD in .env}
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_ANALYTICS_REPORTING_ENABLED: "false"
      GF_ANALYTICS_CHECK_FOR_UPDATES: "false"
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 10s
      timeout: 3s
      retries: 3
    depends_on:
      - prometheus

  # GPU memory and utilisation for the dashboard.
  gpu-metrics:
    image: nvcr.io/nvidia/k8s/dcgm-exporter:3.3.9-3.6.1-ubuntu22.04
    profiles: ["gpu"]
    network_mode: host
    restart: unless-stopped
    command: ["--address", "127.0.0.1:9400"]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]

  # A TURN relay for networks where browsers cannot reach the server's UDP directly (COMPOSE_PROFILES=gpu,turn).
  # Then set STEREOTAX_ICE_SERVERS to point at it (see .env.example).
  turn:
    image: coturn/coturn:4.6.3
    profiles: ["turn"]
    network_mode: host
    restart: unless-stopped
    environment:
      TURN_PASSWORD: ${TURN_PASSWORD:-}
      STEREOTAX_PUBLIC_IP: ${STEREOTAX_PUBLIC_IP:-}
    entrypoint: ["sh", "-c"]
    command:
      - >-
        test -n "$$TURN_PASSWORD" || { echo 'set TURN_PASSWORD in .env to use the turn profile' >&2; exit 1; };
        test -n "$$STEREOTAX_PUBLIC_IP" || { echo 'set STEREOTAX_PUBLIC_IP in .env (the address browsers reach)' >&2; exit 1; };
        exec turnserver -n --listening-port=3478 --min-port=49160 --max-port=49200 --realm=stereotax
        --fingerprint --lt-cred-mech --user="stereotax:$$TURN_PASSWORD" --external-ip="$$STEREOTAX_PUBLIC_IP"
        --no-cli --no-multicast-peers --denied-peer-ip=0.0.0.0-0.255.255.255 --log-file=stdout

volumes:
  redis-data:
  case-data:
  caddy-data:
  caddy-config:
  prometheus-data:
  grafana-data:
