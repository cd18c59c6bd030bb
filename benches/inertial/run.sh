#!/usr/bin/env bash
# tether fuse against GTSAM (ISAM2 + CombinedImuFactor + GPSFactor, the Python wheel) on the
# KITTI IMU + GPS data GTSAM ships and on a simulated run, same machine, same run: per-update
# time, final chi2 (each library's own cost), the trajectories' RMS difference and, for the
# simulated run, each one's ATE against the truth.
# usage: benches/inertial/run.sh [TETHER_BIN] [WORK_DIR]
set -eu
here=$(cd "$(dirname "$0")" && pwd)
bin=$(realpath "${1:-$here/../../target/release/tether}")
work=${2:-$(mktemp -d)}
py=$("$here/../../../shared/peers/setup.sh" | tail -n 1)
data=$("$py" -c 'import gtsam, os; print(os.path.join(os.path.dirname(gtsam.__file__), "Data"))')
export OMP_NUM_THREADS=1
cd "$work"
"$bin" import gtsam-kitti "$data/KittiEquivBiasedImu.txt" "$data/KittiGps_converted.txt" \
  "$data/KittiEquivBiasedImu_metadata.txt" -o kitti.log
"$bin" simulate --inertial --duration 300 --seed 3 -o sim.log
# KITTI: a weak rotation prior around the heading of the first displacement (the importer's
# start), the example's bias prior; keyframes at the fixes (the interval covers GPS gaps).
kitti=(--keyframe-interval 2 --prior-rotation-sigma 0.3 --prior-position-sigma 1 --prior-velocity-sigma 1 --prior-gyro-bias-sigma 5e-5)
isam2=(--relinearize-threshold 0.1 --relinearize-skip 10 --wildfire-threshold 1e-3 --extra-iterations 0)
for run in kitti sim; do
  if [ $run = kitti ]; then opts=("${kitti[@]}"); fuse_extra=(--max-imu-gap 1); else opts=(); fuse_extra=(); fi
  echo "== $run"
  "$bin" fuse $run.log -o $run.tether.tum "${opts[@]}" "${fuse_extra[@]}" --report $run.tether.json | sed 's/^/tether (default):     /'
  "$bin" fuse $run.log -o $run.tether-isam2.tum "${opts[@]}" "${fuse_extra[@]}" "${isam2[@]}" --report $run.tether-isam2.json | sed 's/^/tether (ISAM2-like):  /'
  "$py" "$here/gtsam_fuse.py" $run.log --output $run.gtsam.tum "${opts[@]}" --json | sed 's/^/gtsam (ISAM2 0.1\/10): /'
  "$py" "$here/gtsam_fuse.py" $run.log --output $run.gtsam-1e-2.tum "${opts[@]}" --relinearize-threshold 1e-2 --relinearize-skip 1 --json | sed 's/^/gtsam (1e-2\/1):      /'
  for est in tether tether-isam2; do
    for ref in gtsam gtsam.batch; do
      printf '%-28s' "$est vs $ref:"; "$bin" eval $run.$est.tum $run.$ref.tum --align none | grep ATE
    done
  done
  if [ $run = sim ]; then
    for est in tether tether-isam2 gtsam gtsam.batch; do
      printf '%-28s' "$est vs truth:"; "$bin" eval $run.$est.tum sim.log --align none | grep ATE
    done
  fi
done
