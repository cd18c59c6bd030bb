#!/usr/bin/env bash
# The million-pose run of the scale issue: generate a 1e6-pose Manhattan graph and optimise it
# with the default settings (--init auto, --ordering auto), printing the summary (time split,
# ordering and both candidates' factors, peak memory) and the wall-clock and peak resident
# memory of the whole command. Needs about 6 GB of memory and 270 MB of disk in $DIR.
#   bash benches/million.sh [POSES] [DIR]
set -euo pipefail
poses=${1:-1000000}
dir=${2:-${TMPDIR:-/tmp}}
cargo build --release --quiet
tether=target/release/tether
graph="$dir/manhattan_$poses.g2o"
/usr/bin/time -f "generate: %e s wall, %M KB peak" "$tether" generate manhattan --poses "$poses" -o "$graph"
/usr/bin/time -f "optimize: %e s wall, %M KB peak" "$tether" optimize "$graph" | grep -v '^iteration='
rm -f "$graph"
