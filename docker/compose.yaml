# ecoheat server. From the repository root:
#   ECOHEAT_TOKEN=$(openssl rand -hex 24) docker compose -f docker/compose.yaml up -d --build
# The base is pinned by digest in docker/Dockerfile (ARG BASE); another base (a mirror, a local
# stand-in): docker compose -f docker/compose.yaml build --build-arg BASE=<image>
name: ecoheat

services:
  server:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: ecoheat:latest
    environment:
      # Bearer token for everything that changes the session or the car; refuse to start without.
      ECOHEAT_TOKEN: ${ECOHEAT_TOKEN:?set ECOHEAT_TOKEN to a secret bearer token}
      HOME: /tmp  # the root filesystem is read-only; caches go to the tmpfs
    ports:
      # Host loopback only by default. To let tablets on the LAN reach it, use "8000:8000"
      # (tablets are read-only; control still needs the token).
      - "127.0.0.1:8000:8000"
    volumes:
      - ecoheat-data:/data
      # numba's cache of the comfort index, compiled into the image: a named volume starts as a
      # copy of the image's folder and stays writable under read_only (numba needs that)
      - ecoheat-numba:/opt/ecoheat/numba-cache
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: [ALL]
    security_opt:
      - no-new-privileges:true
    restart: unless-stopped
    # On the car, SocketCAN interfaces (can0) live in the host's network namespace:
    # network_mode: host   # (then drop "ports:" and set ECOHEAT_HOST to the address to bind,
    #                      #  the image's default being 0.0.0.0; see docs/docker.md)

volumes:
  ecoheat-data:
  ecoheat-numba:
