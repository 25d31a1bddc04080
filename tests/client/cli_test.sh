#!/usr/bin/env bash
# End-to-end checks of the headway and headwayd binaries.
set -euo pipefail
headway=$1
headwayd=$2
tmp=$(mktemp -d)
pid=
# A failed check must not leave a headwayd behind.
trap 'if [ -n "$pid" ]; then kill "$pid" 2>/dev/null || true; fi; rm -rf "$tmp"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }
# Waits up to 30 s for headwayd's "listening" line in $tmp/log; a server
# that never gets there fails the test with its log (a busy machine can be
# slow, and a bare timeout said nothing about why).
wait_listening() {
  for _ in $(seq 300); do grep -q "event=listening" "$tmp/log" 2>/dev/null && return 0; sleep 0.1; done
  cat "$tmp/log" >&2 || true
  fail "headwayd did not report listening within 30 s ($1)"
}

# Help and usage errors.
"$headway" --help | grep -q "bench-accuracy" || fail "top-level help lists commands"
"$headway" sim --help | grep -q -- "--seed" || fail "sim --help lists flags"
set +e
"$headway" frobnicate 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "unknown command 'frobnicate'" "$tmp/err" || fail "unknown command exits 2"
set +e
"$headway" sim --out "$tmp/x.hwlog" --bogus 1 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "unknown flag --bogus" "$tmp/err" || fail "unknown flag exits 2"
set +e
"$headway" sim --out "$tmp/x.hwlog" --modes "handheld,flying" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "unknown mode 'flying'" "$tmp/err" || fail "bad mode exits 2"

# tune-steps: both folders are required, and must be step data sets.
set +e
"$headway" tune-steps --data-dir "$tmp/nowhere" --eval-dir "$tmp" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "nowhere: not a directory" "$tmp/err" || fail "tune-steps names a missing folder"
set +e
"$headway" tune-steps --data-dir "$tmp" --eval-dir "$tmp" --lowpass-hz 2,fast 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "'fast' is not a cut-off" "$tmp/err" || fail "tune-steps bad --lowpass-hz exits 2"
set +e
"$headway" tune-steps --data-dir "$tmp" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "eval-dir" "$tmp/err" || fail "tune-steps needs --eval-dir"

# sim -> hwlog -> convert round trip, deterministic.
"$headway" sim --out "$tmp/a.hwlog" --duration 30 --seed 5 --truth-csv "$tmp/a.csv" --steps-csv "$tmp/s.csv" >/dev/null
[ "$(wc -l <"$tmp/s.csv")" -gt 30 ] || fail "steps CSV has the steps"
"$headway" sim --out "$tmp/b.hwlog" --duration 30 --seed 5 >/dev/null
cmp -s "$tmp/a.hwlog" "$tmp/b.hwlog" || fail "same seed gives the same log"
[ "$(wc -l <"$tmp/a.csv")" -gt 2900 ] || fail "truth CSV has ~100 Hz rows"
"$headway" convert --log "$tmp/a.hwlog" --out "$tmp/c.hwlog" | grep -q "IMU samples" || fail "convert hwlog"
set +e
"$headway" convert --log "$tmp/missing.txt" --out "$tmp/d.hwlog" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "missing.txt: no such file" "$tmp/err" || fail "missing input is reported"

# locate: a simulated walk (with its phone's calibration capture) positioned
# offline; the track CSV has a row per step and the truth gives errors.
"$headway" sim --out "$tmp/walk.hwlog" --duration 90 --seed 2 --modes handheld \
  --calib-out "$tmp/calib.hwlog" >/dev/null
"$headway" calib mag --log "$tmp/calib.hwlog" | grep -q "variance reduction" || fail "calib mag reads the sim capture"
"$headway" locate --map office --log "$tmp/walk.hwlog" --calib-log "$tmp/calib.hwlog" \
  --out "$tmp/track.csv" >"$tmp/locate.out" || fail "locate runs"
head -1 "$tmp/track.csv" | grep -q "^t_s,x_m,y_m,floor,heading_deg,radius67_m,mode,n_particles$" \
  || fail "track CSV header"
[ "$(wc -l <"$tmp/track.csv")" -gt 100 ] || fail "track CSV has a row per step"
grep -q "error at .* truth points: p50" "$tmp/locate.out" || fail "locate reports errors against truth"
p67=$(sed -n 's/.*p67 \([0-9.]*\) m.*/\1/p' "$tmp/locate.out")
awk -v e="$p67" 'BEGIN { exit !(e < 3.0) }' || fail "locate mpf p67 $p67 m < 3 m on a handheld walk"
"$headway" locate --map office --log "$tmp/walk.hwlog" --filter pdr --out "$tmp/pdr.csv" >/dev/null \
  || fail "locate --filter pdr"
