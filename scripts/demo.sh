#!/usr/bin/env bash
# The main job: simulate a 10-minute walk through the office (four carrying
# modes, magnetic disturbance, beacons) with its phone's magnetometer
# calibration capture, position it offline with the MPF (track CSV and
# errors against the truth), then run the accuracy harness on simulated walks
# (all four filters) and print the summary. Outputs land in out/demo/.
# The walk is streamed through a real headwayd on loopback (headway replay),
# which prints positions as they come and the accuracy at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-deps.sh
scripts/build.sh
bin=${HEADWAY_BUILD_DIR:-build}
out=out/demo
mkdir -p "$out"
"$bin/client/headway" map render maps/office.yaml -o "$out/office_map.png" --px-per-m 12
"$bin/client/headway" sim --seed 2 --duration 600 --out "$out/walk.hwlog" \
  --truth-csv "$out/walk_truth.csv" --calib-out "$out/calib.hwlog"
# headwayd on a free loopback port (plaintext: loopback demo only).
"$bin/server/headwayd" --insecure --listen 127.0.0.1:0 --http_listen 127.0.0.1:0 \
  >"$out/headwayd.log" 2>&1 &
server_pid=$!
trap 'kill $server_pid 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q "event=listening" "$out/headwayd.log" && break; sleep 0.1; done
port=$(sed -n 's/.*event=listening .* port=\([0-9]*\).*/\1/p' "$out/headwayd.log")
web_port=$(sed -n 's/.*event=http_listening .* port=\([0-9]*\).*/\1/p' "$out/headwayd.log")
[ -n "$port" ] || { cat "$out/headwayd.log"; echo "demo: headwayd did not start" >&2; exit 1; }
# Ten times real time (a minute), so that the live map shows the walk move.
echo "demo: live map of the walk: http://127.0.0.1:$web_port/?token=demo"
"$bin/client/headway" replay --server "127.0.0.1:$port" --insecure --log "$out/walk.hwlog" \
  --calib-log "$out/calib.hwlog" --out "$out/track.csv" --plot "$out/track.png" --print-every 50 \
  --speed "${HEADWAY_DEMO_SPEED:-10}"
kill -TERM $server_pid && wait $server_pid || true
trap - EXIT
"$bin/client/headway" bench-accuracy --suite sim --seeds 3 --duration 900 \
  --json "$out/sim_accuracy.json" --plots "$out/plots"
data=${HEADWAY_DATA_DIR:-../shared/data}
if [ -d "$data/inria-attitude" ]; then
  "$bin/client/headway" bench-accuracy --suite inria --data-dir "$data/inria-attitude" \
    --json "$out/inria_accuracy.json" --plots "$out/plots"
fi
echo "demo: outputs in $out (track over the floor plan: $out/track.png; plots in $out/plots)"
