#!/usr/bin/env bash
# The main job: simulate a 10-minute walk through the office (four carrying
# modes, magnetic disturbance, beacons), then run the accuracy harness on
# simulated walks and print the summary. Outputs land in out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-deps.sh
scripts/build.sh
bin=${HEADWAY_BUILD_DIR:-build}
out=out/demo
mkdir -p "$out"
"$bin/client/headway" map render maps/office.yaml -o "$out/office_map.png" --px-per-m 12
"$bin/client/headway" sim --seed 1 --duration 600 --out "$out/walk.hwlog" --truth-csv "$out/walk_truth.csv"
"$bin/client/headway" bench-accuracy --suite sim --seeds 3 --duration 600 \
  --json "$out/sim_accuracy.json" --plots "$out/plots"
data=${HEADWAY_DATA_DIR:-../shared/data}
if [ -d "$data/inria-attitude" ]; then
  "$bin/client/headway" bench-accuracy --suite inria --data-dir "$data/inria-attitude" \
    --json "$out/inria_accuracy.json" --plots "$out/plots"
fi
echo "demo: outputs in $out (plots in $out/plots)"