set +e
"$headway" locate --map office --log "$tmp/walk.hwlog" --filter ekf --out "$tmp/x.csv" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "mpf, opf, kf or pdr" "$tmp/err" || fail "bad --filter exits 2"
set +e
"$headway" locate --map "$tmp/none.yaml" --log "$tmp/walk.hwlog" --out "$tmp/x.csv" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "none.yaml" "$tmp/err" || fail "missing map is reported"

# The sim suite's mode changes are 'straight' or 'anywhere'.
set +e
"$headway" bench-accuracy --suite sim --seeds 1 --mode-changes sideways --json "$tmp/x.json" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "(--mode-changes) must be 'straight' or 'anywhere', not 'sideways'" "$tmp/err" ||
  fail "bench-accuracy names a bad --mode-changes"
# bench-accuracy on a short simulated suite writes JSON and plots.
"$headway" bench-accuracy --suite sim --seeds 1 --duration 30 --json "$tmp/sim.json" --plots "$tmp/plots" >/dev/null
grep -q '"suite": "sim"' "$tmp/sim.json" || fail "suite key in JSON"
[ -s "$tmp/plots/sim_seed1_truth.png" ] || fail "plot written"

# dsp and calib.
[ "$("$headway" dsp ellipord)" = "12" ] || fail "ellipord picks 12 for the paper's spec"
"$headway" dsp ellip --order 12 --band 1 2 --json | grep -q '"sos"' || fail "dsp ellip --json"
set +e
"$headway" dsp ellip --band 1 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "needs two numbers" "$tmp/err" || fail "--band needs two numbers"
set +e
"$headway" calib mag --log "$tmp/a.hwlog" 2>"$tmp/err"; rc=$?
set -e
# A walk is not a rotation capture: either it fits or it explains itself.
[ $rc -eq 0 ] || grep -q "headway calib mag:" "$tmp/err" || fail "calib mag explains failures"

# headwayd refuses to start without TLS unless --insecure is explicit.
set +e
"$headwayd" --listen 127.0.0.1:0 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] && grep -q "no TLS configured" "$tmp/err" || fail "headwayd requires TLS or --insecure"
rm -f "$tmp/log"  # wait_listening must not read the last server's log
"$headwayd" --insecure --listen 127.0.0.1:0 >"$tmp/log" 2>&1 &
pid=$!
wait_listening "server 1"
grep -q "level=warning event=insecure" "$tmp/log" || fail "insecure mode warns"
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"

# A separate headwayd process with a tokens file; headway replay streams the
# simulated walk through it and gets the same track as locate on the same
# raw samples (differences only from the proto's float samples).
printf '# token user\ntok-alice alice\n' >"$tmp/tokens"
rm -f "$tmp/log"  # wait_listening must not read the last server's log
"$headwayd" --insecure --listen 127.0.0.1:0 --tokens "$tmp/tokens" --stats_interval_s 1 \
  >"$tmp/log" 2>&1 &
pid=$!
wait_listening "server 2"
port=$(sed -n 's/.*event=listening .*port=\([0-9]*\).*/\1/p' "$tmp/log")
[ -n "$port" ] || fail "headwayd reports its port"
"$headway" replay --server "127.0.0.1:$port" --insecure --token tok-alice --log "$tmp/walk.hwlog" \
  --out "$tmp/replayed.csv" >"$tmp/replay.out" || fail "replay through headwayd"
grep -q "error at .* truth points" "$tmp/replay.out" || fail "replay reports errors against truth"
[ "$(wc -l <"$tmp/replayed.csv")" -eq "$(wc -l <"$tmp/pdr.csv")" ] || fail "replay: a row per step"
set +e
"$headway" replay --server "127.0.0.1:$port" --insecure --token wrong --log "$tmp/walk.hwlog" \
  --out "$tmp/x.csv" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "unknown bearer token" "$tmp/err" || fail "a wrong token is refused"
grep -q "level=warning event=stream_refused .*code=16" "$tmp/log" || fail "headwayd logs refusals"
"$headway" health --server "127.0.0.1:$port" --insecure >"$tmp/health.out" ||
  fail "headway health: a running headwayd is SERVING"
