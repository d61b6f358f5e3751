# Case service image. Build context: the repository root (docker compose does this).
FROM python:3.11.11-slim-bookworm AS build
WORKDIR /src
COPY constraints.txt ./
COPY proto/ proto/
COPY case-service/ case-service/
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --no-cache-dir -c constraints.txt setuptools==84.2.1 \
 && /opt/venv/bin/pip install --no-cache-dir -c constraints.txt --no-build-isolation ./proto ./case-service

FROM python:3.11.11-slim-bookworm
RUN useradd --system --uid 10001 --home /nonexistent stereotax \
 && mkdir -p /data && chown stereotax /data
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH STEREOTAX_DATA_DIR=/data
USER stereotax
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz').status != 200)"
CMD ["uvicorn", "case_service.app:app", "--host", "127.0.0.1", "--port", "8000"]
