#!/usr/bin/env python3
"""Side-by-side run of GTSAM's ISAM2 (../shared/peers/gtsam_isam2.py) and `tether replay` on the
same files, one after the other on the same machine, with the same streaming protocol (pose i
arrives with every edge whose newest pose is i; relinearize threshold 0.1, skip 10). Prints a
Markdown table of per-step times and final chi2.

usage: python3 benches/compare_isam2.py [--relin 0.1] [--skip 10] FILE[:residual]... 2> RUN.jsonl
       python3 benches/compare_isam2.py --table-from RUN.jsonl
  residual is tether's --residual (default lie: GTSAM's log-map cost, so the chi2 compare).
  Build first: cargo build --release
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PEERS = os.path.join(ROOT, "..", "shared", "peers")
TETHER = os.path.join(ROOT, "target", "release", "tether")


def peer_python():
    out = subprocess.run([os.path.join(PEERS, "setup.sh")], check=True, capture_output=True, text=True)
    return out.stdout.strip().splitlines()[-1]


def run_isam2(py, path, relin, skip):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run([py, os.path.join(PEERS, "gtsam_isam2.py"), path, "--relin", str(relin),
                          "--skip", str(skip), "--json"], check=True, capture_output=True, text=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_tether(path, residual, relin, skip):
    with tempfile.TemporaryDirectory() as tmp:
        report = os.path.join(tmp, "r.json")
        subprocess.run([TETHER, "replay", path, "--residual", residual, "--relinearize-threshold", str(relin),
                        "--relinearize-skip", str(skip), "--report", report], check=True, stdout=subprocess.DEVNULL)
        with open(report) as f:
            return json.load(f)


def table(rows):
    print("| file | ISAM2 mean ms | ISAM2 max ms | ISAM2 total s | ISAM2 chi2 | tether mean ms | tether max ms "
          "| tether total s | tether chi2 | batch optimum | tether vs optimum | mean ratio | max ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, g, t in rows:
        # The batch optimum: tether's LM from the file's values or from the replay's estimate,
        # whichever is lower (from the file's values LM stops in a worse minimum on torus3D).
        best = min(t["batch_chi2"], t["warm_batch_chi2"])
        print(f"| {name} | {g['time_step_mean_ms']:.3f} | {g['time_step_max_ms']:.1f} | {g['time_total_s']:.2f} "
              f"| {g['final_chi2']:.4f} | {t['mean_ms']:.3f} | {t['max_ms']:.1f} | {t['total_s']:.2f} "
              f"| {t['final_chi2']:.4f} | {best:.4f} | {100 * (t['final_chi2'] / best - 1):+.3f} % "
              f"| {t['mean_ms'] / g['time_step_mean_ms']:.2f} | {t['max_ms'] / g['time_step_max_ms']:.2f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("specs", nargs="*")
    ap.add_argument("--relin", type=float, default=0.1)
    ap.add_argument("--skip", type=int, default=10)
    ap.add_argument("--table-from", help="print the table of an earlier run's JSON lines (its stderr)")
    args = ap.parse_args()
    if args.table_from:
        with open(args.table_from) as f:
            runs = [json.loads(line) for line in f if line.strip()]
        table([(os.path.basename(r["file"]), r["isam2"], r["tether"]) for r in runs])
        return
    py = peer_python()
    rows = []
    for spec in args.specs:
        path, _, residual = spec.partition(":")
        residual = residual or "lie"
        g = run_isam2(py, path, args.relin, args.skip)
        t = run_tether(path, residual, args.relin, args.skip)
        rows.append((os.path.basename(path), g, t))
        print(json.dumps({"file": path, "isam2": g, "tether": {k: v for k, v in t.items() if k != "step_ms"}}),
              file=sys.stderr, flush=True)
    table(rows)


if __name__ == "__main__":
    main()
