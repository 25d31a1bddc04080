#!/usr/bin/env bash
# The main job: simulate a 10-minute walk through the office (four carrying
# modes, magnetic disturbance, beacons) with its phone's magnetometer
# calibration capture, position it offline with the MPF (track CSV and
# errors against the truth), then run the accuracy harness on simulated walks
# (all four filters) and print the summary. Outputs land in out/demo/.
# (Streaming through headwayd comes with the Positioning API.)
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
"$bin/client/headway" locate --map office --log "$out/walk.hwlog" --calib-log "$out/calib.hwlog" \
  --beacons-until 20 --out "$out/track.csv"
"$bin/client/headway" bench-accuracy --suite sim --seeds 3 --duration 900 \
  --json "$out/sim_accuracy.json" --plots "$out/plots"
data=${HEADWAY_DATA_DIR:-../shared/data}
if [ -d "$data/inria-attitude" ]; then
  "$bin/client/headway" bench-accuracy --suite inria --data-dir "$data/inria-attitude" \
    --json "$out/inria_accuracy.json" --plots "$out/plots"
fi
echo "demo: outputs in $out (plots in $out/plots)"