grep -q "SERVING" "$tmp/health.out" || fail "headway health prints the status"
# The load generator, both reply modes (a read per due reply, or always one).
for mode in "" --step-updates; do
  "$headway" load --server "127.0.0.1:$port" --token tok-alice --users 20 --duration 3 --ramp 1 \
    $mode >"$tmp/load.out" || fail "headway load $mode holds 20 users"
  grep -q "^users 20, 3 s each: [1-9][0-9]* batches acknowledged, [1-9][0-9]* updates, 0 errors" \
    "$tmp/load.out" || fail "headway load $mode: batches and updates acknowledged"
  grep -q "batches due but never acknowledged: 0" "$tmp/load.out" || fail "headway load $mode: every due batch"
done
# Two driver threads over two connections; then streams the server refuses
# (an unknown token): every one counted as an error, and the tool ends, 1.
"$headway" load --server "127.0.0.1:$port" --token tok-alice --users 20 --duration 3 --ramp 1 \
  --threads 2 --connections 2 --server-pid $pid >"$tmp/load.out" ||
  fail "headway load --threads 2 holds 20 users"
# The server's memory is read while the users stream, not after they closed.
grep -Eq "RSS [0-9]+ -> [0-9]+ MiB at its peak while streaming \([0-9]+ MiB after\), -?[0-9.]+ KiB per session" \
  "$tmp/load.out" || fail "headway load --server-pid: the server's peak memory while streaming"
grep -q "^users 20, 3 s each: [1-9][0-9]* batches acknowledged, [1-9][0-9]* updates, 0 errors" "$tmp/load.out" ||
  fail "headway load --threads 2: batches acknowledged"
set +e
timeout 20 "$headway" load --server "127.0.0.1:$port" --token nobody --users 5 --duration 2 \
  --ramp 1 >"$tmp/load.out" 2>"$tmp/load.err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "0 batches acknowledged, 0 updates, 5 errors" "$tmp/load.out" &&
  grep -q "first error: .*token" "$tmp/load.err" && grep -q "held in real time: no" "$tmp/load.out" ||
  fail "headway load: refused streams are errors, not a hang (rc $rc)"
# A server that accepts connections and never answers: after --grace-s the
# streams are cancelled and counted.
/usr/bin/python3 -c '
import socket, sys
s = socket.socket(); s.bind(("127.0.0.1", 0)); s.listen(16)
print(s.getsockname()[1], flush=True)
held = []
while True: held.append(s.accept()[0])' >"$tmp/silent.port" &
silent=$!
for _ in $(seq 50); do [ -s "$tmp/silent.port" ] && break; sleep 0.1; done
set +e
timeout 20 "$headway" load --server "127.0.0.1:$(cat "$tmp/silent.port")" --users 3 --duration 1 \
  --ramp 0 --grace-s 1 >"$tmp/load.out" 2>"$tmp/load.err"; rc=$?
set -e
kill $silent
[ $rc -eq 1 ] && grep -q "0 batches acknowledged, 0 updates, 3 errors" "$tmp/load.out" &&
  grep -q "had not ended 1 s after the run, cancelled: 3" "$tmp/load.out" ||
  fail "headway load: a server that never answers is cancelled after --grace-s (rc $rc)"
grep -q "event=session_opened user=alice" "$tmp/log" || fail "headwayd logs sessions"
for _ in $(seq 100); do grep -q "event=stats sessions=" "$tmp/log" && break; sleep 0.1; done
grep -q "^ts=[0-9T:.-]*Z level=info event=stats sessions=.* samples_per_s=.* batch_ms_p99=" "$tmp/log" || fail "headwayd logs stats"
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"
set +e
"$headway" health --server "127.0.0.1:$port" --insecure --timeout-s 1 >"$tmp/health.out"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "unreachable" "$tmp/health.out" || fail "headway health: a stopped server"

# TLS: a self-signed certificate for localhost; the client trusts it
# explicitly, and a client that does not is refused.
openssl req -x509 -newkey rsa:2048 -nodes -days 1 -subj /CN=localhost \
  -addext "subjectAltName=DNS:localhost,IP:127.0.0.1" \
  -keyout "$tmp/key.pem" -out "$tmp/cert.pem" 2>/dev/null || fail "openssl makes a test certificate"
rm -f "$tmp/log"  # wait_listening must not read the last server's log
"$headwayd" --listen 127.0.0.1:0 --tls_cert "$tmp/cert.pem" --tls_key "$tmp/key.pem" \
  --tokens "$tmp/tokens" >"$tmp/log" 2>&1 &
