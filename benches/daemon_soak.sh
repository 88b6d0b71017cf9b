#!/usr/bin/env bash
# Soak benchmark of rims-daemon (issue 6): both IMUs at 1 kHz and the MCU at 1 kHz through
# rims-emulator on pseudo-terminals, for 10 minutes by default. Reports sample loss (device
# sequence counters), daemon CPU (% of one core, from /proc/PID/stat after READY) and the p99
# latency from frame received to frame queued for writing (the daemon's own histogram).
#
# Usage: benches/daemon_soak.sh [--duration SECONDS] [--rate HZ] [--protocol rims|witmotion] [--no-build]
# Targets: no sample lost, CPU <= 5 % of one core, p99 latency <= 2 ms.
set -euo pipefail
cd "$(dirname "$0")/.."

duration=600
rate=1000
protocol=rims
build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --duration) duration="$2"; shift 2 ;;
    --rate) rate="$2"; shift 2 ;;
    --protocol) protocol="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    *) echo "usage: $0 [--duration SECONDS] [--rate HZ] [--protocol rims|witmotion]" >&2; exit 2 ;;
  esac
done

[ "$build" = 1 ] && cargo build --release --quiet -p rims-daemon --bins
bin=target/release
work=$(mktemp -d)
trap 'kill "$emu" "$daemon" 2>/dev/null || true; rm -rf "$work"' EXIT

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
TOML

"$bin/rims-daemon" run --config "$work/rims.toml" 2>"$work/daemon.log" &
daemon=$!
for _ in $(seq 400); do grep -q "ready (" "$work/daemon.log" && break; sleep 0.05; done
grep -q "ready (" "$work/daemon.log" || { cat "$work/daemon.log"; echo "daemon not ready" >&2; exit 1; }

tck=$(getconf CLK_TCK)
ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }
t0=$(date +%s.%N); c0=$(ticks "$daemon"); e0=$(ticks "$emu")
echo "soak: ${duration} s, IMUs and MCU at ${rate} Hz ($protocol), daemon pid $daemon"
sleep "$duration"
t1=$(date +%s.%N); c1=$(ticks "$daemon"); e1=$(ticks "$emu")
echo "daemon CPU by thread (clock ticks since start, whole run):"
for t in /proc/"$daemon"/task/*; do printf '  %-16s %s\n' "$(cat "$t/comm")" "$(awk '{print $14 + $15}' "$t/stat")"; done
kill -TERM "$daemon"; wait "$daemon" || { echo "daemon exited with $?" >&2; }
daemon=

cpu=$(awk -v a="$c0" -v b="$c1" -v t="$tck" -v s="$t0" -v e="$t1" 'BEGIN{print (b-a)/t/(e-s)*100}')
ecpu=$(awk -v a="$e0" -v b="$e1" -v t="$tck" -v s="$t0" -v e="$t1" 'BEGIN{print (b-a)/t/(e-s)*100}')
echo
grep -E "(imu1|imu2|mcu): [0-9]+ frames" "$work/daemon.log" | sed 's/.*run: /  /'
lost=$(grep -E "(imu1|imu2|mcu): [0-9]+ frames" "$work/daemon.log" | sed -E 's/.*\(([0-9]+) samples lost\).*/\1/' | awk '{s+=$1} END{print s}')
drops=$(grep -E "(imu1|imu2|mcu): [0-9]+ frames" "$work/daemon.log" | sed -E 's/.* ([0-9]+) queue drops.*/\1/' | awk '{s+=$1} END{print s}')
p99=$(grep -E "(imu1|imu2|mcu): [0-9]+ frames" "$work/daemon.log" | sed -E 's/.*p99 latency ([0-9.]+) ms/\1/' | sort -g | tail -1)
file=$(ls "$work"/out/*.mcap | head -1)
printf '\nresult: samples lost %s, queue drops %s, daemon CPU %.2f %% of one core (emulator %.1f %%), worst-port p99 latency %s ms, file %s bytes\n' \
  "$lost" "$drops" "$cpu" "$ecpu" "$p99" "$(stat -c %s "$file")"
printf 'targets: lost 0, CPU <= 5 %%, p99 <= 2 ms\n'
