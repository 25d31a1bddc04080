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
infra=${HEADWAY_INFRA_IMAGE:-localhost/headway-infra:test}
build_infra_image() {
  podman build -q --format docker -f docker/infra.Dockerfile \
    --build-arg BASE_IMAGE=localhost/debian:bookworm -t "$infra" . >"$tmp/build-infra.log" 2>&1 ||
    { tail -30 "$tmp/build-infra.log"; fail "podman build (infra)"; }
}
timed "infra image build (redis, nginx)" build_infra_image

# --- walks and the reference run without containers --------------------------
# u1-u3 and bob for scenarios 1-5; the scaled ones give every walk a user
# of its own per scenario (a user's next session starts from what the last
# one learnt, so a reused user would not give the reference track).
{
  printf 'tok-u1 u1\ntok-u2 u2\ntok-u3 u3\ntok-bob bob\ntok-ops ops operator\n'
  for p in ref s k r o x m; do
    for i in $(seq 30); do echo "tok-$p$i $p$i"; done
  done
} >"$tmp/tokens"
chmod 644 "$tmp/tokens"
mkdir -m 777 "$tmp/logs" "$tmp/out"
for i in 1 2 3; do
  "$bin/client/headway" sim --seed "$((10 + i))" --duration 300 --out "$tmp/logs/walk$i.hwlog" \
    >/dev/null
done
# Shorter walks for the scaled scenarios, one user each.
for i in $(seq 30); do
  "$bin/client/headway" sim --seed "$((100 + i))" --duration 120 --out "$tmp/logs/sw$i.hwlog" \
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
  for i in $(seq 30); do
    "$bin/client/headway" replay --server "127.0.0.1:$port" --insecure --token "tok-ref$i" \
      --log "$tmp/logs/sw$i.hwlog" --session "sw-$i" --out "$tmp/sref$i.csv" >/dev/null &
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

# --- 6-10: three replicas sharing Redis, behind nginx -------------------------
# Everything on loopback ports of its own; the balancer's config is the
# shipped docker/nginx.conf with these addresses put in.
redis_port=$(free_port)
nginx_port=$(free_port)
declare -A rport mport
for n in 1 2 3; do
  rport[$n]=$(free_port)
  mport[$n]=$(free_port)
done
lease_ttl_s=3
start_redis() {
  containers+=(hw-test-redis)
  podman run -d --name hw-test-redis --network host --no-healthcheck --user redis "$infra" \
    redis-server --port "$redis_port" --bind 127.0.0.1 --save "" --appendonly no \
    >/dev/null 2>>"$tmp/podman.log"
  for _ in $(seq 100); do
    [ "$(podman exec hw-test-redis redis-cli -p "$redis_port" ping 2>/dev/null)" = PONG ] && return
    sleep 0.1
  done
  fail "redis did not start"
}
start_replica() {  # N: replica N on ${rport[N]}, metrics on ${mport[N]}
  local n=$1
  port=${rport[$n]}
  new_volume "hw-test-rstate$n"
  start_server "hw-test-r$n" "hw-test-rstate$n" --state_dir= \
    --store "redis://127.0.0.1:$redis_port" --replica_id "r$n" --lease_ttl_s "$lease_ttl_s" \
    --snapshot_interval_s 1 --shutdown_grace_s 1 --http_listen "127.0.0.1:${mport[$n]}"
  wait_healthy "hw-test-r$n" 30
}
metric() {  # N NAME: a sample of replica N's /metrics
  /usr/bin/python3 - "${mport[$1]}" "$2" <<'PY'
import sys, urllib.request
page = urllib.request.urlopen(f"http://127.0.0.1:{sys.argv[1]}/metrics", timeout=3).read().decode()
print(next((l.split()[1] for l in page.splitlines() if l.startswith(sys.argv[2] + " ")), "-1"))
PY
}
# clients NAME PREFIX SPEED I...: one container replays walks I... through
# nginx at once, user PREFIX<I>, and leaves <NAME>-<I>.{csv,log,rc} in out/.
clients() {
  local name=$1 prefix=$2 speed=$3
  shift 3
  local script=""
  for i in "$@"; do
    script+="(headway replay --server 127.0.0.1:$nginx_port --insecure --token tok-$prefix$i"
    script+=" --log /logs/sw$i.hwlog --session sw-$i --speed $speed --out /out/$name-$i.csv"
    script+=" >/out/$name-$i.log 2>&1; echo \$? >/out/$name-$i.rc) & "
  done
  containers+=("$name")
  podman run -d --name "$name" --network host --no-healthcheck -v "$tmp/logs:/logs:ro" \
    -v "$tmp/out:/out" --entrypoint /bin/sh "$image" -c "$script wait" >/dev/null \
    2>>"$tmp/podman.log"
}
# check_clients NAME I...: every replay exited 0 with the reference track;
# sets resent (sum) and reconnected (how many reconnected).
check_clients() {
  local name=$1
  shift
  podman wait "$name" >/dev/null
  resent=0 reconnected=0
  for i in "$@"; do
    [ "$(cat "$tmp/out/$name-$i.rc" 2>/dev/null)" = 0 ] ||
      { tail -3 "$tmp/out/$name-$i.log"; fail "$name: walk $i's replay failed"; }
    same_track "$tmp/out/$name-$i.csv" "$tmp/sref$i.csv" ||
      fail "$name: walk $i differs from the single-server run"
    local line r c
    line=$(grep "updates from" "$tmp/out/$name-$i.log" || true)
    c=$(sed -n 's/.*(\([0-9]*\) reconnects.*/\1/p' <<<"$line")
    r=$(sed -n 's/.*reconnects, \([0-9]*\) batches resent.*/\1/p' <<<"$line")
    resent=$((resent + ${r:-0}))
    [ "${c:-0}" -gt 0 ] && reconnected=$((reconnected + 1))
  done
  return 0
}