pid=$!
wait_listening "TLS"
port=$(sed -n 's/.*event=listening .*port=\([0-9]*\).*/\1/p' "$tmp/log")
grep -q "level=warning event=insecure" "$tmp/log" && fail "TLS mode does not warn about plaintext"
"$headway" replay --server "localhost:$port" --tls-ca "$tmp/cert.pem" --token tok-alice \
  --log "$tmp/walk.hwlog" --session tls-1 --out "$tmp/tls.csv" >/dev/null || fail "replay over TLS"
[ "$(wc -l <"$tmp/tls.csv")" -gt 100 ] || fail "replay over TLS gets the track"
set +e
"$headway" replay --server "localhost:$port" --token tok-alice --log "$tmp/walk.hwlog" \
  --session tls-2 --out "$tmp/x.csv" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] || fail "a client that does not trust the certificate is refused"
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"
grep -q "event=shutting_down" "$tmp/log" || fail "headwayd drains on SIGTERM"

# The options file: the flags' names, command-line flags win, and a bad
# value or field is named with its file and line.
printf '# headwayd options\nmax_sessions = 7\nfilter = "pdr"\n' >"$tmp/ok.options"
rm -f "$tmp/log"  # wait_listening must not read the last server's log
"$headwayd" --insecure --listen 127.0.0.1:0 --options "$tmp/ok.options" --filter kf \
  >"$tmp/log" 2>&1 &
pid=$!
wait_listening "server 4"
grep -q "event=listening .*filter=kf" "$tmp/log" || fail "the command line wins over the options file"
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"
expect_options_error() {  # file text, expected message
  printf "$1" >"$tmp/bad.options"
  set +e
  "$headwayd" --insecure --listen 127.0.0.1:0 --options "$tmp/bad.options" 2>"$tmp/err" >/dev/null
  rc=$?
  set -e
  [ $rc -eq 2 ] && grep -qF -- "$2" "$tmp/err" || { cat "$tmp/err"; fail "options file: $2"; }
}
expect_options_error 'workers = 2\nmax_sessions = 0\n' "max_sessions: must be >= 1, got 0 ($tmp/bad.options:2)"
expect_options_error 'idle_timeout_s = soon\n' "$tmp/bad.options:1: idle_timeout_s:"
expect_options_error 'max_session = 5\n' "$tmp/bad.options:1: unknown option 'max_session'"
expect_options_error 'filter = mpf\nfilter = kf\n' "$tmp/bad.options:2: filter: given twice"
expect_options_error 'filter mpf\n' "$tmp/bad.options:1: expected 'name = value'"
expect_options_error 'filter = ukf\n' "filter: must be mpf, opf, kf or pdr, got 'ukf'"
expect_options_error 'keepalive_time_s = 0\n' "keepalive_time_s: must be within [0.001, 86400] s, got 0"
expect_options_error 'store = redis//h:1\n' "store: 'redis//h:1' is not a redis:// address"
expect_options_error 'store = redis://h:1\nstate_dir = /tmp/x\n' "--store and --state_dir are exclusive"
expect_options_error 'store = redis://h:1\nlease_ttl_s = 0.2\n' "lease_ttl_s: must be in [1, 3600] seconds, got 0.2"
expect_options_error 'http_listen = nowhere\n' "http_listen: 'nowhere' is not HOST:PORT"

# Out of descriptors: 120 silent sockets against a limit of 64 made gRPC's
# accept fail, after which it never accepted again (grpc/grpc#16058). The
# handshake timeout closes them and headwayd listens again.
rm -f "$tmp/log"  # wait_listening must not read the last server's log
(ulimit -n 64; exec "$headwayd" --insecure --listen 127.0.0.1:0 --handshake_timeout_s 1 \
  --stats_interval_s 0 >"$tmp/log" 2>&1) &
pid=$!
wait_listening "server 5"
port=$(sed -n 's/.*event=listening .*port=\([0-9]*\).*/\1/p' "$tmp/log")
grep -q "fd_limit=64" "$tmp/log" || fail "headwayd reports its descriptor limit"
/usr/bin/python3 - "$port" <<'PY'
import socket, sys, time
socks = []
for _ in range(120):
    s = socket.socket()
    s.settimeout(2)
    try:
        s.connect(("127.0.0.1", int(sys.argv[1])))
    except OSError:
        break
    socks.append(s)
time.sleep(3)
for s in socks:
    s.close()
