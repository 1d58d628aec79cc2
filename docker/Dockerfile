# ecoheat server image (docs/docker.md). Build from the repository root:
#   docker build -f docker/Dockerfile -t ecoheat .
# Run (host side on loopback only; the token guards everything that changes the session or the car):
#   docker run --rm -p 127.0.0.1:8000:8000 -e ECOHEAT_TOKEN="$(openssl rand -hex 24)" ecoheat
# Where no registry is reachable, pass a local stand-in base (make docker-smoke does):
#   docker build --build-arg BASE=python:3.11-slim -f docker/Dockerfile -t ecoheat .

# The base, pinned by digest (python:3.11-slim, linux/amd64 + arm64 manifest list).
ARG BASE=python:3.11-slim@sha256:a630a63cdb314e2d138a2fca3e375e319e8568346ffafac5b980f888630ac4f1
# Only what the wheel needs (tests, docs and runs stay out), gathered where copies are cheap.
FROM ${BASE} AS src
COPY ecoheat_core /src/ecoheat_core
COPY server /src/server
COPY web /src/web

FROM ${BASE}

# System libraries that the SUMO wheels load from the system rather than bundling (ldd of
# sumo/bin/netconvert, sumo/bin/sumo and libsumo/_libsumo.so; tests/test_docker_libs.py checks
# this list against ldd): libatomic (netconvert, sumo), the X11/GL client libraries (libsumo is
# linked against the GUI toolkit even though nothing draws), and the C/C++ runtime they need.
# The unprivileged user is made in the same layer.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libatomic1 \
      libgl1 \
      libglx0 \
      libglvnd0 \
      libx11-6 \
      libxext6 \
      libxrender1 \
      libxcb1 \
      libxau6 \
      libxdmcp6 \
      libbsd0 \
      libmd0 \
      libstdc++6 \
      libgcc-s1 \
      zlib1g \
      libexpat1 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --uid 10001 --user-group --create-home --shell /usr/sbin/nologin ecoheat \
 && mkdir -p /data \
 && chown 10001:10001 /data

# Runtime settings and metadata come before the installs: on the local engine's vfs storage every
# step after the big dependency layer copies the whole filesystem again.
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/opt/ecoheat/numba-cache \
    PATH=/opt/ecoheat/bin:$PATH \
    ECOHEAT_HOST=0.0.0.0 \
    ECOHEAT_PORT=8000
# ECOHEAT_HOST=0.0.0.0: inside the container the server listens on all interfaces, or the port
# mapping could not reach it; the host side of the mapping decides who can (-p 127.0.0.1:8000:8000,
# compose.yaml). --host/--port after the image name override it (options beat ECOHEAT_* variables;
# the HEALTHCHECK follows ECOHEAT_PORT, so change the port with -e ECOHEAT_PORT=...).

# Tick logs, CAN logs and .rrd recordings go to /data (the working directory).
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000
# slim has no curl: probe with the standard library. Healthy = HTTP 200 from /api/health.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:%s/api/health' % os.environ.get('ECOHEAT_PORT', '8000'), timeout=4).status == 200 else 1)"]
ENTRYPOINT ["ecoheat", "serve"]

# Dependencies first (their layer survives source changes), at the versions of the tested
# environment: docker/constraints.txt is written by scripts/make_constraints.py (`make
# constraints`) from pip freeze of the venv the suite passed in.
COPY pyproject.toml README.md docker/constraints.txt /src/
RUN cd /src \
 && python -m venv /opt/ecoheat \
 && python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > requirements.txt \
 && pip install -c constraints.txt -r requirements.txt

# The project itself: only what the wheel needs, gathered in the "src" stage (one copy step here).
COPY --from=src /src/ /src/
# The comfort index (pythermalcomfort, numba) compiled once here into NUMBA_CACHE_DIR, owned by the
# server's user (numba uses a cache folder only if it can write to it): without it every start
# compiles for ~20 s before the loop's first run (the venv is not writable by that user).
RUN cd /src \
 && pip install --no-deps -c constraints.txt . \
 && pip check \
 && cd / && rm -rf /src \
 && python -c "from ecoheat_core.heating.comfort import ComfortMeter; ComfortMeter(background=False)" \
 && chown -R 10001:10001 "$NUMBA_CACHE_DIR"

# Numeric user (uid/gid 10001, "ecoheat"): runtimes that enforce non-root can verify it.
USER 10001:10001
