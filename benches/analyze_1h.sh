#!/usr/bin/env bash
# Benchmark of `rims-cli analyze` on a one-hour recording with both IMUs at 1 kHz
# (7.2 M IMU messages), all methods, against the obvious Python alternative: reading the same
# file with mcap-ros2-support's decoder (no navigation at all, just decoding every message).
#
# Usage: benches/analyze_1h.sh [--skip-python] [--runs N] [WORKDIR]
#         WORKDIR defaults to target/bench-analyze-1h; --runs N times each rims-cli run N
#         times and keeps the fastest (default 1); --skip-python leaves out the Python
#         decoder (about 8 minutes; 488.6 s measured on the 2-core CI machine).
# Needs:  cargo; for the Python side the venv that .ci/run creates (.venv with mcap and
#         mcap-ros2-support) or RIMS_PYTHON pointing at such an interpreter.
# Prints: wall time, CPU time (user + system) and peak memory of each side, and their ratios.
# The machine is shared: read the load average printed first; CPU time is the steadier number.
set -euo pipefail
cd "$(dirname "$0")/.."
skip_python=0
runs=1
while [ $# -gt 0 ]; do
  case "$1" in
    --skip-python) skip_python=1; shift ;;
    --runs) runs="$2"; shift 2 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    -*) echo "unknown option $1" >&2; exit 2 ;;
    *) break ;;
  esac
done
work="${1:-target/bench-analyze-1h}"
mkdir -p "$work"
python="${RIMS_PYTHON:-$PWD/.venv/bin/python}"

echo "load average: $(cut -d' ' -f1-3 /proc/loadavg) on $(nproc) cores"
cargo build --release --quiet -p rims-cli
cli="$PWD/target/release/rims-cli"

# The paper scenario, one hour, both IMUs (and the encoder, platforms) at 1 kHz.
cat > "$work/scenario-1h.toml" <<'TOML'
name = "paper-1h-1kHz"
duration_s = 3600.0
[sampling]
imu_rate_hz = 1000.0
encoder_rate_hz = 100.0
platforms_rate_hz = 100.0
truth_rate_hz = 10.0
TOML

if [ ! -s "$work/sim/run.mcap" ]; then
  echo "== simulating one hour at 1 kHz into $work/sim (once; reused by later runs)"
  "$cli" demo --scenario "$work/scenario-1h.toml" --out "$work/sim" > /dev/null
fi
ls -l "$work/sim/run.mcap"

measure() { # label, command...   (best of $runs by wall time)
  local label="$1"; shift
  local t0 t1 wall best="" i
  for i in $(seq "$runs"); do
    t0=$(date +%s.%N)
    /usr/bin/time -f "%M %U %S" -o "$work/$label.time.$i" "$@" > "$work/$label.out"
    t1=$(date +%s.%N)
    wall=$(echo "$t1 - $t0" | bc)
    if [ -z "$best" ] || [ "$(echo "$wall < $best" | bc)" = 1 ]; then
      best="$wall"
      cp "$work/$label.time.$i" "$work/$label.time"
    fi
    rm -f "$work/$label.time.$i"
  done
  echo "$best" > "$work/$label.wall"
  read -r rss user sys < "$work/$label.time"
  echo "$user + $sys" | bc > "$work/$label.cpu"
  printf '%-24s wall %7.2f s   cpu %7.2f s   peak RSS %6.0f MiB\n' "$label" \
    "$(cat "$work/$label.wall")" "$(cat "$work/$label.cpu")" "$(echo "$rss / 1024" | bc -l)"
}

echo "== rims-cli analyze (all methods, zero-phase + smoother), JSON to a file"
measure rims-analyze "$cli" analyze "$work/sim/run.mcap" --json --quiet
echo "== rims-cli analyze --causal"
measure rims-analyze-causal "$cli" analyze "$work/sim/run.mcap" --json --causal --quiet

if [ "$skip_python" = 1 ]; then
  echo "Python side skipped (--skip-python)"
elif [ -x "$python" ] && "$python" -c "import mcap_ros2" 2>/dev/null; then
  cat > "$work/read_mcap.py" <<'PY'
import sys
from mcap_ros2.reader import read_ros2_messages
counts = {}
gyro_z_sum = 0.0
for m in read_ros2_messages(sys.argv[1]):
    counts[m.channel.topic] = counts.get(m.channel.topic, 0) + 1
    if m.channel.topic.endswith("/data_raw"):
        gyro_z_sum += m.ros_msg.angular_velocity.z
print(counts, gyro_z_sum)
PY
  echo "== Python: mcap-ros2-support decoding every message (no navigation)"
  runs=1 measure python-mcap-ros2 "$python" "$work/read_mcap.py" "$work/sim/run.mcap"
  echo "ratio python / rims-cli analyze: wall $(echo "$(cat "$work/python-mcap-ros2.wall") / $(cat "$work/rims-analyze.wall")" | bc -l | cut -c1-6)x, cpu $(echo "$(cat "$work/python-mcap-ros2.cpu") / $(cat "$work/rims-analyze.cpu")" | bc -l | cut -c1-6)x"
else
  echo "Python side skipped: $python lacks mcap-ros2-support (run .ci/run once to create .venv)"
fi