PY
grep -q "event=listener_failed" "$tmp/log" || fail "the failed accept is seen"
for _ in $(seq 300); do grep -q "event=listening_again" "$tmp/log" && break; sleep 0.1; done
"$headway" health --server "127.0.0.1:$port" --insecure | grep -q SERVING ||
  { cat "$tmp/log"; fail "headwayd accepts again after running out of descriptors"; }
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"
# radiomap: a survey walk in ILC's format (waypoints and Wi-Fi lines with
# their last-seen times) becomes a radio map that headwayd serves beside the
# map descriptor.
mkdir -p "$tmp/floor/path_data_files" "$tmp/maps"
/usr/bin/python3 - "$tmp/floor/path_data_files/walk.txt" <<'PY'
import math, sys
t0 = 1574559495000
with open(sys.argv[1], "w") as f:
    f.write("#\tstartTime:%d\n" % t0)
    for i in range(11):  # a waypoint every 5 s along y = 20, x = 5 ... 55
        f.write("%d\tTYPE_WAYPOINT\t%f\t20.0\n" % (t0 + 5000 * i, 5.0 + 5 * i))
    for k in range(1, 50):  # a scan every second
        t = t0 + 1000 * k
        x = 5.0 + 50.0 * k / 50
        for ap in range(6):
            d = max(1.0, math.hypot(x - 10 * ap, 20 - (5 if ap % 2 else 35)))
            f.write("%d\tTYPE_WIFI\tnet\t02:00:00:00:00:%02d\t%d\t2412\t%d\n"
                    % (t, ap, round(-40 - 25 * math.log10(d)), t - 100))
        f.write("%d\tTYPE_WIFI\tnet\t02:00:00:00:00:99\t-60\t2412\t%d\n" % (t, t - 60000))
    for k in range(1, 98):  # an iBeacon reading every 0.5 s, four beacons in turn
        t = t0 + 500 * k
        x = 5.0 + 50.0 * k / 100
        b = k % 4
        d = max(1.0, math.hypot(x - 15 * b, 20 - 10))
        f.write("%d\tTYPE_BEACON\tFDA50693-A4E2-4FB1-AFCF-C6EB07647825\t0\t0\t-59\t%d\t%.1f\t"
                "C0:00:00:00:00:%02d\t%d\n" % (t, round(-59 - 20 * math.log10(d)), d, b, t))
PY
"$headway" radiomap build "$tmp/floor" -o "$tmp/maps/office.radio" >"$tmp/out" ||
  fail "radiomap build runs"
grep -q "wrote .*: 49 survey scans of 49 read (1 traces), 6 access points" "$tmp/out" ||
  { cat "$tmp/out"; fail "radiomap build places every scan and drops the stale access point"; }
"$headway" radiomap info "$tmp/maps/office.radio" | grep -q "49 survey scans" ||
  fail "radiomap info reads it back"
"$headway" radiomap build "$tmp/floor" -o "$tmp/ble.radio" --ble-window-s 2 >"$tmp/out" ||
  fail "radiomap build --ble-window-s runs"
# Readings every 0.5 s from 0.5 s to 48.5 s: a window closes every 2.5 s (19).
grep -q "wrote .*: 68 survey scans of 68 read (1 traces; 19 of them BLE windows), 10 access points" "$tmp/out" ||
  { cat "$tmp/out"; fail "radiomap build --ble-window-s adds the iBeacons' windows"; }
set +e
"$headway" radiomap build "$tmp/nowhere" -o "$tmp/x.radio" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "nowhere/path_data_files: no traces" "$tmp/err" || fail "radiomap build names a missing folder"
# map beacons: an IPIN survey walk (landmarks every 10 s along 60 m east,
# three iBeacons heard in turn) and the venue's list of beacon positions
# become calibrated beacons in a map.
mkdir -p "$tmp/ipin"
/usr/bin/python3 - "$tmp/ipin" <<'PY'
import math, random, sys
random.seed(7)
lat0, lon0 = 49.4613, 11.1109
def ll(x, y):
    return lat0 + y / 111320.0, lon0 + x / (111320.0 * math.cos(math.radians(lat0)))
beacons = [(10.0, 5.0), (30.0, -5.0), (50.0, 5.0)]
with open(sys.argv[1] + "/BLE_Locations.csv", "w") as f:
    f.write("bleID,Lat,Lon,floor\n")
    for i, (x, y) in enumerate(beacons):
        f.write("BLE%d,%.10f,%.10f,0\n" % ((i + 1,) + ll(x, y)))
