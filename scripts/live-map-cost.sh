#!/usr/bin/env bash
# What the live map page costs the server: headwayd with USERS simulated
# users (`headway load`), with 0 and with PAGES open event streams
# (/api/events, what an open page reads; every page sees every session, as
# an operator's does). Prints server cores, p99 batch->ack, and the bytes per
# second each page receives.
#   scripts/live-map-cost.sh [USERS] [PAGES] [DURATION_S]   (default 1000 5 30)
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD:-build}
USERS=${1:-1000}
PAGES=${2:-5}
DURATION=${3:-30}
tmp=$(mktemp -d /tmp/headway-livemap.XXXXXX)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$tmp"' EXIT
page_pids=()
echo "pages,users,server_cores,p50_ms,p99_ms,late,bytes_per_s_per_page"
for pages in 0 "$PAGES"; do
  "$BUILD/server/headwayd" --insecure --listen 127.0.0.1:0 --http_listen 127.0.0.1:0 \
    --max_sessions 20000 --max_sessions_per_user 20000 --stats_interval_s 0 >"$tmp/s.log" 2>&1 &
  pid=$!
  for _ in $(seq 100); do grep -q "event=listening" "$tmp/s.log" && break; sleep 0.1; done
  port=$(sed -n 's/.*event=listening .* port=\([0-9]*\).*/\1/p' "$tmp/s.log")
  web=$(sed -n 's/.*event=http_listening .* port=\([0-9]*\).*/\1/p' "$tmp/s.log")
  page_pids=()
  for i in $(seq "$pages"); do
    # Opened after the ramp, read for the rest of the run.
    (sleep 10; { timeout "$((DURATION - 5))" curl -s -N "http://127.0.0.1:$web/api/events" || true; } |
      wc -c >"$tmp/page$i.bytes") &
    page_pids+=($!)
  done
  out=$("$BUILD/client/headway" load --server "127.0.0.1:$port" --users "$USERS" \
    --duration "$DURATION" --ramp 5 --connections 50 --server-pid "$pid" 2>&1 || true)
  for p in "${page_pids[@]}"; do wait "$p" || true; done
  kill "$pid"
  wait "$pid" 2>/dev/null || true
  bytes=0
  for i in $(seq "$pages"); do bytes=$((bytes + $(cat "$tmp/page$i.bytes" 2>/dev/null || echo 0))); done
  /usr/bin/python3 - "$pages" "$USERS" "$out" "$bytes" "$((DURATION - 5))" <<'PY'
import re, sys
pages, users, out, total, seconds = sys.argv[1:]
g = lambda p: (re.search(p, out) or [None, "nan"])[1]
per_page = int(total) / int(pages) / float(seconds) if int(pages) else 0
print(",".join([pages, users, g(r"server: .*?\(([\d.]+) cores\)"), g(r"p50 ([\d.]+) ms"),
                g(r"p99 ([\d.]+) ms"), g(r"late \(> 1 s\): (\d+)"), f"{per_page:.0f}"]))
PY
done
