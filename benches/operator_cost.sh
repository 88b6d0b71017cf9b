#!/usr/bin/env bash
# The operator view's CPU cost to the daemon (issue 16): benches/daemon_soak.sh without and
# with --operator (rims-bridge, five page viewers, a Foxglove subscriber of every channel),
# alternated PAIRS times back to back, so that other load on the machine falls on both
# variants alike. Prints every pair (daemon CPU in % of one core, with and without, and the
# per-thread figures that differ), the load average at each run's start, and the median of
# the differences. Exit status 1 if a soak fails or the median difference is >= 0.5 % of one
# core (the issue's target).
#
# Usage: benches/operator_cost.sh [--pairs N] [--duration SECONDS] [--no-build]
set -euo pipefail
cd "$(dirname "$0")/.."

pairs=3
duration=150
build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --pairs) pairs="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    *) echo "usage: $0 [--pairs N] [--duration SECONDS] [--no-build]" >&2; exit 2 ;;
  esac
done
if [ "$build" = 1 ]; then
  cargo build --release --quiet -p rims-daemon --bins
  cargo build --release --quiet -p rims-bridge
fi
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

# `thread cpu` lines of one soak's output, as "name=value" words
threads() { sed -n '/^daemon CPU by thread/,/^daemon status/p' "$1" | awk 'NF == 2 {printf "%s=%s ", $1, $2}'; }
cpu() { sed -nE 's/.*daemon CPU ([0-9.]+) % of one core \(<=.*/\1/p' "$1"; }
load() { sed -nE 's/.*cores, load ([0-9.]+) .*/\1/p' "$1" | head -1; }

diffs=()
for k in $(seq "$pairs"); do
  for variant in plain operator; do
    flag=
    [ "$variant" = operator ] && flag=--operator
    # a soak that misses its own 5 % target still measures; a broken one has no figure
    benches/daemon_soak.sh --duration "$duration" --no-build $flag >"$out/$k-$variant.txt" 2>&1 || true
    if [ -z "$(cpu "$out/$k-$variant.txt")" ]; then
      cat "$out/$k-$variant.txt" >&2
      echo "soak $k ($variant) gave no figure" >&2
      exit 1
    fi
    grep -q "samples lost 0 " "$out/$k-$variant.txt" || { grep "^result" "$out/$k-$variant.txt" >&2; echo "soak $k ($variant) lost samples" >&2; exit 1; }
  done
  a=$(cpu "$out/$k-plain.txt"); b=$(cpu "$out/$k-operator.txt")
  d=$(awk -v a="$a" -v b="$b" 'BEGIN{printf "%+.2f", b - a}')
  diffs+=("$d")
  echo "pair $k: without $a %, with $b % of one core: $d (load at start $(load "$out/$k-plain.txt") / $(load "$out/$k-operator.txt"))"
  echo "  without: $(threads "$out/$k-plain.txt")"
  echo "  with:    $(threads "$out/$k-operator.txt")"
  grep -E "^    (page1|foxglove):" "$out/$k-operator.txt" | sed 's/^ */  /'
done
median=$(printf '%s\n' "${diffs[@]}" | sort -g | awk '{v[NR] = $1} END {if (NR % 2) print v[(NR + 1) / 2]; else printf "%+.3f\n", (v[NR / 2] + v[NR / 2 + 1]) / 2}')
echo "median difference over $pairs pairs of ${duration} s: $median % of one core (target < 0.5); load now $(cut -d' ' -f1-3 /proc/loadavg), $(nproc) cores"
awk -v m="$median" 'BEGIN{exit !(m < 0.5)}'
