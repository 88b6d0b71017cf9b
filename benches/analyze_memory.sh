#!/usr/bin/env bash
# Memory and time of `rims-cli analyze` against the length of the recording: simulated runs of
# 10 min, 1 h and 8 h with both IMUs at 1 kHz (the paper scenario, more laps the longer it
# runs), each analysed with every output on (`--json --report --trajectory`), offline
# (zero-phase + smoother) and `--causal`. Reports wall time, CPU time (user + system) and peak
# resident memory of the analysing process, absolute and per recorded hour.
#
# Usage: benches/analyze_memory.sh [--durations "S S …"] [--runs N] [--no-build] [WORKDIR]
#         --durations: recording lengths in seconds (default "600 3600 28800");
#         --runs N: analyse each recording N times and keep the fastest (default 1; the peak
#         memory is the same each time); --no-build: use target/release/rims-cli as it is.
#         WORKDIR (default target/bench-analyze-memory) keeps the recordings between runs
#         (about 150 kB per recorded second: 90 MB for 10 min, 4.3 GB for 8 h); a recording
#         is simulated only when missing, and only when the disk has room for it.
# Prints: the load average before and after (the machine may be shared), a table, and the same
#         table as Markdown in WORKDIR/results.md.
set -euo pipefail
cd "$(dirname "$0")/.."
durations="600 3600 28800"
runs=1
build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --durations) durations="$2"; shift 2 ;;
    --runs) runs="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
    -*) echo "unknown option $1" >&2; exit 2 ;;
    *) break ;;
  esac
done
case "$runs" in ''|*[!0-9]*|0) echo "--runs needs a positive integer, got '$runs'" >&2; exit 2 ;; esac
for d in $durations; do
  case "$d" in ''|*[!0-9]*|0) echo "--durations needs positive whole seconds, got '$d'" >&2; exit 2 ;; esac
done
work="${1:-target/bench-analyze-memory}"
mkdir -p "$work"
[ -x /usr/bin/time ] || { echo "needs /usr/bin/time (Debian package 'time')" >&2; exit 2; }

if [ "$build" = 1 ]; then
  cargo build --release --quiet -p rims-cli
fi
cli="$PWD/target/release/rims-cli"
[ -x "$cli" ] || { echo "$cli is missing (drop --no-build)" >&2; exit 2; }

label_of() { # seconds -> 10min, 1h, 8h, 90s
  local s="$1"
  if [ $((s % 3600)) = 0 ]; then echo "$((s / 3600))h"
  elif [ $((s % 60)) = 0 ]; then echo "$((s / 60))min"
  else echo "${s}s"; fi
}

load_before="$(cut -d' ' -f1-3 /proc/loadavg)"
echo "load average: $load_before on $(nproc) cores"
echo "disk: $(df -h --output=avail "$work" | tail -1 | tr -d ' ') available in $work"

# Simulate what is missing (150 kB per recorded second with the default LZ4 chunks).
for d in $durations; do
  f="$work/run-$(label_of "$d").mcap"
  [ -s "$f" ] && continue
  need_kb=$((d * 160))
  avail_kb=$(df -k --output=avail "$work" | tail -1 | tr -d ' ')
  if [ "$avail_kb" -lt $((need_kb + 1048576)) ]; then
    echo "skipping $(label_of "$d"): needs about $((need_kb / 1024)) MiB, $((avail_kb / 1024)) MiB free" >&2
    continue
  fi
  echo "== simulating $(label_of "$d") at 1 kHz into $f (once; reused by later runs)"
  # (simulate writes FILE.partial and renames it when complete)
  "$cli" simulate --duration "$d" --rate 1000 -o "$f" --quiet
done

results="$work/results.tsv"
: > "$results"
measure() { # label, hours, command...   (best of $runs by wall time)
  local label="$1" hours="$2"; shift 2
  local best_wall="" best_cpu="" rss=0 i wall user sys r
  for i in $(seq "$runs"); do
    /usr/bin/time -f "%e %U %S %M" -o "$work/time.out" "$@" > "$work/out.json"
    read -r wall user sys r < "$work/time.out"
    if [ -z "$best_wall" ] || [ "$(echo "$wall < $best_wall" | bc)" = 1 ]; then
      best_wall="$wall"
      best_cpu="$(echo "$user + $sys" | bc)"
    fi
    [ "$r" -gt "$rss" ] && rss="$r"
  done
  printf '%s\t%s\t%s\t%s\t%s\n' "$label" "$hours" "$best_wall" "$best_cpu" "$rss" >> "$results"
}

for d in $durations; do
  name="$(label_of "$d")"
  f="$work/run-$name.mcap"
  [ -s "$f" ] || continue
  hours="$(echo "scale=6; $d / 3600" | bc)"
  for mode in offline causal; do
    extra=()
    [ "$mode" = causal ] && extra=(--causal)
    echo "== analyze $name $mode"
    measure "$name $mode" "$hours" "$cli" analyze "$f" --json --quiet "${extra[@]}" \
      --report "$work/report-$name-$mode.html" --trajectory "$work/trajectory-$name-$mode.csv"
    rm -f "$work/trajectory-$name-$mode.csv"
  done
done
load_after="$(cut -d' ' -f1-3 /proc/loadavg)"

{
  echo "| recording (1 kHz) | mode | wall | CPU | peak RSS | wall per recorded hour | CPU per recorded hour | peak RSS per recorded hour |"
  echo "|---|---|---|---|---|---|---|---|"
  while IFS=$'\t' read -r label hours wall cpu rss; do
    set -- $label
    awk -v n="$1" -v m="$2" -v h="$hours" -v w="$wall" -v c="$cpu" -v r="$rss" 'BEGIN {
      printf "| %s | %s | %.2f s | %.2f s | %.0f MiB | %.2f s | %.2f s | %.0f MiB |\n",
        n, m, w, c, r / 1024, w / h, c / h, r / 1024 / h }'
  done < "$results"
  echo
  echo "Load average $load_before before, $load_after after, on $(nproc) cores; best of $runs."
} > "$work/results.md"
column -t -s '|' "$work/results.md" | sed 's/^ *//'
