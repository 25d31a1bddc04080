# headwayd with a state volume and a tokens file, plus a replay client that
# simulates a walk and streams it through the server once it is healthy.
#
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit
#   podman-compose -f docker/compose.yaml up --build --abort-on-container-exit
#
# The scaled deployment (profile "scaled"): three replicas sharing their
# sessions in Redis, behind nginx on port 50052, metrics on 9091-9093:
#
#   docker compose -f docker/compose.yaml --profile scaled up --build \
#     redis nginx headwayd-1 headwayd-2 headwayd-3
#
# Plaintext (--insecure) on compose's private network only; for anything
# else mount a certificate and pass --tls_cert/--tls_key instead.
services:
  headwayd:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        # Offline podman: HEADWAY_BASE_IMAGE=localhost/debian:bookworm
        # (tests/container/base-image.sh makes it).
        BASE_IMAGE: ${HEADWAY_BASE_IMAGE:-debian:bookworm-slim}
    image: headway:latest
    command: ["headwayd", "--options", "/etc/headway/headwayd.options",
              "--tokens", "/etc/headway/tokens", "--insecure"]
    volumes:
      - headway-state:/var/lib/headway
      - ./tokens.example:/etc/headway/tokens:ro
    ports:
      - "127.0.0.1:50051:50051"
    stop_signal: SIGTERM      # drains and snapshots every session
    stop_grace_period: 30s
    restart: unless-stopped

  replay:
    image: headway:latest
    healthcheck:
      disable: true     # the image's check probes a server; this is a client
    depends_on:
      headwayd:
        condition: service_healthy
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        headway sim --seed 2 --duration 600 --out /tmp/walk.hwlog --calib-out /tmp/calib.hwlog &&
        headway replay --server headwayd:50051 --insecure --token demo-token-alice
        --log /tmp/walk.hwlog --calib-log /tmp/calib.hwlog --speed 10 --session compose-demo
        --print-every 100 --out /tmp/track.csv

  # --- scaled: 3 replicas + redis + nginx ---------------------------------
  redis:
    profiles: ["scaled"]
    build:
      context: ..
      dockerfile: docker/infra.Dockerfile
      args:
        BASE_IMAGE: ${HEADWAY_BASE_IMAGE:-debian:bookworm-slim}
    image: headway-infra:latest
    user: redis
    command: ["redis-server", "--bind", "0.0.0.0", "--protected-mode", "no",
              "--appendonly", "yes", "--dir", "/data"]
    volumes:
      - redis-data:/data
    restart: unless-stopped

  headwayd-1: &replica
    profiles: ["scaled"]
    image: headway:latest
    depends_on: [redis]
    command: ["headwayd", "--options", "/etc/headway/headwayd.options",
              "--tokens", "/etc/headway/tokens", "--insecure", "--state_dir", "",
              "--store", "redis://redis:6379", "--replica_id", "headwayd-1",
              "--http_listen", "0.0.0.0:9090"]
    volumes:
      - ./tokens.example:/etc/headway/tokens:ro
    ports:
      - "127.0.0.1:9091:9090"
    stop_signal: SIGTERM      # snapshots, then releases its leases
    stop_grace_period: 30s
    restart: unless-stopped
  headwayd-2:
    <<: *replica
    command: ["headwayd", "--options", "/etc/headway/headwayd.options",
              "--tokens", "/etc/headway/tokens", "--insecure", "--state_dir", "",
              "--store", "redis://redis:6379", "--replica_id", "headwayd-2",
              "--http_listen", "0.0.0.0:9090"]
    ports:
      - "127.0.0.1:9092:9090"
  headwayd-3:
    <<: *replica
    command: ["headwayd", "--options", "/etc/headway/headwayd.options",
              "--tokens", "/etc/headway/tokens", "--insecure", "--state_dir", "",
              "--store", "redis://redis:6379", "--replica_id", "headwayd-3",
              "--http_listen", "0.0.0.0:9090"]
    ports:
      - "127.0.0.1:9093:9090"

  nginx:
    profiles: ["scaled"]
    image: headway-infra:latest
    depends_on: [headwayd-1, headwayd-2, headwayd-3]
    command: ["nginx", "-c", "/etc/headway/nginx.conf", "-g", "daemon off;"]
    ports:
      - "127.0.0.1:50052:50051"
    restart: unless-stopped

volumes:
  headway-state:
  redis-data:
