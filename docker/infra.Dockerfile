# The scaled deployment's shared parts from Debian's own packages: Redis 7
# (the session store) and nginx 1.22 (the gRPC balancer). One image, two
# commands (docker/compose.yaml, profile "scaled"):
#   redis-server --appendonly yes --dir /data --bind 0.0.0.0 --protected-mode no
#   nginx -c /etc/headway/nginx.conf -g 'daemon off;'
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      redis-server nginx \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /data /etc/headway \
 && chown redis:redis /data
COPY docker/nginx.conf /etc/headway/nginx.conf
