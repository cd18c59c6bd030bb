#!/usr/bin/env python3
"""Side-by-side run of tether and the peers (g2o, GTSAM via ../shared/peers/run.sh) on the same
files, on the same machine, one after the other; prints a Markdown table.

usage: python3 benches/compare_peers.py [--repeat 3] [--rounds 1] [--algo gn|lm] [--rust] SPEC...
  SPEC is FILE[:residual[:init]], e.g. ../shared/datasets/se-sync/sphere2500.g2o:lie
  tether runs `target/release/tether optimize FILE --solver ALGO --residual R --init I`
  (build it first with `cargo build --release`); the time compared is optimisation only
  (tether: initialisation + symbolic analysis + iterations; peers: time_opt_s), best of --repeat
  runs in one process for every library (tether's `optimize --repeat`, the peers' own loops).
  --rounds K runs that K times per file, the libraries taking turns (tether, tether on 2
  threads, the peers, then again), and keeps each library's best round: a slow period of the
  machine then has to span every round of one library to bias its time.
  tether also runs with --threads 2 (beside, not in the ratios: the peers run single-threaded).

  --rust: instead of g2o and GTSAM, the Rust crates factrs, apex-solver and tiny-solver
  (benches/peers-rs, built here with cargo, its own workspace). Every library's estimate,
  tether's included, is scored by the one independent evaluator ../shared/peers/objectives.py
  (chi2 under g2o's error and under the log map), so the table compares the same objectives.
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
PEERS_SETUP = os.path.join(ROOT, "..", "shared", "peers", "setup.sh")
OBJECTIVES = os.path.join(ROOT, "..", "shared", "peers", "objectives.py")
RUST_PEERS = os.path.join(HERE, "peers-rs")
RUST_CRATES = ["factrs", "apex-solver", "tiny-solver"]
TETHER = os.path.join(ROOT, "target", "release", "tether")


def faster(a, b, key):
    """The better of two results of one library (either may be None), by the time under `key`."""
    return b if a is None or (b is not None and b[key] < a[key]) else a


def run_tether(path, algo, residual, init, repeat, estimate=None, threads=1):
    """Best of `repeat` solves in one process (`--repeat`), as the peers' harnesses repeat theirs."""
    with tempfile.TemporaryDirectory() as tmp:
        report = os.path.join(tmp, "r.json")
        cmd = [TETHER, "optimize", path, "--solver", algo, "--residual", residual, "--init", init, "--report", report,
               "--threads", str(threads), "--repeat", str(repeat)]
        if estimate:
            cmd += ["-o", estimate]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        with open(report) as f:
            r = json.load(f)
    return {"chi2": r["final_chi2"], "F": r["sesync_f"], "iterations": r["iterations"],
            "time": r["summary"]["total_s"] + r["time_s"]["init"], "converged": r["converged"],
            "init_s": r["time_s"]["init"]}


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


def objectives(python, path, estimate):
    """chi2_g2o, chi2_logmap and F_sesync of `estimate`'s vertices on `path`'s edges."""
    out = subprocess.run([python, OBJECTIVES, path, estimate], check=True, capture_output=True, text=True).stdout
    values = {}
    for token in out.split():
        key, _, value = token.partition("=")
        try:
            values[key] = float(value)
        except ValueError:
            pass
    return values


