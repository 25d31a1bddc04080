#!/usr/bin/env bash
# Containerised integration tests: the image from docker/Dockerfile, run with
# podman, against the same walks replayed without containers.
#
#   tests/container/run.sh [BUILD_DIR]     (scripts/test.sh runs it)
#
# BUILD_DIR (default build/) holds the host binaries that give the reference
# run. All traffic is on loopback (--network host). Locally,
# HEADWAY_SKIP_CONTAINER_TESTS=1 skips the suite; on CI (HEADWAY_CI=1) a
# podman that cannot run is a failure, never a skip.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
bin=${1:-${HEADWAY_BUILD_DIR:-build}}
bin=$(cd "$bin" && pwd)
image=${HEADWAY_IMAGE:-localhost/headway:test}
export CONTAINERS_CONF=$root/tests/container/containers.conf

say() { echo "container: $*"; }
fail() {
  echo "container: FAIL: $*" >&2
  exit 1
}

if [ "${HEADWAY_SKIP_CONTAINER_TESTS:-0}" = 1 ]; then
  [ "${HEADWAY_CI:-0}" = 1 ] && fail "HEADWAY_SKIP_CONTAINER_TESTS is not allowed on CI"
  say "skipped (HEADWAY_SKIP_CONTAINER_TESTS=1)"
  exit 0
fi
command -v podman >/dev/null || fail "podman is not installed (scripts/setup-deps.sh installs it)"
podman info >/dev/null 2>&1 || fail "podman cannot run here: $(podman info 2>&1 | tail -3)"

tmp=$(mktemp -d /tmp/headway-container.XXXXXX)
chmod 777 "$tmp"  # the image runs as an unprivileged user
containers=()
cleanup() {
  for c in "${containers[@]}"; do podman rm -f -v -t 0 "$c" >/dev/null 2>&1 || true; done
  podman volume rm -f "${volumes[@]}" >/dev/null 2>&1 || true
  [ -n "${host_pid:-}" ] && kill "$host_pid" 2>/dev/null || true
  rm -rf "$tmp"
}
volumes=()
trap cleanup EXIT

suite_start=$(date +%s)
timed() {  # NAME CMD...: runs a scenario and prints its time
  local name=$1 t0=$(date +%s)
  shift
  "$@"
  say "$name: passed in $(($(date +%s) - t0)) s"
}

