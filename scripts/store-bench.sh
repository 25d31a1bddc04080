#!/usr/bin/env bash
# The session store benchmarks, the Redis ones against a redis-server this
# script starts on a free loopback port (no persistence: what is measured
# is the store's round trips, not the disk) and stops again.
#   scripts/store-bench.sh [BUILD_DIR] [benchmark flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-build}
shift || true
port=$(/usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
dir=$(mktemp -d /tmp/headway-redis-bench.XXXXXX)
redis-server --port "$port" --bind 127.0.0.1 --save "" --appendonly no --dir "$dir" \
  --logfile "$dir/redis.log" &
pid=$!
trap 'kill $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$dir"' EXIT
for _ in $(seq 100); do
  [ "$(redis-cli -p "$port" ping 2>/dev/null)" = PONG ] && break
  sleep 0.05
done
HEADWAY_REDIS_URL="redis://127.0.0.1:$port" "$bin/bench/store_bench" "$@"
