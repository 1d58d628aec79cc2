# ecoheat server image. Build from the repository root:
#   docker build -f docker/Dockerfile -t ecoheat:latest .
# Run (the token guards everything that changes the session or the car):
#   docker run --rm -p 127.0.0.1:8000:8000 -e ECOHEAT_TOKEN=... ecoheat:latest
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /src
# Only what the wheel needs (see docker/Dockerfile.dockerignore); tests, docs and runs stay out.
COPY pyproject.toml README.md ./
COPY ecoheat_core ./ecoheat_core
COPY server ./server
COPY web ./web
RUN pip install . && rm -rf /src

# Unprivileged user; drive logs, tick logs and .rrd files go to the /data volume.
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin ecoheat \
    && mkdir -p /data && chown ecoheat:ecoheat /data
USER ecoheat
WORKDIR /data
VOLUME ["/data"]

EXPOSE 8000
# slim has no curl: probe with the standard library. Healthy = HTTP 200 from /api/health.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"]

# Inside the container the server must listen on all interfaces; the host side of the port
# mapping decides who can reach it (compose.yaml publishes on 127.0.0.1 only).
ENTRYPOINT ["ecoheat", "serve", "--host", "0.0.0.0"]