free_port() {
  /usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# --- the image ---------------------------------------------------------------
build_image() {
  tests/container/base-image.sh
  podman build -q --format docker -f docker/Dockerfile \
    --build-arg BASE_IMAGE=localhost/debian:bookworm -t "$image" . >"$tmp/build.log" 2>&1 ||
    { tail -30 "$tmp/build.log"; fail "podman build"; }
  # Runs as a non-root user, with the state volume and the health check.
  [ "$(podman image inspect -f '{{.Config.User}}' "$image")" = headway ] || fail "image user"
  [[ "$(podman image inspect -f '{{.Config.Volumes}}' "$image")" == *"/var/lib/headway"* ]] ||
    fail "image declares the state volume"
  [[ "$(podman image inspect -f '{{.Config.Healthcheck}}' "$image")" == *"headway health"* ]] ||
    fail "image declares the health check"
}
timed "image build" build_image

# --- walks and the reference run without containers --------------------------
printf 'tok-u1 u1\ntok-u2 u2\ntok-u3 u3\ntok-bob bob\n' >"$tmp/tokens"
chmod 644 "$tmp/tokens"
mkdir -m 777 "$tmp/logs" "$tmp/out"
for i in 1 2 3; do
  "$bin/client/headway" sim --seed "$((10 + i))" --duration 300 --out "$tmp/logs/walk$i.hwlog" \
    >/dev/null
done
chmod 644 "$tmp"/logs/*

# Starts headwayd on the host; sets host_pid and port.
start_host_server() {
  port=$(free_port)
  "$bin/server/headwayd" --insecure --listen "127.0.0.1:$port" --tokens "$tmp/tokens" \
    --maps_dir maps >"$tmp/host.log" 2>&1 &
  host_pid=$!
  for _ in $(seq 100); do grep -q "event=listening" "$tmp/host.log" && return; sleep 0.1; done
  cat "$tmp/host.log"
  fail "host headwayd did not start"
}
reference_run() {
  start_host_server
  local pids=()
  for i in 1 2 3; do
    "$bin/client/headway" replay --server "127.0.0.1:$port" --insecure --token "tok-u$i" \
      --log "$tmp/logs/walk$i.hwlog" --session "walk-$i" --out "$tmp/ref$i.csv" >/dev/null &
    pids+=($!)
  done
  for p in "${pids[@]}"; do wait "$p" || fail "reference replay"; done
  kill -TERM "$host_pid"
  wait "$host_pid" || fail "host headwayd exits 0"
  host_pid=
}
timed "reference run (no containers)" reference_run

# --- helpers -----------------------------------------------------------------
# start_server NAME VOLUME [headwayd flags...]: a server container on $port.
start_server() {
  local name=$1 volume=$2
  shift 2
  containers+=("$name")
  # No health timer (podman would need systemd): the tests run the check.
  podman run -d --name "$name" --network host -e "HEADWAY_HEALTH_ADDR=127.0.0.1:$port" \
    --health-interval disable \
    -v "$tmp/tokens:/etc/headway/tokens:ro" -v "$volume:/var/lib/headway" "$image" \
    headwayd --options /etc/headway/headwayd.options --listen "127.0.0.1:$port" --insecure \
    --tokens /etc/headway/tokens "$@" >/dev/null 2>>"$tmp/podman.log"
}
# wait_healthy NAME SECONDS: polls the image's own health check.
wait_healthy() {
  local t0=$(date +%s)
  while ! podman healthcheck run "$1" >/dev/null 2>&1; do
    [ $(($(date +%s) - t0)) -ge "$2" ] && { podman logs "$1" | tail; fail "$1 not healthy in $2 s"; }
    sleep 0.3
  done
}
# client NAME I [replay flags...]: replays walk I in a container (detached).
client() {
  local name=$1 i=$2
  shift 2
  containers+=("$name")
  podman run -d --name "$name" --network host --no-healthcheck -v "$tmp/logs:/logs:ro" \
    -v "$tmp/out:/out" "$image" \
    headway replay --server "127.0.0.1:$port" --insecure --token "tok-u$i" \
    --log "/logs/walk$i.hwlog" --session "walk-$i" "$@" >/dev/null 2>>"$tmp/podman.log"
}
# wait_client NAME: its exit code must be 0.
wait_client() {
  local rc
  rc=$(podman wait "$1")
  [ "$rc" = 0 ] || { podman logs "$1" | tail; fail "$1 exited $rc"; }
}
# same_track A B: identical estimates (every field of every step).
same_track() {
  cmp -s "$1" "$2" && return 0
  /usr/bin/python3 - "$1" "$2" <<'PY'
import sys
a, b = (open(p).read().splitlines() for p in sys.argv[1:])
print(f"container: {sys.argv[1]}: {len(a)} rows vs {len(b)}; first difference:")
for i, (x, y) in enumerate(zip(a, b)):
    if x != y:
        print(f"  row {i}: {x}\n  row {i}: {y}")
        break
PY
  return 1
}
# logs_have CONTAINER PATTERN (not a pipe into grep -q: with pipefail the
# writer's SIGPIPE would fail the test).
logs_have() {
  local logs
  logs=$(podman logs "$1" 2>&1)
  grep -q "$2" <<<"$logs"
}
new_volume() {
  volumes+=("$1")
  podman volume rm -f "$1" >/dev/null 2>&1 || true
  podman volume create "$1" >/dev/null
}

# --- 1: three clients at once ------------------------------------------------
scenario_concurrent() {
  port=$(free_port)
  new_volume hw-test-state1
  start_server hw-test-s1 hw-test-state1
  wait_healthy hw-test-s1 30
  for i in 1 2 3; do client "hw-test-c1-$i" "$i" --out "/out/s1-$i.csv"; done
  for i in 1 2 3; do wait_client "hw-test-c1-$i"; done
  for i in 1 2 3; do
    same_track "$tmp/out/s1-$i.csv" "$tmp/ref$i.csv" ||
      fail "scenario 1: walk $i through the container differs from the run without containers"
  done
  ! cmp -s "$tmp/out/s1-1.csv" "$tmp/out/s1-2.csv" || fail "scenario 1: two walks, one track"
  say "scenario 1: 3 concurrent clients, $(wc -l <"$tmp/out/s1-1.csv") / $(wc -l <"$tmp/out/s1-2.csv") / $(wc -l <"$tmp/out/s1-3.csv") rows, identical to the run without containers"
  podman rm -f -v -t 10 hw-test-s1 >/dev/null 2>>"$tmp/podman.log"
}
timed "scenario 1 (three concurrent clients)" scenario_concurrent

# --- 2 and 3: the server stops mid-replay and restarts on its volume ----------
# restart_midway SCENARIO HOW: HOW is 'kill' (SIGKILL) or 'stop' (SIGTERM).
# Clients replay at 20x real time; the server snapshots every second.
restart_midway() {
  local s=$1 how=$2 speed=20 snapshot_s=1
  port=$(free_port)
  new_volume "hw-test-state$s"
  start_server "hw-test-s$s" "hw-test-state$s" --snapshot_interval_s "$snapshot_s" \
    --shutdown_grace_s 1
  wait_healthy "hw-test-s$s" 30
  for i in 1 2 3; do client "hw-test-c$s-$i" "$i" --speed "$speed" --out "/out/s$s-$i.csv"; done
  # Mid-replay: all three sessions open and in a snapshot (the walks take
  # 15 s at this speed).
  local logs opened=0
  for _ in $(seq 100); do
    logs=$(podman logs "hw-test-s$s" 2>&1)
    opened=$(grep -c "event=session_opened" <<<"$logs" || true)
    [ "$opened" -ge 3 ] && break
    sleep 0.1
  done
  [ "$opened" -ge 3 ] || fail "scenario $s: the clients did not open their sessions"
  sleep $((snapshot_s + 3))
  if [ "$how" = kill ]; then
    podman kill -s KILL "hw-test-s$s" >/dev/null 2>>"$tmp/podman.log"
  else
    podman stop -t 30 "hw-test-s$s" >/dev/null 2>>"$tmp/podman.log"
    logs_have "hw-test-s$s" "event=stopped" || fail "scenario $s: no clean stop"
  fi
  local down=$(date +%s.%N)
  podman rm -f -v "hw-test-s$s" >/dev/null 2>>"$tmp/podman.log"
  start_server "hw-test-s$s-b" "hw-test-state$s" --snapshot_interval_s "$snapshot_s"
  for _ in $(seq 100); do
    logs_have "hw-test-s$s-b" "event=listening" && break
    sleep 0.1
  done
  logs_have "hw-test-s$s-b" "event=sessions_restored sessions=3" ||
    { podman logs "hw-test-s$s-b" | tail; fail "scenario $s: sessions not restored"; }
  say "scenario $s: server down for $(/usr/bin/python3 -c "import time; print(f'{time.time() - $down:.1f}')") s before the new one started"
  local resent=0
  for i in 1 2 3; do
    wait_client "hw-test-c$s-$i"
    local line
    line=$(podman logs "hw-test-c$s-$i" 2>&1 | grep "updates from" || true)
    grep -q "([1-9][0-9]* reconnects" <<<"$line" || fail "scenario $s: client $i never reconnected: $line"
    local r
    r=$(sed -n 's/.*reconnects, \([0-9]*\) batches resent.*/\1/p' <<<"$line")
    resent=$((resent + r))
    same_track "$tmp/out/s$s-$i.csv" "$tmp/ref$i.csv" ||
      fail "scenario $s: walk $i after the restart differs from the uninterrupted run"
  done
  if [ "$how" = kill ]; then
    # Lost: what was acknowledged after the last snapshot, at most a snapshot
    # interval (plus the snapshot's own time) of each client's batches; the
    # clients resent it from their logs, so the tracks are still whole.
    local bound=$((3 * speed * (snapshot_s + 1)))
    say "scenario 2: SIGKILL lost $resent acknowledged batches (of 3 clients, bound $bound), all resent; tracks identical to the uninterrupted run"
    [ "$resent" -le "$bound" ] || fail "scenario 2: lost more than a snapshot interval"
  else
    say "scenario 3: SIGTERM lost $resent batches; tracks identical to the uninterrupted run"
    [ "$resent" -eq 0 ] || fail "scenario 3: a graceful restart lost acknowledged batches"
  fi
  podman rm -f -v -t 10 "hw-test-s$s-b" >/dev/null 2>>"$tmp/podman.log"
}
timed "scenario 2 (SIGKILL and restart)" restart_midway 2 kill
timed "scenario 3 (SIGTERM and restart)" restart_midway 3 stop

