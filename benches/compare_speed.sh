#!/usr/bin/env bash
# Speed of the current code against baseline benchmark binaries, alternated run by run.
#
#   bash benches/compare_speed.sh BASE_DIR [RUNS]
#
# BASE_DIR holds the `pipeline-*` and `filter_loop-*` criterion executables of the code to
# compare with (what `cargo build --release --bench pipeline --bench filter_loop` or
# `cargo bench --no-run …` leaves in `target/release/deps/`, copied out). The script builds
# the current benchmarks so, then runs RUNS rounds (default 12); each round runs every benchmark id below once
# with the baseline binary and once with the current one, in alternating order (baseline
# first in odd rounds), so that a change of the machine's load falls on both alike. It
# prints every run, then per id the median throughput of each side and the ratio
# current / baseline, and the load average at the start and the end.
#
# Ids (override with the environment variables, a criterion filter each):
#   PIPELINE_ID  pipeline_cpu/stages_1_9           IMU pairs/s, thread CPU time (per core)
#   FILTER_ID    filter_loop/retuned/bandstop4/6ch  channel-samples/s, retuned every frame
# MEASURE_S (default 3) is criterion's --measurement-time, WARMUP_S (default 1) its
# --warm-up-time.
set -euo pipefail

if [[ $# -lt 1 || ! -d $1 ]]; then
    echo "usage: $0 BASE_DIR [RUNS]  (BASE_DIR: baseline pipeline-* and filter_loop-* binaries)" >&2
    exit 2
fi
base_dir=$(cd "$1" && pwd)
runs=${2:-12}
if ! [[ $runs =~ ^[1-9][0-9]*$ ]]; then
    echo "RUNS must be a positive integer, got '$runs'" >&2
    exit 2
fi
pipeline_id=${PIPELINE_ID:-pipeline_cpu/stages_1_9}
filter_id=${FILTER_ID:-filter_loop/retuned/bandstop4/6ch}
measure_s=${MEASURE_S:-3}
warmup_s=${WARMUP_S:-1}

one() {
    local pattern=$1
    local found=()
    for f in "$base_dir"/$pattern; do
        [[ -x $f && ! -d $f ]] && found+=("$f")
    done
    if [[ ${#found[@]} -ne 1 ]]; then
        echo "$base_dir: expected one executable $pattern, found ${#found[@]}" >&2
        exit 2
    fi
    echo "${found[0]}"
}
base_pipeline=$(one 'pipeline-*')
base_filter=$(one 'filter_loop-*')

cd "$(dirname "$0")/.."
# the executables cargo builds for the two benches (the last line of each is the newest)
mapfile -t built < <(cargo build --release --bench pipeline --bench filter_loop \
    --message-format=json |
    python3 -c '
import json, sys
for line in sys.stdin:
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") \
            and "bench" in m["target"]["kind"]:
        print(m["target"]["name"], m["executable"])
')
cur_pipeline=""
cur_filter=""
for line in "${built[@]}"; do
    case $line in
        "pipeline "*) cur_pipeline=${line#pipeline } ;;
        "filter_loop "*) cur_filter=${line#filter_loop } ;;
    esac
done
if [[ -z $cur_pipeline || -z $cur_filter ]]; then
    echo "building the benchmarks failed: run cargo build --release --bench pipeline --bench filter_loop" >&2
    exit 1
fi

out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

# throughput (elements/s, the middle of criterion's estimate) of one run of `id` by `exe`
run() {
    local exe=$1 id=$2 log
    log=$out/run.log
    if ! "$exe" --bench --measurement-time "$measure_s" --warm-up-time "$warmup_s" \
        --noplot "$id" >"$log" 2>&1; then
        echo "$exe $id failed:" >&2
        cat "$log" >&2
        exit 1
    fi
    python3 - "$log" <<'EOF'
import re, sys
text = open(sys.argv[1]).read()
m = re.search(r"thrpt:\s*\[\s*\S+ \S+\s+(\S+) (\S+)", text)
if not m:
    sys.exit("no throughput in the output:\n" + text)
scale = {"elem/s": 1, "Kelem/s": 1e3, "Melem/s": 1e6, "Gelem/s": 1e9}
print(float(m.group(1)) * scale[m.group(2)])
EOF
}

echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "baseline: $base_pipeline $base_filter"
echo "current:  $cur_pipeline $cur_filter"
for ((k = 1; k <= runs; k++)); do
    if ((k % 2)); then order="base cur"; else order="cur base"; fi
    for side in $order; do
        for bench in pipeline filter; do
            if [[ $bench == pipeline ]]; then id=$pipeline_id; else id=$filter_id; fi
            if [[ $side == base ]]; then
                [[ $bench == pipeline ]] && exe=$base_pipeline || exe=$base_filter
            else
                [[ $bench == pipeline ]] && exe=$cur_pipeline || exe=$cur_filter
            fi
            v=$(run "$exe" "$id")
            echo "$v" >>"$out/$side.$bench"
            printf 'round %2d  %-4s  %-36s %.4g /s\n' "$k" "$side" "$id" "$v"
        done
    done
done
echo "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)"

python3 - "$out" "$runs" "$pipeline_id" "$filter_id" <<'EOF'
import statistics, sys
out, runs, pid, fid = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
def med(side, bench):
    return statistics.median(float(x) for x in open(f"{out}/{side}.{bench}"))
print(f"medians of {runs} alternated runs:")
for bench, name, unit, scale in [("pipeline", pid, "M pairs/s", 1e6),
                                 ("filter", fid, "M channel-samples/s", 1e6)]:
    b, c = med("base", bench), med("cur", bench)
    print(f"  {name}: baseline {b / scale:.3f} {unit}, current {c / scale:.3f} {unit}, "
          f"current/baseline {c / b:.3f}")
EOF
