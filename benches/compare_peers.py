#!/usr/bin/env python3
"""Side-by-side run of tether and the peers (g2o, GTSAM via ../shared/peers/run.sh) on the same
files, on the same machine, one after the other; prints a Markdown table.

usage: python3 benches/compare_peers.py [--repeat 3] [--algo gn|lm] SPEC...
  SPEC is FILE[:residual[:init]], e.g. ../shared/datasets/se-sync/sphere2500.g2o:lie
  tether runs `target/release/tether optimize FILE --solver ALGO --residual R --init I`
  (build it first with `cargo build --release`); the time compared is optimisation only
  (tether: initialisation + symbolic analysis + iterations; peers: time_opt_s), best of --repeat.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PEERS = os.path.join(ROOT, "..", "shared", "peers", "run.sh")
TETHER = os.path.join(ROOT, "target", "release", "tether")


def run_tether(path, algo, residual, init, repeat):
    best = None
    with tempfile.TemporaryDirectory() as tmp:
        report = os.path.join(tmp, "r.json")
        for _ in range(repeat):
            cmd = [TETHER, "optimize", path, "--solver", algo, "--residual", residual, "--init", init, "--report", report]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            with open(report) as f:
                r = json.load(f)
            t = r["summary"]["total_s"] + r["time_s"]["init"]
            if best is None or t < best["time"]:
                best = {"chi2": r["final_chi2"], "F": r["sesync_f"], "iterations": r["iterations"], "time": t + r["time_s"]["init"],
                        "converged": r["converged"], "init_s": r["time_s"]["init"]}
    return best


def run_peers(path, algo, repeat):
    out = subprocess.run(["bash", PEERS, path, "--", "--algo", algo, "--repeat", str(repeat)],
                         check=False, capture_output=True, text=True).stdout
    rows = {}
    for line in out.splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if r.get("failed"):
            rows[r.get("lib", "?")] = None
            continue
        rows["g2o" if r["lib"].startswith("g2o") else "gtsam"] = r
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("specs", nargs="+")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--algo", default="gn", choices=["gn", "lm"])
    args = ap.parse_args()
    print("| dataset | residual / init | tether chi2 (F) | it | s | g2o chi2 | it | s | GTSAM chi2 | it | s | g2o/tether | GTSAM/tether |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.specs:
        parts = spec.split(":")
        path, residual, init = parts[0], (parts[1] if len(parts) > 1 else "g2o"), (parts[2] if len(parts) > 2 else "none")
        t = run_tether(path, args.algo, residual, init, args.repeat)
        peers = run_peers(path, args.algo, args.repeat) if init == "none" else {}
        name = os.path.splitext(os.path.basename(path))[0]

        def cell(lib):
            r = peers.get(lib)
            if not r:
                return "—", "—", "—", None
            return f"{r['final_chi2']:.6g}", str(r["iterations"]), f"{r['time_opt_s']:.4f}", r["time_opt_s"]

        g, gt = cell("g2o"), cell("gtsam")
        ratio = lambda x: f"{x / t['time']:.2f}×" if x else "—"
        chi = f"{t['chi2']:.6g}" + (f" (F {t['F']:.6g})" if residual != "chordal" else "")
        print(f"| {name} | {residual} / {init} | {chi} | {t['iterations']} | {t['time']:.4f} | {g[0]} | {g[1]} | {g[2]} | "
              f"{gt[0]} | {gt[1]} | {gt[2]} | {ratio(g[3])} | {ratio(gt[3])} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
