#!/usr/bin/env bash
# Configures and builds headway into build/ (or $HEADWAY_BUILD_DIR).
# Extra arguments go to cmake, e.g. scripts/build.sh -DHEADWAY_ASAN=ON
set -euo pipefail
cd "$(dirname "$0")/.."
build=${HEADWAY_BUILD_DIR:-build}
cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=${CMAKE_BUILD_TYPE:-RelWithDebInfo} "$@" >/dev/null
cmake --build "$build" -j "$(nproc)"
