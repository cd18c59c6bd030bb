#!/usr/bin/env bash
# The standard CLI runs whose output a refactor must keep: every optimize run below and a
# replay, stdout+stderr with times, timestamps and memory masked, into DIR/<name>.txt.
# Compare two builds with `diff -r DIR_BEFORE DIR_AFTER`.
#   benches/standard_runs.sh TETHER_BINARY DIR
set -u
bin=$1 out=$2 data=${TETHER_DATASETS:-../shared/datasets}
mkdir -p "$out"
mask() { sed -E -e 's/(time|cumTime)= [0-9.e+-]+/\1= T/g' \
  -e 's/[0-9]+\.[0-9]+ ?(s|ms|µs)\b/T \1/g' -e 's/time \[s\].*/time [s] T/' \
  -e 's/peak memory.*/peak memory M/' -e 's/process peak [0-9.]+ MiB/process peak M/' -e 's/"(time|seconds|[a-z_]*_s|wall[a-z_]*)": ?[0-9.e+-]+/"\1": T/g'; }
run() { name=$1; shift; "$bin" "$@" >"$out/$name.raw" 2>&1; echo "rc $?" >>"$out/$name.raw"
  mask <"$out/$name.raw" >"$out/$name.txt"; rm "$out/$name.raw"; }
for f in slam-course/intel.g2o slam-course/simulation-pose-landmark.g2o slam-course/simulation-pose-pose.g2o \
  carlone/input_M3500_g2o.g2o carlone/input_M3500b_g2o.g2o carlone/CSAIL_P_toro.graph carlone/input_INTEL_g2o.g2o \
  vertigo/ring.g2o se-sync/torus3D.g2o se-sync/tinyGrid3D.g2o se-sync/smallGrid3D.g2o se-sync/manhattan.g2o \
  se-sync/CSAIL.g2o se-sync/city10000.g2o se-sync/MIT.g2o se-sync/sphere2500.g2o gtsam/pose3example.txt \
  gtsam/noisyToyGraph.txt isam/victoriaPark.txt; do
  run "optimize-$(echo "$f" | tr / _)" optimize "$data/$f" --threads 1
done
run robust-m3500 optimize "$data/carlone/input_M3500_g2o.g2o" --threads 1 --robust loop-closures=dcs:1
run gnc-intel optimize "$data/slam-course/intel.g2o" --threads 1 --gnc tls
run replay-m3500 replay "$data/carlone/input_M3500_g2o.g2o"
run replay-sphere2500 replay "$data/se-sync/sphere2500.g2o"
