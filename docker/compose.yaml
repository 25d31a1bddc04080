# headwayd with a state volume and a tokens file, plus a replay client that
# simulates a walk and streams it through the server once it is healthy.
#
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit
#   podman-compose -f docker/compose.yaml up --build --abort-on-container-exit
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

volumes:
  headway-state:
