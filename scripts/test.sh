#!/usr/bin/env bash
# The test command: installs dependencies, builds, runs every test with ctest.
# Tests on the public recordings use $HEADWAY_DATA_DIR (default
# ../shared/data) and skip with a message when it is absent. Then the
# container suite (tests/container/run.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-deps.sh
scripts/build.sh "$@"
scripts/check-format.sh
ctest --test-dir "${HEADWAY_BUILD_DIR:-build}" --output-on-failure -j "$(nproc)"
# The image and the containerised scenarios (podman; HEADWAY_SKIP_CONTAINER_TESTS=1
# skips them locally, never on CI).
tests/container/run.sh "${HEADWAY_BUILD_DIR:-build}"