with open(sys.argv[1] + "/trial01.txt", "w") as f:
    f.write("% LogFile written by cli_test\n")
    for k in range(7):  # a landmark every 10 s, 1 m/s east
        f.write("POSI;%.3f;%d;%.10f;%.10f;0;0\n" % ((10.0 * k, k + 1) + ll(10.0 * k, 0.0)))
    for k in range(300):  # a reading every 0.2 s, the three beacons in turn
        t = 0.2 * k
        b = k % 3
        d = max(1.0, math.hypot(t - beacons[b][0], beacons[b][1]))
        rssi = round(-62 - 21 * math.log10(d) + random.gauss(0, 2))
        f.write("BLE4;%.3f;iBeacon;C0:00:00:00:00:%02d;%d;-59;1;%d;FDA50693-A4E2-4FB1-AFCF-C6EB07647825\n"
                % (t, b, rssi, b + 1))
PY
mkdir -p "$tmp/beacon_map"
"$headway" map office -o "$tmp/beacon_map/office.yaml" >/dev/null
"$headway" map beacons "$tmp/beacon_map/office.yaml" --survey "$tmp/ipin" -o "$tmp/beacons.yaml" >"$tmp/out" ||
  { cat "$tmp/out"; fail "map beacons runs"; }
# (The script's degrees-to-metres is a sphere's: positions within 0.1 m.)
for b in 1 2 3; do
  grep -Eq "BLE$b -> FDA50693-A4E2-4FB1-AFCF-C6EB07647825:1:$b at .* floor 0: P_1m -6[0-4]\.[0-9] dBm, n 2\.[0-4]" "$tmp/out" ||
    { cat "$tmp/out"; fail "map beacons pairs BLE$b with its transmitter and fits its model"; }
done
grep -Eq "BLE2 -> .* at \((29\.9|30\.0|30\.1), -5\.0\) m" "$tmp/out" ||
  { cat "$tmp/out"; fail "map beacons puts BLE2 at its listed position"; }
grep -q "wrote .*beacons.yaml: .* beacons (3 calibrated, 0 of 3 sites unpaired)" "$tmp/out" ||
  { cat "$tmp/out"; fail "map beacons writes them into the map"; }
"$headway" map info "$tmp/beacons.yaml" | grep -q "13 beacons" ||
  fail "the office's ten beacons and the three calibrated ones read back"
