#!/usr/bin/env bash
# What the live map page costs the server: headwayd with USERS simulated
# users (`headway load`), with 0 and with PAGES open pages (every page sees
# every session, as an operator's does). KIND=streams (default) opens the
# pages' event stream (/api/events) with curl; KIND=browser opens the real
# page in headless chromium tabs (scripts/live-map-pages.py), which also
# reports the ack-to-dot latency. Prints server cores, p99 batch->ack, and the
# bytes per second each page receives (the server's own count).
#   [KIND=streams|browser] scripts/live-map-cost.sh [USERS] [PAGES] [DURATION_S]
#   (default 1000 5 30)
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD:-build}
USERS=${1:-1000}
PAGES=${2:-5}
DURATION=${3:-30}
KIND=${KIND:-streams}
tmp=$(mktemp -d /tmp/headway-livemap.XXXXXX)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$tmp"' EXIT
page_pids=()
event_bytes() {
  curl -s "http://127.0.0.1:$web/metrics" | sed -n 's/^headway_http_event_bytes_total //p'
}
echo "kind,pages,users,server_cores,p50_ms,p99_ms,late,bytes_per_s_per_page,ack_to_dot"
for pages in 0 "$PAGES"; do
  "$BUILD/server/headwayd" --insecure --listen 127.0.0.1:0 --http_listen 127.0.0.1:0 \
    --max_sessions 20000 --max_sessions_per_user 20000 --stats_interval_s 0 >"$tmp/s.log" 2>&1 &
  pid=$!
  for _ in $(seq 100); do grep -q "event=listening" "$tmp/s.log" && break; sleep 0.1; done
  port=$(sed -n 's/.*event=listening .* port=\([0-9]*\).*/\1/p' "$tmp/s.log")
  web=$(sed -n 's/.*event=http_listening .* port=\([0-9]*\).*/\1/p' "$tmp/s.log")
  page_pids=()
  # Opened after the ramp, read for the rest of the run.
  if [ "$pages" -gt 0 ]; then
    (sleep 10
     event_bytes >"$tmp/bytes0"
     if [ "$KIND" = browser ]; then
       /usr/bin/python3 scripts/live-map-pages.py "http://127.0.0.1:$web/?token=x" "$pages" \
         "$((DURATION - 10))" >"$tmp/pages.out" 2>&1 || true
     else
       for i in $(seq "$pages"); do
         timeout "$((DURATION - 10))" curl -s -N "http://127.0.0.1:$web/api/events" >/dev/null &
       done
       wait
     fi
     event_bytes >"$tmp/bytes1") &
    page_pids+=($!)
  fi
  out=$("$BUILD/client/headway" load --server "127.0.0.1:$port" --users "$USERS" \
    --duration "$DURATION" --ramp 5 --connections 50 --server-pid "$pid" 2>&1 || true)
  for p in "${page_pids[@]}"; do wait "$p" || true; done
  kill "$pid"
  wait "$pid" 2>/dev/null || true
  bytes=0 lat=""
  if [ "$pages" -gt 0 ]; then
    bytes=$(/usr/bin/python3 -c "print(round($(cat "$tmp/bytes1") - $(cat "$tmp/bytes0")))")
    lat=$(sed -n 's/^ack_to_dot_ms //p' "$tmp/pages.out" 2>/dev/null || true)
  fi
  /usr/bin/python3 - "$KIND" "$pages" "$USERS" "$out" "$bytes" "$((DURATION - 10))" "$lat" <<'PY'
import re, sys
kind, pages, users, out, total, seconds, lat = sys.argv[1:]
g = lambda p: (re.search(p, out) or [None, "nan"])[1]
per_page = int(total) / int(pages) / float(seconds) if int(pages) else 0
print(",".join([kind, pages, users, g(r"server: .*?\(([\d.]+) cores\)"), g(r"p50 ([\d.]+) ms"),
                g(r"p99 ([\d.]+) ms"), g(r"late \(> 1 s\): (\d+)"), f"{per_page:.0f}", lat]))
PY
done