# --- 4: health ---------------------------------------------------------------
scenario_health() {
  port=$(free_port)
  new_volume hw-test-state4
  local t0=$(date +%s.%N)
  start_server hw-test-s4 hw-test-state4
  wait_healthy hw-test-s4 30
  say "scenario 4: healthy $(/usr/bin/python3 -c "import time; print(f'{time.time() - $t0:.1f}')") s after start"
  # Wedged: the server process frozen (SIGSTOP from the host).
  local pid
  pid=$(podman inspect -f '{{.State.Pid}}' hw-test-s4)
  kill -STOP "$pid"
  local t1=$(date +%s.%N) status
  # The image's health check: failures count once its start period is over,
  # and three in a row make it unhealthy.
  for _ in $(seq 20); do
    ! podman healthcheck run hw-test-s4 >/dev/null 2>&1 ||
      fail "scenario 4: a wedged server passes the health check"
    status=$(podman inspect -f '{{.State.Health.Status}}' hw-test-s4)
    [ "$status" = unhealthy ] && break
  done
  [ "$status" = unhealthy ] || fail "scenario 4: a wedged server is not marked unhealthy ($status)"
  say "scenario 4: unhealthy $(/usr/bin/python3 -c "import time; print(f'{time.time() - $t1:.1f}')") s after the server froze"
  kill -CONT "$pid"
  wait_healthy hw-test-s4 15
  [ "$(podman inspect -f '{{.State.Health.Status}}' hw-test-s4)" = healthy ] ||
    fail "scenario 4: not healthy again after it recovered"
  # Gone: the probe (from a client container) finds nothing to talk to.
  podman stop -t 10 hw-test-s4 >/dev/null 2>>"$tmp/podman.log"
  containers+=(hw-test-probe)
  ! podman run --name hw-test-probe --network host --no-healthcheck "$image" \
    headway health --server "127.0.0.1:$port" --insecure --timeout-s 2 >"$tmp/probe.out" 2>&1 ||
    fail "scenario 4: a stopped server passes the health probe"
  grep -q unreachable "$tmp/probe.out" || fail "scenario 4: the probe says why"
  say "scenario 4: healthy, unhealthy when frozen, healthy again, unreachable when gone"
}
timed "scenario 4 (health)" scenario_health

