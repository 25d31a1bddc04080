# headway: headwayd (the positioning server) and the headway CLI in one image.
#
#   docker build -f docker/Dockerfile -t headway .
#   docker run --rm -p 50051:50051 -v headway-state:/var/lib/headway headway \
#     headwayd --options /etc/headway/headwayd.options --insecure
#
# The client is the same image with another command:
#   docker run --rm --network host -v $PWD/logs:/logs:ro headway \
#     headway replay --server 127.0.0.1:50051 --insecure --log /logs/walk.hwlog --out /logs/t.csv
#
# Without a registry (podman on an offline machine) pass a local base:
#   --build-arg BASE_IMAGE=localhost/debian:bookworm   (tests/container/README.md)
ARG BASE_IMAGE=debian:bookworm-slim

# --- build ------------------------------------------------------------------
FROM ${BASE_IMAGE} AS build
# Dependencies first: this layer is cached across source edits.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      g++ make cmake ccache pkg-config \
      libhiredis-dev libcpp-httplib-dev \
      libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler \
      libabsl-dev libeigen3-dev libyaml-cpp-dev \
      libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-ml-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY CMakeLists.txt ./
COPY cmake cmake
COPY proto proto
COPY core core
COPY server server
COPY client client
# ccache in a build cache mount: a rebuild after an edit recompiles only
# what changed (BuildKit and buildah both honour the mount).
RUN --mount=type=cache,target=/root/.ccache \
    cmake -S . -B /build -DCMAKE_BUILD_TYPE=RelWithDebInfo \
      -DHEADWAY_BUILD_TESTS=OFF -DHEADWAY_BUILD_BENCH=OFF \
      -DHEADWAY_MODE_MODEL_PATH=/usr/share/headway/carrying_modes.yml.gz \
 && cmake --build /build -j "$(nproc)" --target headwayd headway \
 && strip --strip-debug /build/server/headwayd /build/client/headway

# --- runtime ----------------------------------------------------------------
FROM ${BASE_IMAGE} AS runtime
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      libgrpc++1.51 libprotobuf32 libabsl20220623 libyaml-cpp0.7 libhiredis0.14 libcpp-httplib0.11 \
      libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 libopencv-ml406 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/headway --shell /usr/sbin/nologin headway \
 && mkdir -p /var/lib/headway /etc/headway \
 && chown headway:headway /var/lib/headway
COPY --from=build /build/server/headwayd /build/client/headway /usr/local/bin/
COPY core/models/carrying_modes.yml.gz /usr/share/headway/
COPY maps/office.yaml maps/office.png /usr/share/headway/maps/
COPY docker/headwayd.options /etc/headway/headwayd.options

USER headway
VOLUME ["/var/lib/headway"]
EXPOSE 50051
# The probe speaks grpc.health.v1 to the server's own port; a server with
# TLS sets HEADWAY_HEALTH_FLAGS="--tls-ca /path/ca.pem" (and the address).
ENV HEADWAY_HEALTH_ADDR=127.0.0.1:50051 HEADWAY_HEALTH_FLAGS=--insecure
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 \
  CMD headway health --server "$HEADWAY_HEALTH_ADDR" $HEADWAY_HEALTH_FLAGS --timeout-s 3 || exit 1
# TLS or --insecure must still be chosen (headwayd refuses plaintext unless
# asked): append --tls_cert/--tls_key, or --insecure on a private network.
CMD ["headwayd", "--options", "/etc/headway/headwayd.options"]
