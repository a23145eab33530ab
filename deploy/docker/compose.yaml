# One coordinator and a scalable worker service on a private network (docs/deploy.md):
#
#   docker-compose -f deploy/docker/compose.yaml up -d --scale worker=3
#
# The coordinator keeps its database and the workers' bearer token on the `state`
# volume; the workers read the token from the same volume, mounted read-only. Studies are
# submitted from the host through the published port (loopback only), with the token
# copied out of the volume: see docs/deploy.md. Settings from the environment:
# BRACHYFIT_IMAGE (brachyfit:latest), BRACHYFIT_PORT (7070), BRACHYFIT_LEASE_TIMEOUT_MS
# (30000: a worker silent this long loses its leases), BRACHYFIT_THREADS (1).
version: "2.4"

services:
  coordinator:
    image: ${BRACHYFIT_IMAGE:-brachyfit:latest}
    build:
      context: ../..
      dockerfile: deploy/docker/Dockerfile
    command: ["brachyfit", "serve", "--listen", "0.0.0.0:7070",
              "--db", "/var/lib/brachyfit/brachyfit.db", "--token-file", "/var/lib/brachyfit/token",
              "--lease-timeout-ms", "${BRACHYFIT_LEASE_TIMEOUT_MS:-30000}"]
    volumes:
      - state:/var/lib/brachyfit
    ports:
      - "127.0.0.1:${BRACHYFIT_PORT:-7070}:7070"
    networks: [brachyfit]
    healthcheck:
      test: ["CMD", "brachyfit", "health", "--coordinator", "http://127.0.0.1:7070"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 5s
    restart: unless-stopped
    stop_grace_period: 30s

  worker:
    image: ${BRACHYFIT_IMAGE:-brachyfit:latest}
    command: ["brachyfit-worker", "work", "--coordinator", "http://coordinator:7070",
              "--token-file", "/run/brachyfit/token", "--cache", "/tmp/brachyfit-cache",
              "--give-up-after", "900"]
    environment:
      BRACHYFIT_THREADS: "${BRACHYFIT_THREADS:-1}"
    volumes:
      - state:/run/brachyfit:ro
    networks: [brachyfit]
    depends_on:
      coordinator:
        condition: service_healthy
    # docker stop sends SIGTERM: the worker hands its leases back before the grace ends.
    stop_grace_period: 30s
    restart: unless-stopped

volumes:
  state:

networks:
  brachyfit:
