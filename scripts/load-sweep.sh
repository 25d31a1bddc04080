#!/bin/bash
# Users vs server CPU vs p99 batch->ack, both pipelines, on this machine:
# starts headwayd (full, then --pipeline=null) and runs `headway load`
# beside it for each N. Writes CSV rows to stdout.
# Usage: scripts/load-sweep.sh [N...]   (default: 1000 2500 5000 7500 10000)
# Environment: PIPELINES (default "full null"), DURATION, RAMP, PORT,
# SERVER_FLAGS (default --insecure; e.g. "--tls_cert C --tls_key K"),
# LOAD_FLAGS (e.g. "--connections 50" or "--tls-ca C").
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD:-build}
PORT=${PORT:-50091}
DURATION=${DURATION:-30}
RAMP=${RAMP:-15}
SERVER_FLAGS=${SERVER_FLAGS:---insecure}
LOAD_FLAGS=${LOAD_FLAGS:-}
PIPELINES=${PIPELINES:-full null}
NS=("$@")
[ ${#NS[@]} -eq 0 ] && NS=(1000 2500 5000 7500 10000)
echo "pipeline,users,p50_ms,p99_ms,late,errors,server_cores,rss_kib_per_session,loadgen_cores,held"
for pipeline in $PIPELINES; do
  for n in "${NS[@]}"; do
    # shellcheck disable=SC2086
    "$BUILD/server/headwayd" $SERVER_FLAGS --listen "127.0.0.1:$PORT" --pipeline "$pipeline" \
      --max_sessions 20000 --max_sessions_per_user 20000 >/tmp/load-sweep-headwayd.log 2>&1 &
    pid=$!
    for _ in $(seq 100); do
      grep -q "event=listening" /tmp/load-sweep-headwayd.log && break
      sleep 0.1
    done
    # shellcheck disable=SC2086
    out=$("$BUILD/client/headway" load --server "127.0.0.1:$PORT" --users "$n" \
      --duration "$DURATION" --ramp "$RAMP" --server-pid "$pid" $LOAD_FLAGS 2>&1 || true)
    kill "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || true
    python3 - "$pipeline" "$n" "$out" <<'PY'
import re, sys
pipeline, n, out = sys.argv[1], sys.argv[2], sys.argv[3]
def g(p, d="nan"):
    m = re.search(p, out)
    return m.group(1) if m else d
print(",".join([pipeline, n, g(r"p50 ([\d.]+) ms"), g(r"p99 ([\d.]+) ms"), g(r"late \(> 1 s\): (\d+)"),
                g(r"(\d+) errors"), g(r"server: .*?\(([\d.]+) cores\)"),
                g(r"(-?[\d.]+) KiB per session"), g(r"load generator: .*?\(([\d.]+) cores\)"),
                g(r"held in real time: (\w+)")]))
PY
  done
done