set +e
"$headway" map beacons "$tmp/beacon_map/office.yaml" --survey "$tmp/floor" -o "$tmp/x.yaml" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "no IPIN logfiles" "$tmp/err" || fail "map beacons names a folder without logfiles"
# A damaged walk in the survey is an error, not a calibration from fewer walks.
mkdir -p "$tmp/ipin_bad"
cp "$tmp/ipin"/* "$tmp/ipin_bad/"
printf 'ACCE;1.0;1.0;0;0;9.8;3\nGYRO;1.0;1.0;0;0;0;3\nPOSI;2.0;1;not-a-latitude;11.1;0;100\n' >"$tmp/ipin_bad/damaged.txt"
set +e
"$headway" map beacons "$tmp/beacon_map/office.yaml" --survey "$tmp/ipin_bad" -o "$tmp/x.yaml" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "damaged.txt:3" "$tmp/err" ||
  { cat "$tmp/err"; fail "map beacons names a damaged survey walk"; }
set +e
"$headway" map beacons "$tmp/beacon_map/office.yaml" -o "$tmp/x.yaml" 2>"$tmp/err"; rc=$?
set -e
[ $rc -eq 2 ] || fail "map beacons without --survey is a usage error"
"$headway" map office -o "$tmp/maps/office.yaml" >/dev/null
rm -f "$tmp/log"  # wait_listening must not read the last server's log
"$headwayd" --insecure --listen 127.0.0.1:0 --maps_dir "$tmp/maps" >"$tmp/log" 2>&1 &
pid=$!
wait_listening "server 6"
grep -q "event=radio_map.*map=office.*scans=49" "$tmp/log" ||
  { cat "$tmp/log"; fail "headwayd loads the radio map beside the descriptor"; }
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"
head -c 50 "$tmp/maps/office.radio" >"$tmp/maps/broken.radio"
cp "$tmp/maps/office.yaml" "$tmp/maps/broken.yaml"
set +e
"$headwayd" --insecure --listen 127.0.0.1:0 --maps_dir "$tmp/maps" >"$tmp/log" 2>&1; rc=$?
set -e
[ $rc -eq 1 ] && grep -q "broken.radio: not a radio map" "$tmp/log" ||
  { cat "$tmp/log"; fail "headwayd refuses a damaged radio map by name"; }

# An IMDF venue (the hand-made one of imdf_test: two levels, stairs) becomes
# one map per level that headwayd serves.
venue="$(dirname "$0")/../core/io/testdata/imdf_venue"
"$headway" map import-imdf "$venue" -o "$tmp/venue" >"$tmp/out" || fail "map import-imdf runs"
grep -q "2 levels, 3 openings" "$tmp/out" && grep -q "transition: stairs 'U1-stairs' on floor 1" "$tmp/out" ||
  { cat "$tmp/out"; fail "map import-imdf reports the levels, doors and stairs"; }
"$headway" map info "$tmp/venue/Test_Venue_L1.yaml" | grep -q "floor 1, 221 x 121 px" ||
  fail "the imported level reads back"
rm -f "$tmp/log"  # wait_listening must not read the last server's log
"$headwayd" --insecure --listen 127.0.0.1:0 --maps_dir "$tmp/venue" >"$tmp/log" 2>&1 &
pid=$!
wait_listening "the imported levels"
grep -q "event=listening" "$tmp/log" || { cat "$tmp/log"; fail "headwayd serves the imported levels"; }
grep -q "event=venue_level.*floor=1 map=Test_Venue_L1" "$tmp/log" ||
  { cat "$tmp/log"; fail "headwayd serves the imported levels as one venue"; }
kill -TERM $pid
wait $pid || fail "headwayd exits 0 on SIGTERM"
pid=
# Two maps on one floor of a venue: refused, naming both.
cp "$tmp/venue/Test_Venue_L1.yaml" "$tmp/venue/Copy_L1.yaml"
sed -i 's/map_id: Test_Venue_L1/map_id: Copy_L1/' "$tmp/venue/Copy_L1.yaml"
"$headwayd" --insecure --listen 127.0.0.1:0 --maps_dir "$tmp/venue" >"$tmp/log" 2>&1 && fail "a venue floor served twice is refused"
grep -q "are both floor 1 of venue 'Test_Venue'" "$tmp/log" || { cat "$tmp/log"; fail "the refusal names the maps"; }
# train-modes, leave one walker out, on real walks (the Inria benchmark;
# skipped without it): each walker is judged by a model that never saw
# them, so it scores below the model's accuracy on its own training data
# (a walker seen in training would score as the training windows do:
# 0.998 on 2026-12-24, against 0.950 for Thibaud's held-out NoDist walks).
data=${HEADWAY_DATA_DIR:-$(cd "$(dirname "$0")/../.." && pwd)/../shared/data}
if [ -d "$data/inria-attitude" ]; then
  mkdir -p "$tmp/inria"
  for w in Guillaume Thibaud; do
    for c in NoDist Dist; do
      for m in Texting Phoning Swinging BackPocket; do
        ln -s "$data/inria-attitude/${w}_Nexus5_${c}_$m" "$tmp/inria/"
      done
    done
  done
  "$headway" train-modes --data-dir "$tmp/inria" --model decision_tree --sim-seeds 1 \
    --sim-duration 60 --out "$tmp/modes.yml.gz" --json "$tmp/modes.json" \
    --features-csv "$tmp/features.csv" >"$tmp/out" 2>&1 ||
    { cat "$tmp/out"; fail "train-modes runs"; }
  /usr/bin/python3 - "$tmp/modes.json" <<'PY' || fail "train-modes judges each walker on a model that never saw them"
import json, sys
m = json.load(open(sys.argv[1]))["models"]["decision_tree"]
train = m["training_accuracy"]
loo = {k: v for k, v in m["leave_one_walker_out"].items() if isinstance(v, dict)}  # + pooled keys
assert sorted(loo) == ["Guillaume", "Thibaud"], sorted(loo)
for walker, r in loo.items():
    for key in ("nodist_accuracy", "dist_accuracy"):
        assert 0.5 < r[key] < train - 0.02, (walker, key, r[key], train)
    assert sorted(r["nodist_per_mode"]) == ["calling", "handheld", "pocket", "swinging"], r
    # The confirmed modes run ModeChangeDetector walk by walk, confirming
    # after 3 windows as the pipeline does: each of the four Dist walks
    # starts unconfirmed for at least its first two windows.
    unknown = sum(row["unknown"] for row in r["dist_confirmed_confusion"].values())
    assert unknown >= 8, (walker, r["dist_confirmed_confusion"])
    assert all(0 <= v <= 1 for v in r["dist_confirmed_per_mode"].values()), r
for key in ("nodist_confirmed_accuracy", "dist_confirmed_accuracy"):
    assert 0.5 < m["leave_one_walker_out"][key] <= 1, (key, m["leave_one_walker_out"])
PY
  [ -s "$tmp/modes.yml.gz" ] || fail "train-modes writes the model"
  # --features-csv: one row per Inria window (the swinging NoDist walks four
  # times, once per grip), labelled by its walk, 23 features each.
  /usr/bin/python3 - "$tmp/features.csv" <<'PY' || fail "train-modes --features-csv writes every window"
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
assert len(rows[0]) == 5 + 23, list(rows[0])
assert {r["walker"] for r in rows} == {"Guillaume", "Thibaud"}
assert {r["mode"] for r in rows} == {"handheld", "calling", "swinging", "pocket"}
assert {r["grip"] for r in rows if r["mode"] == "swinging" and r["condition"] == "nodist"} == set("0123")
assert {r["grip"] for r in rows if r["mode"] != "swinging" or r["condition"] == "dist"} == {"0"}
assert all(r["source"].startswith(r["walker"]) for r in rows)
PY
else
  echo "cli_test: skipped train-modes on real walks ($data/inria-attitude not found; set HEADWAY_DATA_DIR)"
fi
# tune-steps --positioning on the Oxford sets (skipped without them): the
# shipped cap of the positioning detector's cadence rule is the one the
# tuning set chooses.
if [ -d "$data/oxford-steps-optimisation" ] && [ -d "$data/oxford-steps" ]; then
  "$headway" tune-steps --positioning --data-dir "$data/oxford-steps-optimisation" \
    --eval-dir "$data/oxford-steps" --json "$tmp/caps.json" >"$tmp/out" 2>&1 ||
    { cat "$tmp/out"; fail "tune-steps --positioning runs"; }
  /usr/bin/python3 -c 'import json, sys; j = json.load(open(sys.argv[1])); assert len(j["caps"]) == 10 and j["caps"][0]["cadence_max_interval_s"] is None, j' "$tmp/caps.json" ||
    fail "tune-steps --positioning writes every cap to --json"
  grep -q "^  cap none " "$tmp/out" && grep -q "^  cap 0.5 " "$tmp/out" ||
    { cat "$tmp/out"; fail "tune-steps --positioning scores every cap"; }
  best=$(sed -n 's/^best on the tuning set: cap \([^ ]*\) (shipped: \([^)]*\))$/\1 \2/p' "$tmp/out")
  set -- $best
  [ -n "$best" ] && [ "$1" = "$2" ] || { cat "$tmp/out"; fail "the shipped cadence cap is the tuning set's choice"; }
else
  echo "cli_test: skipped tune-steps --positioning ($data/oxford-steps* not found; set HEADWAY_DATA_DIR)"
fi
# map import-ilc: the floor's survey walks give the map its magnetic north
# (site1, Hangzhou: WMM -5.6 deg); a declination out of range is a usage error.
if [ -d "$data/ilc2020/site1/F2" ]; then
  "$headway" map import-ilc "$data/ilc2020/site1/F2" -o "$tmp/f2.yaml" >"$tmp/out" 2>&1 ||
    { cat "$tmp/out"; fail "map import-ilc runs"; }
  grep -q "^declination -[0-9.]* deg from [0-9]* legs of [0-9]* survey walks" "$tmp/out" ||
    { cat "$tmp/out"; fail "map import-ilc says where the survey puts north"; }
  /usr/bin/python3 - "$tmp/f2.yaml" <<'PY' || fail "map import-ilc writes the survey's declination"
import re, sys
d = float(re.search(r"declination_deg: (\S+)", open(sys.argv[1]).read()).group(1))
assert -12 < d < 0, d
PY
  set +e
  "$headway" map import-ilc "$data/ilc2020/site1/F2" -o "$tmp/f2b.yaml" --declination-deg 500 \
    2>"$tmp/err"; rc=$?
  set -e
  [ $rc -eq 2 ] && grep -q "must be in \[-180, 180\] deg" "$tmp/err" ||
    fail "map import-ilc rejects a declination out of range"
else
  echo "cli_test: skipped map import-ilc's survey north ($data/ilc2020 not found; set HEADWAY_DATA_DIR)"
fi
echo "cli_test: all checks passed"
