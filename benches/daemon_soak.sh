#!/usr/bin/env bash
# Soak benchmark of rims-daemon (issue 6): both IMUs at 1 kHz and the MCU at 1 kHz through
# rims-emulator on pseudo-terminals, live navigation on, for 10 minutes by default. Reports
#  * samples lost per stream (the devices' sequence counters, counted by the daemon), and
#    queue drops (writer queue full);
#  * daemon CPU in % of one core over the measurement window (READY + 5 s until the end,
#    from /proc/PID/stat utime+stime), with the per-thread split over the same window;
#  * p99 latency from frame received (read from the port) to frame queued for the writer,
#    per stream (the daemon's own 10 µs histogram over the whole run; bucket upper edges, so
#    "0.010 ms" means under 10 µs). Before "received", a frame waits in the kernel's tty
#    buffer for at most the readers' batching pause (READ_BATCH_PAUSE, 2 ms) plus scheduling;
#    the clock mapping's "latency mean" (device clock → read) shows that whole path;
#  * the live thread's skipped samples and each stream's clock mapping (control socket);
#  * the load average and core count, since other processes disturb the numbers.
# The last line ("closing note: ...") is meant to be pasted into the issue's closing note.
# Exit status 1 if a target is missed.
#
# With --operator, rims-bridge runs beside the daemon with five operator-page viewers and a
# Foxglove client subscribed to every channel (benches/operator_clients.py), so that two runs
# back to back, with and without, give the daemon's CPU cost of the operator's view.
#
# Usage: benches/daemon_soak.sh [--duration SECONDS] [--rate HZ] [--protocol rims|witmotion]
#                               [--no-live] [--no-build] [--operator]
# Targets: no sample lost, CPU <= 5 % of one core, p99 latency <= 2 ms.
set -euo pipefail
cd "$(dirname "$0")/.."

duration=600
rate=1000
protocol=rims
build=1
live=true
operator=0
while [ $# -gt 0 ]; do
  case "$1" in
    --duration) duration="$2"; shift 2 ;;
    --rate) rate="$2"; shift 2 ;;
    --protocol) protocol="$2"; shift 2 ;;
    --no-live) live=false; shift ;;
    --no-build) build=0; shift ;;
    --operator) operator=1; shift ;;
    *) echo "usage: $0 [--duration SECONDS] [--rate HZ] [--protocol rims|witmotion] [--no-live] [--no-build] [--operator]" >&2; exit 2 ;;
  esac
done

[ "$build" = 1 ] && cargo build --release --quiet -p rims-daemon --bins
[ "$build" = 1 ] && [ "$operator" = 1 ] && cargo build --release --quiet -p rims-bridge
bin=target/release
work=$(mktemp -d)
emu=
daemon=
bridge=
clients=
trap 'kill $emu $daemon $bridge $clients 2>/dev/null || true; rm -rf "$work"' EXIT

"$bin/rims-emulator" --dir "$work" --imu-protocol "$protocol" \
  --imu-rate-hz "$rate" --mcu-rate-hz "$rate" >"$work/emulator.out" 2>"$work/emulator.log" &
emu=$!
for _ in $(seq 100); do [ -e "$work/setup.toml" ] && [ -e "$work/mcu" ] && break; sleep 0.05; done

cat >"$work/rims.toml" <<TOML
setup_file = "setup.toml"
[ports.imu1]
path = "$work/imu1"
baud = 921600
protocol = "$protocol"
rate_hz = $rate
[ports.imu2]
path = "$work/imu2"
baud = 921600
protocol = "$protocol"
rate_hz = $rate
[ports.mcu]
path = "$work/mcu"
baud = 921600
protocol = "mcu"
rate_hz = $rate
[rotation]
rate_deg_s = 180.0
ramp_s = 2.0
[recording]
output_dir = "$work/out"
flush_interval_s = 1.0
[control]
socket = "$work/daemon.sock"
[live]
enabled = $live
[bridge]
listen = "127.0.0.1:0"
foxglove_listen = "127.0.0.1:0"
token_file = "$work/bridge.token"
TOML

"$bin/rims-daemon" run --config "$work/rims.toml" 2>"$work/daemon.log" &
daemon=$!
for _ in $(seq 400); do grep -q "ready (" "$work/daemon.log" && break; sleep 0.05; done
grep -q "ready (" "$work/daemon.log" || { cat "$work/daemon.log"; echo "daemon not ready" >&2; exit 1; }
if [ "$operator" = 1 ]; then
  "$bin/rims-bridge" run --config "$work/rims.toml" 2>"$work/bridge.log" &
  bridge=$!
  for _ in $(seq 200); do grep -q "following the daemon" "$work/bridge.log" && break; sleep 0.05; done
  line=$(grep "operator page at" "$work/bridge.log") || { cat "$work/bridge.log"; exit 1; }
  page_addr=$(echo "$line" | sed -E 's#.*http://([^/]+)/.*#\1#')
  fox_addr=$(echo "$line" | sed -E 's#.*ws://([0-9.:]+).*#\1#')
  sleep 1 # the first messages create the Foxglove channels
  python3 benches/operator_clients.py "$page_addr" "$fox_addr" "$((duration + 8))" 5 >"$work/clients.out" 2>&1 &
  clients=$!
fi
sleep 5 # past the ramp and the first file/status housekeeping

