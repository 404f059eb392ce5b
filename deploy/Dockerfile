# The learner and actor binaries in a slim image.
#   docker build -f deploy/Dockerfile -t caadrl:latest .
# Build stage: the Rust toolchain (protoc is vendored by the proto crate, so
# nothing else is installed). Runtime stage: Debian slim, the two binaries,
# an unprivileged user, /data for checkpoints and MCAP logs.
FROM rust:1.90-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock rustfmt.toml ./
COPY proto proto
COPY common common
COPY learner learner
COPY actor actor
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p learner -p actor \
 && mkdir -p /out && cp target/release/learner target/release/actor /out/

FROM debian:bookworm-slim
RUN useradd --uid 10001 --create-home caadrl && mkdir -p /data && chown caadrl /data
COPY --from=build /out/learner /out/actor /usr/local/bin/
USER caadrl
WORKDIR /data
EXPOSE 50051
# The learner writes runs/RUN under /data; mount a volume there to keep them.
CMD ["learner", "--help"]
