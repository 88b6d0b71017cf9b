#!/usr/bin/env bash
# The portable kernels (`RIMS_SIMD=portable`, the code of a CPU without AVX2 and FMA) against
# the ones this CPU's detection picks (`RIMS_SIMD=detect`), issue 17's target: within 2x.
#
# Usage: bash benches/simd_modes.sh [--runs N] [--measurement-time S] [--no-callgrind]
#   Two workloads: `filter_loop`'s retuned order-4 band stop on 6 channels (channel-samples
#   per second) and `pipeline`'s stages 1-9 in thread CPU time (IMU pairs per second per
#   core). The two modes are timed alternately, N rounds (default 3), S seconds of criterion
#   measurement each (default 3); then callgrind counts the instructions of one pass of the
#   same workloads in both modes (`examples/pipeline_profile.rs`; deterministic, unlike the
#   times on a shared machine). Needs valgrind for the counts.
# Prints: the load average, every run, the median per mode and workload, the ratios.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=3
mtime=3
callgrind=1
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) runs="$2"; shift 2 ;;
    --measurement-time) mtime="$2"; shift 2 ;;
    --no-callgrind) callgrind=0; shift ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
export CARGO_TERM_COLOR=never
work=target/simd-modes
mkdir -p "$work"
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg) on $(nproc) cores; $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-)"

# The bench executables, built once (cargo would otherwise re-check before every run).
cargo bench --no-run --quiet --message-format=json --bench filter_loop --bench pipeline \
  | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and "bench" in m["target"]["kind"]:
        print(m["target"]["name"], m["executable"])
' > "$work/benches.txt"
bin() { awk -v n="$1" '$1 == n { print $2 }' "$work/benches.txt"; }
filter_bin=$(bin filter_loop)
pipeline_bin=$(bin pipeline)

# One criterion run: the middle throughput estimate (M elements/s) of the benchmark FILTER.
thrpt() {
  local mode=$1 exe=$2 filter=$3
  RIMS_SIMD=$mode "$exe" --bench --discard-baseline --warm-up-time 1 --measurement-time "$mtime" "$filter" 2>/dev/null \
    | awk '/thrpt:/ { v = $4; u = $5; sub(/\[/, "", v)
        f = (u ~ /^G/) ? 1000 : (u ~ /^K/) ? 0.001 : 1; printf "%.2f\n", v * f; exit }'
}

: > "$work/runs.txt"
: > "$work/callgrind.txt"
for r in $(seq 1 "$runs"); do
  for mode in detect portable; do
    f=$(thrpt $mode "$filter_bin" 'filter_loop/retuned/bandstop4/6ch$')
    p=$(thrpt $mode "$pipeline_bin" 'pipeline_cpu/stages_1_9$')
    echo "round $r $mode: filter_loop $f M channel-samples/s, pipeline $p M pairs/s per core" | tee -a "$work/runs.txt"
  done
done
python3 - "$work/runs.txt" <<'PY'
import statistics, sys
v = {}
for line in open(sys.argv[1]):
    w = line.split()
    mode = w[2].rstrip(":")
    v.setdefault((mode, "filter"), []).append(float(w[4]))
    v.setdefault((mode, "pipeline"), []).append(float(w[7]))
for what, unit in (("filter", "M channel-samples/s"), ("pipeline", "M pairs/s per core")):
    d = statistics.median(v[("detect", what)])
    p = statistics.median(v[("portable", what)])
    print(f"median {what:8}: detect {d:8.2f}  portable {p:8.2f} {unit}; detect/portable {d / p:.2f}x")
PY

if [ $callgrind = 1 ]; then
  cargo build --release --quiet --example pipeline_profile
  exe=target/release/examples/pipeline_profile
  for workload in pipeline filter; do
    fn=run_once
    [ $workload = filter ] && fn=filter_once
    for mode in detect portable; do
      out=$(RIMS_SIMD=$mode valgrind --tool=callgrind --callgrind-out-file="$work/callgrind.out" \
        --collect-atstart=no --toggle-collect="*$fn*" "$exe" 1 $workload 2>&1)
      ir=$(grep -o 'Collected : [0-9]*' <<<"$out" | awk '{ print $3 }')
      n=$(grep -oE '^(epochs|channel-samples) [0-9]+' <<<"$out" | awk '{ print $2 }')
      echo "$workload $mode: $ir instructions, $n units, $(awk -v a="$ir" -v b="$n" 'BEGIN { printf "%.1f", a / b }') per unit" \
        | tee -a "$work/callgrind.txt"
    done
  done
fi