# One request to the daemon's control socket (python3; skipped without it).
ask_status() {
  command -v python3 >/dev/null || return 0
  python3 - "$work/daemon.sock" <<'PY' || true
import json, socket, sys
s = socket.socket(socket.AF_UNIX); s.settimeout(5); s.connect(sys.argv[1])
s.sendall(b'{"cmd":"status"}\n')
buf = b""
while not buf.endswith(b"\n"):
    chunk = s.recv(65536)
    if not chunk: break
    buf += chunk
st = json.loads(buf)["status"]
l = st["live"]
print(f"  live navigation: running {l['running']}, samples in {l['samples_in']}, skipped {l['samples_skipped']}, poses {l['poses_published']}, error {l['error']}")
for x in st["streams"]:
    c = x.get("clock") or {}
    print(f"  clock {x['name']}: {c.get('source')}, skew {c.get('skew_ppm', float('nan')):+.2f} ppm, "
          f"envelope {c.get('envelope_us')} us, latency mean {c.get('latency_mean_ms')} ms, max {c.get('latency_max_ms')} ms ({c.get('bins')} bins)")
print(f"  state {st['state']}, faults {st['faults']}")
PY
}

tck=$(getconf CLK_TCK)
ticks() { awk '{print $14 + $15}' "$1"; }
declare -A th0
for t in /proc/"$daemon"/task/*; do th0[$t]=$(ticks "$t/stat"); done
load0=$(cut -d' ' -f1-3 /proc/loadavg)
t0=$(date +%s.%N); c0=$(ticks "/proc/$daemon/stat"); e0=$(ticks "/proc/$emu/stat")
echo "soak: ${duration} s, IMUs and MCU at ${rate} Hz ($protocol), live navigation $live, daemon pid $daemon, $(nproc) cores, load $load0"
sleep "$duration"
t1=$(date +%s.%N); c1=$(ticks "/proc/$daemon/stat"); e1=$(ticks "/proc/$emu/stat")
load1=$(cut -d' ' -f1-3 /proc/loadavg)
win=$(awk -v s="$t0" -v e="$t1" 'BEGIN{print e-s}')
echo "daemon CPU by thread over the ${win%.*} s window (% of one core):"
for t in /proc/"$daemon"/task/*; do
  now=$(ticks "$t/stat")
  printf '  %-16s %6.2f\n' "$(cat "$t/comm")" "$(awk -v a="${th0[$t]:-0}" -v b="$now" -v k="$tck" -v w="$win" 'BEGIN{print (b-a)/k/w*100}')"
done
echo "daemon status at the end of the window:"
ask_status
if [ "$operator" = 1 ]; then
  echo "operator clients (5 page viewers, 1 Foxglove subscriber of every channel):"
  wait "$clients" || echo "operator clients failed" >&2
  clients=
  sed 's/^/  /' "$work/clients.out"
  bcpu=$(awk -v t="$tck" '{print ($14+$15)/t}' "/proc/$bridge/stat")
  echo "  rims-bridge CPU time over its life: ${bcpu} s"
  kill -TERM "$bridge"; wait "$bridge" || true
  bridge=
fi
kill -TERM "$daemon"; wait "$daemon" || echo "daemon exited with $?" >&2
daemon=

cpu=$(awk -v a="$c0" -v b="$c1" -v t="$tck" -v w="$win" 'BEGIN{printf "%.2f", (b-a)/t/w*100}')
ecpu=$(awk -v a="$e0" -v b="$e1" -v t="$tck" -v w="$win" 'BEGIN{printf "%.1f", (b-a)/t/w*100}')
echo
echo "per stream (whole run, from the daemon's counters):"
lines=$(grep -E "(imu1|imu2|mcu): [0-9]+ frames" "$work/daemon.log" | sed 's/.*run: //')
echo "$lines" | sed 's/^/  /'
field() { echo "$lines" | grep "^$1:" | sed -E "$2"; }
summary=""
lost_total=0; drops_total=0; p99_worst=0
for s in imu1 imu2 mcu; do
  frames=$(field "$s" 's/^[a-z0-9]+: ([0-9]+) frames.*/\1/')
  lost=$(field "$s" 's/.*\(([0-9]+) samples lost\).*/\1/')
  drops=$(field "$s" 's/.* ([0-9]+) queue drops.*/\1/')
  p99=$(field "$s" 's/.*p99 latency ([0-9.]+) ms.*/\1/')
  lost_total=$((lost_total + lost)); drops_total=$((drops_total + drops))
  p99_worst=$(awk -v a="$p99_worst" -v b="$p99" 'BEGIN{print (b > a) ? b : a}')
  summary="$summary $s $lost of $frames lost, p99 $p99 ms;"
done
file=$(ls "$work"/out/*.mcap | head -1)
ok=1
verdict() { if [ "$1" = 1 ]; then echo "met"; else ok=0; echo "MISSED"; fi; }
v_lost=$(verdict "$([ "$lost_total" = 0 ] && [ "$drops_total" = 0 ] && echo 1 || echo 0)")
v_cpu=$(verdict "$(awk -v c="$cpu" 'BEGIN{print (c <= 5.0) ? 1 : 0}')")
v_p99=$(verdict "$(awk -v p="$p99_worst" 'BEGIN{print (p <= 2.0) ? 1 : 0}')")
echo
printf 'result: samples lost %s (targets: 0) %s; queue drops %s; daemon CPU %s %% of one core (<= 5 %%) %s, emulator %s %%; worst-stream p99 %s ms (<= 2 ms) %s; file %s bytes\n' \
  "$lost_total" "$v_lost" "$drops_total" "$cpu" "$v_cpu" "$ecpu" "$p99_worst" "$v_p99" "$(stat -c %s "$file")"
printf 'closing note: benches/daemon_soak.sh --duration %s (%s, %s Hz x 3, live navigation %s, operator view %s, %s cores, load %s -> %s):%s queue drops %s; daemon CPU %s %% of one core (window %.0f s)\n' \
  "$duration" "$protocol" "$rate" "$live" "$operator" "$(nproc)" "$load0" "$load1" "$summary" "$drops_total" "$cpu" "$win"
[ "$ok" = 1 ]
