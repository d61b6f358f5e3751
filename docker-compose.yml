# First cut: Redis and the case service. The render service, TLS proxy, Prometheus, Grafana and
# TURN join in issue 7, which also validates this file in CI (no Docker engine runs here yet).
services:
  redis:
    image: redis:7.0.15-bookworm
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 10s
      timeout: 3s
      retries: 5

  case-service:
    build:
      context: .
      dockerfile: deploy/case-service.Dockerfile
    environment:
      STEREOTAX_REDIS_URL: redis://redis:6379/0
      STEREOTAX_DATA_DIR: /data
      STEREOTAX_ADMIN_TOKEN: ${STEREOTAX_ADMIN_TOKEN:?set STEREOTAX_ADMIN_TOKEN (at least 16 characters) in .env}
    volumes:
      - case-data:/data
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      redis:
        condition: service_healthy

volumes:
  redis-data:
  case-data:
