#!/usr/bin/env bash
# Robust back ends on false loop closures: Vertigo-style random outliers from `tether corrupt`
# (seeded) on the shared files at 10/30/50 % of the edges; each method's RMS position
# deviation from the clean optimum, the precision/recall of its rejected set (GNC), its own
# wall time (load included) — one markdown row per run. With PEERS=1, on the same corrupted
# files: GTSAM's GncLMOptimizer (TLS, the odometry as known inliers, from the file's values)
# and g2o with DCS on the closures from its odometry guess (each under PEER_TIMEOUT s).
# usage: benches/robust/run.sh [TETHER_BIN] [WORK_DIR]   (FILES, FRACTIONS, SEED override)
set -eu
here=$(cd "$(dirname "$0")" && pwd)
bin=$(realpath "${1:-$here/../../target/release/tether}")
work=${2:-$(mktemp -d)}
mkdir -p "$work"
data=$here/../../../shared/datasets
files=${FILES:-"carlone/input_M3500_g2o.g2o g2o/manhattanOlson3500.g2o g2o/intel.g2o se-sync/city10000.g2o se-sync/sphere2500.g2o"}
fractions=${FRACTIONS:-"0.1 0.3 0.5"}
seed=${SEED:-3}
methods=("dcs:--robust loop-closures=dcs:1" "gnc-tls:--gnc tls" "gnc-gm:--gnc geman-mcclure")
[ "${PEERS:-0}" = 1 ] && py=$("$here/../../../shared/peers/setup.sh" | tail -n 1)
cd "$work"
echo "| file | outliers | method | deviation (m) | precision | recall | time (s) |"
echo "|---|---|---|---|---|---|---|"
for f in $files; do
  name=$(basename "$f" .g2o)
  "$bin" optimize "$data/$f" --threads 1 -o "$name.clean.g2o" > /dev/null
  for x in $fractions; do
    c=$name.$x.g2o
    added=$("$bin" corrupt "$data/$f" "$c" --outliers "$x" --seed "$seed" | sed -E 's/.* with ([0-9]+) false.*/\1/')
    for m in "${methods[@]}"; do
      label=${m%%:*}; read -r -a args <<< "${m#*:}"
      out=$name.$x.$label
      if "$bin" optimize "$c" "${args[@]}" --threads 1 -o "$out.g2o" --report "$out.json" > "$out.log" 2>&1; then
        t=$(python3 -c 'import json,sys; print("%.2f" % json.load(open(sys.argv[1]))["time_s"]["total"])' "$out.json")
        read -r dev p r <<< "$(python3 "$here/score.py" "$name.clean.g2o" "$out.g2o" "$c" "$added" "$out.json")"
      else
        dev=failed; p=-; r=-; t=-
      fi
      echo "| $name | $x | tether $label | $dev | $p | $r | $t |"
    done
    if [ "${PEERS:-0}" = 1 ]; then
      for peer in "gtsam_gnc:GTSAM GncLMOptimizer (TLS)" "g2o_dcs:g2o DCS (odometry guess)"; do
        script=${peer%%:*}; label=${peer#*:}
        out=$name.$x.$script
        if timeout "${PEER_TIMEOUT:-600}" "$py" "$here/$script.py" "$c" "$out.g2o" "$out.json" > "$out.log" 2>&1; then
          t=$(python3 -c 'import json,sys; print("%.2f" % json.load(open(sys.argv[1]))["time_s"]["total"])' "$out.json")
          read -r dev p r <<< "$(python3 "$here/score.py" "$name.clean.g2o" "$out.g2o" "$c" "$added" "$out.json")"
        else
          dev="failed or > ${PEER_TIMEOUT:-600} s"; p=-; r=-; t=-
        fi
        echo "| $name | $x | $label | $dev | $p | $r | $t |"
      done
    fi
  done
done