scaled_up() {
  sed -e "s/headwayd-1:50051/127.0.0.1:${rport[1]}/" -e "s/headwayd-2:50051/127.0.0.1:${rport[2]}/" \
    -e "s/headwayd-3:50051/127.0.0.1:${rport[3]}/" -e "s/listen 50051 http2/listen $nginx_port http2/" \
    docker/nginx.conf >"$tmp/nginx.conf"
  chmod 644 "$tmp/nginx.conf"
  start_redis
  for n in 1 2 3; do start_replica "$n"; done
  containers+=(hw-test-nginx)
  podman run -d --name hw-test-nginx --network host --no-healthcheck \
    -v "$tmp/nginx.conf:/etc/headway/nginx.conf:ro" "$infra" \
    nginx -c /etc/headway/nginx.conf -g 'daemon off;' >/dev/null 2>>"$tmp/podman.log"
  for _ in $(seq 50); do
    /usr/bin/python3 -c "import socket; socket.create_connection(('127.0.0.1', $nginx_port), 1)" \
      2>/dev/null && return
    sleep 0.1
  done
  podman logs hw-test-nginx | tail
  fail "nginx did not start"
}
timed "scaled deployment up (redis, 3 replicas, nginx)" scaled_up

scenario_spread() {
  clients hw-test-c6 s max $(seq 30)
  check_clients hw-test-c6 $(seq 30)
  local counts=""
  for n in 1 2 3; do
    local opened
    opened=$(metric "$n" headway_store_leases_acquired_total)
    [ "${opened%.*}" -ge 1 ] || fail "scenario 6: replica $n held no session"
    counts+=" r$n=${opened%.*}"
  done
  say "scenario 6: 30 walks through nginx, sessions per replica:$counts; every track identical to the single-server run"
}
timed "scenario 6 (30 walks over 3 replicas)" scenario_spread

# The replica with the most streams now.
busiest() {
  local best=1 most=-1
  for n in 1 2 3; do
    local s
    s=$(metric "$n" headway_streams)
    [ "${s%.*}" -gt "$most" ] && { most=${s%.*}; best=$n; }
  done
  echo "$best"
}
scenario_failover() {
  local speed=10
  clients hw-test-c7 k "$speed" $(seq 6)
  sleep 4
  local victim t0
  victim=$(busiest)
  t0=$(date +%s.%N)
  podman kill -s KILL "hw-test-r$victim" >/dev/null 2>>"$tmp/podman.log"
  check_clients hw-test-c7 $(seq 6)
  [ "$reconnected" -ge 1 ] || fail "scenario 7: no client was on the killed replica"
  # Lost at most what was acknowledged after the victim's last snapshot
  # (1 s, plus the round's own time) per client; all of it resent.
  local bound=$((reconnected * speed * 2))
  say "scenario 7: kill -9 of replica $victim: $reconnected clients resumed elsewhere, $resent acknowledged batches resent (bound $bound), none lost; tracks identical; done $(/usr/bin/python3 -c "import time; print(f'{time.time() - $t0:.1f}')") s after the kill"
  [ "$resent" -le "$bound" ] || fail "scenario 7: more resent than a snapshot interval"
  podman rm -f -v "hw-test-r$victim" >/dev/null 2>>"$tmp/podman.log"
  start_replica "$victim"
}
timed "scenario 7 (kill -9 of a replica)" scenario_failover

