# The learner and actor binaries in a slim image.
#
#   docker build -f deploy/Dockerfile -t caadrl:latest .
#
# builds them from source in the Rust image (protoc is vendored by the proto
# crate, so nothing else is installed) and packs them on Debian slim with an
# unprivileged user and /data for checkpoints and MCAP logs. The base images
# are build arguments, so the same file builds where no registry answers:
#
#   deploy/base-image.sh caadrl-base:bookworm          # debootstrap + docker import
#   docker build -f deploy/Dockerfile --target packed \
#       --build-arg RUNTIME_IMAGE=caadrl-base:bookworm -t caadrl:latest DIR
#
# where DIR holds `learner` and `actor` as cargo built them on a host of the
# same Debian release (the `packed` target copies them instead of compiling
# burn a second time; deploy/container-test.sh does exactly this). `runtime`
# and `packed` come first so that even the classic builder, which builds every
# stage before its target, never needs BUILD_IMAGE for `packed`.
ARG BUILD_IMAGE=rust:1.90-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUNTIME_IMAGE} AS runtime
RUN useradd --uid 10001 --create-home caadrl && mkdir -p /data && chown caadrl /data
WORKDIR /data
EXPOSE 50051
# The learner writes runs/RUN under /data; mount a volume there to keep them.
CMD ["learner", "--help"]

# Binaries built outside the image: the build context is a folder holding them.
FROM runtime AS packed
COPY learner actor /usr/local/bin/
USER caadrl

FROM ${BUILD_IMAGE} AS build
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

# The default target: compiled from source in the build stage.
FROM runtime AS full
COPY --from=build /out/learner /out/actor /usr/local/bin/
USER caadrl
