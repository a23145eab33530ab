# A small runtime image of both brachyfit binaries, built from the repository's root after
# `cargo build --release` (docs/deploy.md):
#
#   docker build -f deploy/docker/Dockerfile -t brachyfit .
#
# The binaries come from target/release (the root's .dockerignore sends only them; BIN
# names another folder of the context holding both), so the image needs no Rust
# toolchain, and what runs in a container is bit for bit what was built and tested. The
# base must carry the glibc the binaries were built against: Debian 12's.
FROM debian:bookworm-slim

ARG BIN=target/release
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/brachyfit --create-home brachyfit
COPY ${BIN}/brachyfit ${BIN}/brachyfit-worker /usr/local/bin/

USER brachyfit
WORKDIR /var/lib/brachyfit
# The coordinator's gRPC port (workers, `brachyfit study`, `brachyfit health`).
EXPOSE 7070
# The coordinator by default; the compose file runs workers with brachyfit-worker.
CMD ["brachyfit", "serve", "--listen", "0.0.0.0:7070", "--db", "/var/lib/brachyfit/brachyfit.db", "--token-file", "/var/lib/brachyfit/token"]