# --- 5: a wrong token, another user with the same session id ----------------
scenario_refused() {
  port=$(free_port)
  new_volume hw-test-state5
  start_server hw-test-s5 hw-test-state5
  wait_healthy hw-test-s5 30
  # u1 streams walk 1 (300 s) in real time; meanwhile a wrong token is
  # refused, and bob opens the same session id (max speed, a few seconds).
  client hw-test-c5-1 1 --speed 1 --out /out/s5-1.csv
  for _ in $(seq 50); do
    logs_have hw-test-s5 "event=session_opened user=u1" && break
    sleep 0.1
  done
  containers+=(hw-test-c5-wrong hw-test-c5-bob)
  ! podman run --name hw-test-c5-wrong --network host --no-healthcheck -v "$tmp/logs:/logs:ro" "$image" \
    headway replay --server "127.0.0.1:$port" --insecure --token not-a-token \
    --log /logs/walk2.hwlog --out /tmp/x.csv >"$tmp/wrong.out" 2>&1 ||
    fail "scenario 5: a wrong token is accepted"
  grep -q "unknown bearer token" "$tmp/wrong.out" || { cat "$tmp/wrong.out"; fail "scenario 5: wrong-token message"; }
  # Session ids are per user: bob's "walk-1" is his own session, and u1's
  # stream of the same id is neither taken over nor disturbed.
  podman run --name hw-test-c5-bob --network host --no-healthcheck -v "$tmp/logs:/logs:ro" "$image" \
    headway replay --server "127.0.0.1:$port" --insecure --token tok-bob --session walk-1 \
    --log /logs/walk2.hwlog --out /tmp/x.csv >"$tmp/bob.out" 2>&1 ||
    { cat "$tmp/bob.out"; fail "scenario 5: bob cannot open his own walk-1"; }
  logs_have hw-test-s5 "event=session_opened user=bob session=walk-1" ||
    fail "scenario 5: bob's walk-1 is a new session of his"
  ! logs_have hw-test-s5 "event=session_taken_over" || fail "scenario 5: a stream was taken over"
  [ "$(podman inspect -f '{{.State.Running}}' hw-test-c5-1)" = true ] ||
    fail "scenario 5: u1's replay was disturbed"
  say "scenario 5: wrong token UNAUTHENTICATED, another user's id is that user's own session, the owner's stream unharmed"
}
timed "scenario 5 (refusals)" scenario_refused

say "all scenarios passed in $(($(date +%s) - suite_start)) s"