scenario_rolling() {
  clients hw-test-c8 r 4 $(seq 6)
  sleep 3
  for n in 1 2 3; do
    podman stop -t 30 "hw-test-r$n" >/dev/null 2>>"$tmp/podman.log"
    logs_have "hw-test-r$n" "event=stopped" || fail "scenario 8: replica $n did not stop cleanly"
    podman rm -f -v "hw-test-r$n" >/dev/null 2>>"$tmp/podman.log"
    start_replica "$n"
  done
  check_clients hw-test-c8 $(seq 6)
  [ "$reconnected" -ge 1 ] || fail "scenario 8: no client was moved"
  say "scenario 8: rolling SIGTERM of 3 replicas: $reconnected clients moved, $resent batches resent; tracks identical"
  [ "$resent" -eq 0 ] || fail "scenario 8: a graceful restart lost acknowledged batches"
}
timed "scenario 8 (rolling restart)" scenario_rolling

store_health() {  # N: the exit code of the store's health check on replica N
  "$bin/client/headway" health --server "127.0.0.1:${rport[$1]}" --insecure \
    --service headway.store --timeout-s 2 >/dev/null 2>&1
}
scenario_redis_outage() {
  clients hw-test-c9 o 4 $(seq 6)
  sleep 3
  podman rm -f -t 0 hw-test-redis >/dev/null 2>>"$tmp/podman.log"
  local t0=$(date +%s) down=0
  for _ in $(seq 50); do
    store_health 1 || { down=1; break; }
    sleep 0.2
  done
  [ "$down" = 1 ] || fail "scenario 9: the store's health did not say it was down"
  "$bin/client/headway" health --server "127.0.0.1:${rport[1]}" --insecure --timeout-s 2 \
    >/dev/null || fail "scenario 9: the server as a whole must stay SERVING"
  sleep $((10 - ($(date +%s) - t0)))
  start_redis  # empty: what it held before is gone too
  local up=0 keys=0
  for _ in $(seq 100); do
    store_health 1 && store_health 2 && store_health 3 && { up=1; break; }
    sleep 0.2
  done
  [ "$up" = 1 ] || fail "scenario 9: the store's health did not recover"
  for _ in $(seq 50); do
    keys=$(podman exec hw-test-redis redis-cli -p "$redis_port" --scan --pattern 'headway:session:*' | wc -l)
    [ "$keys" -ge 6 ] && break
    sleep 0.2
  done
  [ "$keys" -ge 6 ] || fail "scenario 9: snapshots did not resume ($keys sessions in the store)"
  check_clients hw-test-c9 $(seq 6)
  say "scenario 9: redis down 10 s mid-walk: health said so and recovered, $keys sessions snapshotted again, $reconnected clients reconnected, $resent resent; tracks identical"
}
timed "scenario 9 (redis stopped 10 s)" scenario_redis_outage

scenario_race() {
  /usr/bin/python3 tests/container/race.py "127.0.0.1:${rport[1]}" "127.0.0.1:${rport[2]}" \
    tok-x1 "$tmp/logs/sw1.hwlog" "$tmp/sref1.csv" >"$tmp/race.out" 2>&1 ||
    { cat "$tmp/race.out"; fail "scenario 10"; }
  say "scenario 10: $(tail -1 "$tmp/race.out")"
}
timed "scenario 10 (two replicas race for a session)" scenario_race

# The live map on the scaled deployment: each replica's page (a real
# browser on the host) shows its own sessions and names its replica.
scenario_live_map() {
  clients hw-test-c11 m 2 $(seq 6)
  /usr/bin/python3 tests/container/live_map_replicas.py tok-ops \
    "$(for i in $(seq 6); do printf 'm%d/sw-%d,' "$i" "$i"; done | sed 's/,$//')" \
    "r1=${mport[1]}" "r2=${mport[2]}" "r3=${mport[3]}" >"$tmp/live-map.out" 2>&1 ||
    { cat "$tmp/live-map.out"; fail "scenario 11"; }
  check_clients hw-test-c11 $(seq 6)
  say "scenario 11: $(tail -1 "$tmp/live-map.out"); tracks identical"
}
timed "scenario 11 (the live map on 3 replicas)" scenario_live_map

say "all scenarios passed in $(($(date +%s) - suite_start)) s"
