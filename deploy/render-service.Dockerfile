# Render service image. Build context: the repository root (docker compose does this).
# One image for both profiles: the NVIDIA driver's EGL (mounted by the NVIDIA container toolkit, found through the
# glvnd vendor file written here) when a GPU is given, Mesa llvmpipe otherwise.
FROM python:3.11.11-slim-bookworm AS build
WORKDIR /src
COPY constraints.txt ./
COPY proto/ proto/
COPY render-service/ render-service/
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --no-cache-dir -c constraints.txt setuptools==84.2.1 \
 && /opt/venv/bin/pip install --no-cache-dir -c constraints.txt --no-build-isolation ./proto ./render-service

FROM python:3.11.11-slim-bookworm
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libgl1 libgl1-mesa-dri libglvnd0 \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /usr/share/glvnd/egl_vendor.d \
 && printf '{"file_format_version": "1.0.0", "ICD": {"library_path": "libEGL_nvidia.so.0"}}\n' \
      > /usr/share/glvnd/egl_vendor.d/10_nvidia.json \
 && useradd --system --uid 10001 --home /nonexistent stereotax
COPY --from=build /opt/venv /opt/venv
COPY clients/ /app/clients/
ENV PATH=/opt/venv/bin:$PATH STEREOTAX_CLIENTS_DIR=/app/clients \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics,video
USER stereotax
EXPOSE 8100
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8100/readyz').status != 200)"
CMD ["uvicorn", "render_service.app:app", "--host", "127.0.0.1", "--port", "8100"]
