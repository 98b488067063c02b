# The headless runner as a container image, for sweeps on Kubernetes (deploy/k8s/) or any scheduler
# that runs images. Build from the repository's root:
#   docker build -f deploy/Dockerfile -t sonodojo-headless .
# The image holds the binary, the assets (SONODOJO_ASSETS) and the shipped weights (SONODOJO_WEIGHTS).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p sonodojo-headless

FROM debian:bookworm-slim
COPY --from=build /src/target/release/sonodojo-headless /usr/local/bin/sonodojo-headless
COPY --from=build /src/assets /opt/sonodojo/assets
COPY --from=build /src/policies/weights /opt/sonodojo/weights
ENV SONODOJO_ASSETS=/opt/sonodojo/assets SONODOJO_WEIGHTS=/opt/sonodojo/weights
WORKDIR /work
ENTRYPOINT ["sonodojo-headless"]