def run_rust_peers(binary, python, path, algo, repeat, tmp):
    rows = {}
    for crate in RUST_CRATES:
        estimate = os.path.join(tmp, f"{crate}.g2o")
        cmd = [binary, path, "--crate", crate, "--algo", algo, "--repeat", str(repeat), "--estimate", estimate]
        out = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=1800).stdout
        try:
            r = json.loads(out.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            r = {"failed": True, "error": "no output"}
        if not r.get("failed"):
            r.update(objectives(python, path, estimate))
        rows[crate] = r
    return rows


def rust_table(args):
    subprocess.run(["cargo", "build", "--release", "--quiet", "--manifest-path", os.path.join(RUST_PEERS, "Cargo.toml")],
                   check=True)
    binary = os.path.join(RUST_PEERS, "target", "release", "tether-peers-rs")
    python = subprocess.run(["bash", PEERS_SETUP], check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
    heads = " | ".join(f"{c} chi2 g2o / log map · it · s" for c in RUST_CRATES)
    print(f"| dataset | residual | tether chi2 g2o / log map · it · s | {heads} | " + " | ".join(f"{c}/tether" for c in RUST_CRATES) + " |")
    print("|---" * (3 + 2 * len(RUST_CRATES)) + "|")
    for spec in args.specs:
        parts = spec.split(":")
        path, residual = parts[0], (parts[1] if len(parts) > 1 else "g2o")
        name = os.path.splitext(os.path.basename(path))[0]
        with tempfile.TemporaryDirectory() as tmp:
            estimate = os.path.join(tmp, "tether.g2o")
            t = run_tether(path, args.algo, residual, "none", args.repeat, estimate)
            tv = objectives(python, path, estimate)
            peers = run_rust_peers(binary, python, path, args.algo, args.repeat, tmp)

        def cell(r):
            if r.get("failed"):
                return "failed: " + r.get("error", "?")[:80]
            return f"{r['chi2_g2o']:.6g} / {r['chi2_logmap']:.6g} · {r['iterations']} · {r['time_opt_s']:.4f}"

        ratios = " | ".join("—" if r.get("failed") else f"{r['time_opt_s'] / t['time']:.2f}×" for r in peers.values())
        print(f"| {name} | {residual} | {tv['chi2_g2o']:.6g} / {tv['chi2_logmap']:.6g} · {t['iterations']} · {t['time']:.4f} | "
              + " | ".join(cell(r) for r in peers.values()) + f" | {ratios} |")
        sys.stdout.flush()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("specs", nargs="+")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=1, help="interleaved rounds per file; each library's best is kept")
    ap.add_argument("--algo", default="gn", choices=["gn", "lm"])
    ap.add_argument("--rust", action="store_true", help="the Rust crates (benches/peers-rs) instead of g2o and GTSAM")
    args = ap.parse_args()
    if args.rust:
        rust_table(args)
        return
    print("| dataset | residual / init | tether chi2 (F) | it | s | s, 2 threads | g2o chi2 | it | s | GTSAM chi2 | it | s | g2o/tether | GTSAM/tether |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.specs:
        parts = spec.split(":")
        path, residual, init = parts[0], (parts[1] if len(parts) > 1 else "g2o"), (parts[2] if len(parts) > 2 else "none")
        t = t2 = None
        peers = {}
        for _ in range(max(args.rounds, 1)):
            t = faster(t, run_tether(path, args.algo, residual, init, args.repeat), "time")
            if (os.cpu_count() or 1) >= 2:
                t2 = faster(t2, run_tether(path, args.algo, residual, init, args.repeat, threads=2), "time")
            if init == "none":
                for lib, r in run_peers(path, args.algo, args.repeat).items():
                    peers[lib] = faster(peers.get(lib), r, "time_opt_s")
        name = os.path.splitext(os.path.basename(path))[0]

        def cell(lib):
            r = peers.get(lib)
            if not r:
                return "—", "—", "—", None
            return f"{r['final_chi2']:.6g}", str(r["iterations"]), f"{r['time_opt_s']:.4f}", r["time_opt_s"]

        g, gt = cell("g2o"), cell("gtsam")
        ratio = lambda x: f"{x / t['time']:.2f}×" if x else "—"
        chi = f"{t['chi2']:.6g}" + (f" (F {t['F']:.6g})" if residual != "chordal" else "")
        two = f"{t2['time']:.4f}" if t2 else "—"
        print(f"| {name} | {residual} / {init} | {chi} | {t['iterations']} | {t['time']:.4f} | {two} | {g[0]} | {g[1]} | {g[2]} | "
              f"{gt[0]} | {gt[1]} | {gt[2]} | {ratio(g[3])} | {ratio(gt[3])} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
