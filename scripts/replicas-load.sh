#!/usr/bin/env bash
# Throughput of 1, 2 and 3 replicas on this machine: for each K, Redis, K
# headwayd replicas (--store) and nginx (docker/nginx.conf, loopback
# addresses put in), then `headway load` through nginx; also one replica
# alone without a store, as the baseline. Prints one CSV row per setup:
# latency, late and never-acknowledged batches, and the CPU each part used
# (cores, from /proc). The users are spread over 50 connections, as phones
# would be over many.
#   scripts/replicas-load.sh [USERS] [DURATION_S]   (default 2000 users, 30 s)
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD:-build}
USERS=${1:-2000}
DURATION=${2:-30}
RAMP=${RAMP:-10}
tmp=$(mktemp -d /tmp/headway-replicas.XXXXXX)
pids=()
stop_all() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  pids=()
}
trap 'stop_all; rm -rf "$tmp"' EXIT
free_port() {
  /usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
ticks() {  # PID...: their CPU ticks (user + system) so far
  local t=0
  for p in "$@"; do t=$((t + $(awk '{print $14 + $15}' "/proc/$p/stat"))); done
  echo "$t"
}
wait_log() {  # FILE PATTERN
  for _ in $(seq 100); do grep -q "$2" "$1" 2>/dev/null && return; sleep 0.1; done
  echo "timed out waiting for $2 in $1" >&2
  exit 1
}
hz=$(getconf CLK_TCK)
echo "setup,users,p50_ms,p99_ms,late,missing,errors,replica_cores,redis_cores,nginx_cores,loadgen_cores,held"
for k in 0 1 2 3; do
  redis_port=$(free_port)
  nginx_port=$(free_port)
  replica_pids=() aux_pids=()
  redis_pid=0 nginx_pid=0
  if [ "$k" -gt 0 ]; then
    redis-server --port "$redis_port" --bind 127.0.0.1 --save "" --appendonly no --dir "$tmp" \
      --logfile "$tmp/redis.log" &
    redis_pid=$!
    pids+=("$redis_pid")
  fi
  ports=()
  for n in $(seq "$((k == 0 ? 1 : k))"); do
    port=$(free_port)
    ports+=("$port")
    store=()
    [ "$k" -gt 0 ] && store=(--store "redis://127.0.0.1:$redis_port" --replica_id "r$n")
    "$BUILD/server/headwayd" --insecure --listen "127.0.0.1:$port" --stats_interval_s 0 \
      --max_sessions 20000 --max_sessions_per_user 20000 --snapshot_interval_s 10 "${store[@]}" \
      >"$tmp/r$n.log" 2>&1 &
    replica_pids+=($!)
    pids+=($!)
    wait_log "$tmp/r$n.log" "event=listening"
  done
  target="127.0.0.1:${ports[0]}"
  if [ "$k" -gt 0 ]; then
    {
      sed -n '1,/upstream headwayd {/p' docker/nginx.conf | sed "s/worker_connections 8192/worker_connections 20000/"
      echo "    hash \$http_x_headway_session consistent;"
      for p in "${ports[@]}"; do echo "    server 127.0.0.1:$p max_fails=1 fail_timeout=5s;"; done
      sed -n '/^  }$/,$p' docker/nginx.conf | sed "s/listen 50051 http2/listen $nginx_port http2/"
    } >"$tmp/nginx.conf"
    nginx -c "$tmp/nginx.conf" -p "$tmp" -g "daemon off; error_log $tmp/nginx.log warn;" &
    nginx_pid=$!
    pids+=("$nginx_pid")
    sleep 0.5
    target="127.0.0.1:$nginx_port"
  fi
  r0=$(ticks "${replica_pids[@]}")
  d0=$([ "$redis_pid" -gt 0 ] && ticks "$redis_pid" || echo 0)
  n0=$([ "$nginx_pid" -gt 0 ] && ticks $(pgrep -P "$nginx_pid") "$nginx_pid" || echo 0)
  t0=$(date +%s.%N)
  out=$("$BUILD/client/headway" load --server "$target" --users "$USERS" --duration "$DURATION" \
    --ramp "$RAMP" --connections 50 2>&1 || true)
  t1=$(date +%s.%N)
  r1=$(ticks "${replica_pids[@]}")
  d1=$([ "$redis_pid" -gt 0 ] && ticks "$redis_pid" || echo 0)
  n1=$([ "$nginx_pid" -gt 0 ] && ticks $(pgrep -P "$nginx_pid") "$nginx_pid" || echo 0)
  stop_all
  echo "$out" >"${LOAD_LOG_PREFIX:-/tmp/replicas-load}-$k.txt"
  /usr/bin/python3 - "$k" "$USERS" "$out" "$t0" "$t1" "$hz" "$((r1 - r0))" "$((d1 - d0))" \
    "$((n1 - n0))" <<'PY'
import re, sys
k, users, out, t0, t1, hz, r, d, n = sys.argv[1:]
wall = float(t1) - float(t0)
cores = lambda ticks: f"{int(ticks) / float(hz) / wall:.2f}"
def g(p, default="nan"):
    m = re.search(p, out)
    return m.group(1) if m else default
setup = "1 replica, no store" if k == "0" else f"{k} replica(s) + redis + nginx"
print(",".join([setup, users, g(r"p50 ([\d.]+) ms"), g(r"p99 ([\d.]+) ms"),
                g(r"late \(> 1 s\): (\d+)"), g(r"never acknowledged: (\d+)"), g(r"(\d+) errors"),
                cores(r), cores(d), cores(n), g(r"load generator: .*?\(([\d.]+) cores\)"),
                g(r"held in real time: (\w+)")]))
PY
done
