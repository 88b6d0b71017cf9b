#!/usr/bin/env bash
# Time the overlapping Allan deviation of a 6 h, 1 kHz, six-axis static recording
# (benches/allan.rs). Target: < 10 s per full six-axis run on the 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo bench --bench allan -- --warm-up-time 1 --measurement-time 30 "$@"
