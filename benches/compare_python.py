#!/usr/bin/env python3
"""tether from Python, measured beside the CLI and GTSAM's Python wheel in the same run.

usage: python benches/compare_python.py [--shared ../shared/datasets] [--cli target/release/tether]
(with `pip install ./python gtsam` in the running Python; build the CLI with
`cargo build --release`). Prints one line per measurement; best of --repeat runs.

- load + optimize from Python vs the CLI's own solve time on the same file (M3500, city10000);
- GTSAM's Pose2SLAMExample and PlanarSLAMExample: tether's solve vs GTSAM's LM;
- a 10⁵-factor graph built from arrays;
- gating a loop-closure candidate against the smoother's joint marginal;
- the cost per factor of a linearisation: built-in, Python one at a time, Python vectorised.
"""
import argparse
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import tether
from tether import noise

REPO = Path(__file__).resolve().parents[1]


def best(f, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return min(times), out


def cli_solve_seconds(cli, path):
    """The CLI's own `time [s] total` (the solve, as the Python summary's total_time)."""
    text = subprocess.run([cli, "optimize", str(path), "--threads", "1", "--init", "none"],
                          capture_output=True, text=True, check=True).stdout
    return float(re.search(r"time \[s\]\s+total ([0-9.e-]+)", text).group(1))


def files(args):
    for rel in ("carlone/input_M3500_g2o.g2o", "se-sync/city10000.g2o"):
        path = Path(args.shared) / rel
        if not path.is_file():
            print(f"SKIPPED {rel}: not in {args.shared}")
            continue
        graph, values = tether.load(path)
        load_s, _ = best(lambda: tether.load(path), args.repeat)
        solve_s, (_, summary) = best(lambda: tether.optimize(graph, values), args.repeat)
        cli = min(cli_solve_seconds(args.cli, path) for _ in range(args.repeat))
        print(f"{path.name}: python optimize {solve_s:.4f} s (summary total {summary.total_time:.4f} s), "
              f"CLI solve {cli:.4f} s, ratio {solve_s / cli:.2f}; load {load_s:.3f} s; "
              f"chi2 {summary.final_chi2:.6e}, {summary.iterations} iterations")


def pose2_example(lib):
    odometry = [(1, 2, (2, 0, 0)), (2, 3, (2, 0, math.pi / 2)), (3, 4, (2, 0, math.pi / 2)),
                (4, 5, (2, 0, math.pi / 2)), (5, 2, (2, 0, math.pi / 2))]
    initial = {1: (0.5, 0.0, 0.2), 2: (2.3, 0.1, -0.2), 3: (4.1, 0.1, math.pi / 2),
               4: (4.0, 2.0, math.pi), 5: (2.1, 2.1, -math.pi / 2)}
    if lib == "gtsam":
        import gtsam
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        g.add(gtsam.PriorFactorPose2(1, gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.3, 0.3, 0.1]))))
        for i, j, z in odometry:
            g.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*z), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.2, 0.2, 0.1]))))
        for k, p in initial.items():
            v.insert(k, gtsam.Pose2(*p))
        return lambda: gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
    g, v = tether.FactorGraph(), tether.Values()
    g.add_prior_pose2(1, tether.Pose2(), noise.Diagonal.sigmas([0.3, 0.3, 0.1]), residual="lie")
    for i, j, z in odometry:
        g.add_between_pose2(i, j, tether.Pose2(*z), noise.Diagonal.sigmas([0.2, 0.2, 0.1]), residual="lie")
    for k, p in initial.items():
        v.insert(k, tether.Pose2(*p))
    return lambda: tether.optimize(g, v)


def planar_example(lib):
    sightings = [(1, 1, 45.0, math.sqrt(8.0)), (2, 1, 90.0, 2.0), (3, 2, 90.0, 2.0)]
    poses = {1: (-0.25, 0.2, 0.15), 2: (2.3, 0.1, -0.2), 3: (4.1, 0.1, 0.1)}
    points = {1: (1.8, 2.1), 2: (4.1, 1.8)}
    x, l = (lambda i: tether.symbol("x", i)), (lambda i: tether.symbol("l", i))
    if lib == "gtsam":
        import gtsam
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        g.add(gtsam.PriorFactorPose2(x(1), gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.3, 0.3, 0.1]))))
        for i in (1, 2):
            g.add(gtsam.BetweenFactorPose2(x(i), x(i + 1), gtsam.Pose2(2, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.2, 0.2, 0.1]))))
        for i, j, deg, r in sightings:
            g.add(gtsam.BearingRangeFactor2D(x(i), l(j), gtsam.Rot2.fromDegrees(deg), r,
                                             gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.2]))))
        for k, p in poses.items():
            v.insert(x(k), gtsam.Pose2(*p))
        for k, p in points.items():
            v.insert(l(k), np.array(p))
        return lambda: gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
    g, v = tether.FactorGraph(), tether.Values()
    g.add_prior_pose2(x(1), tether.Pose2(), noise.Diagonal.sigmas([0.3, 0.3, 0.1]), residual="lie")
    for i in (1, 2):
        g.add_between_pose2(x(i), x(i + 1), tether.Pose2(2, 0, 0), noise.Diagonal.sigmas([0.2, 0.2, 0.1]), residual="lie")
    for i, j, deg, r in sightings:
        g.add_range_bearing(x(i), l(j), r, math.radians(deg), noise.Diagonal.sigmas([0.2, 0.1]))
    for k, p in poses.items():
        v.insert(x(k), tether.Pose2(*p))
    for k, p in points.items():
        v.insert(l(k), p)
    return lambda: tether.optimize(g, v)


def manhattan_edges():
    """manhattan1000's EDGE_SE2 lines by their larger pose id: (i, j, (x, y, θ), Ω)."""
    edges = {}
    for line in (REPO / "datasets" / "manhattan1000.g2o").read_text().splitlines():
        f = line.split()
        if f and f[0] == "EDGE_SE2":
            i, j = int(f[1]), int(f[2])
            info = np.array([[float(f[6]), float(f[7]), float(f[8])], [float(f[7]), float(f[9]), float(f[10])],
                             [float(f[8]), float(f[10]), float(f[11])]])
            edges.setdefault(max(i, j), []).append((i, j, tuple(map(float, f[3:6])), info))
    return edges


def streaming_example(lib):
    """Pose2ISAM2Example's protocol on manhattan1000: one update per pose with its odometry
    and loop closures (ISAM2's relinearizeThreshold 0.1, relinearizeSkip 1 on both sides)."""
    edges = manhattan_edges()
    if lib == "gtsam":
        import gtsam

        def run():
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(0.1)
            params.relinearizeSkip = 1
            isam = gtsam.ISAM2(params)
            for k in range(1000):
                g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
                if k == 0:
                    g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
                    v.insert(0, gtsam.Pose2())
                for i, j, z, info in edges.get(k, []):
                    g.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*z), gtsam.noiseModel.Gaussian.Information(info)))
                    if j == k and i == k - 1:
                        v.insert(k, isam.calculateEstimatePose2(i).compose(gtsam.Pose2(*z)))
                isam.update(g, v)
        return run

    def run():
        s = tether.Smoother(relinearize_threshold=0.1, relinearize_skip=1)
        for k in range(1000):
            g, v = tether.FactorGraph(), tether.Values()
            if k == 0:
                g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6, residual="lie")
                v.insert(0, tether.Pose2())
            for i, j, z, info in edges.get(k, []):
                g.add_between_pose2(i, j, tether.Pose2(*z), info, residual="lie")
                if j == k and i == k - 1:
                    v.insert(k, s.at(i) * tether.Pose2(*z))
            s.update(g, v)
    return run


def examples(args):
    try:
        import gtsam  # noqa: F401
    except ImportError:
        print("SKIPPED examples: gtsam not installed")
        return
    for name, make, repeat in (("Pose2SLAMExample solve", pose2_example, 100),
                               ("PlanarSLAMExample solve", planar_example, 100),
                               ("Pose2ISAM2Example protocol on manhattan1000 (1000 updates)", streaming_example, 1)):
        ours, _ = best(make("tether"), args.repeat * repeat)
        theirs, _ = best(make("gtsam"), args.repeat * repeat)
        print(f"{name}: tether {ours * 1e6:.1f} µs, GTSAM {theirs * 1e6:.1f} µs, ratio {ours / theirs:.2f}")


def bulk(args):
    n = 100_000
    i, j = np.arange(n), np.arange(1, n + 1)
    z = np.tile([1.0, 0.0, 0.01], (n, 1))
    build_s, _ = best(lambda: tether.FactorGraph().add_between_pose2_many(i, j, z, np.eye(3)), args.repeat)
    print(f"10^5 SE(2) between factors from arrays: {build_s:.4f} s")


def gating(args):
    """manhattan1000 streamed pose by pose into the smoother (its edges parsed here), then one
    candidate closure between two poses gated by the Mahalanobis distance of its error under
    their joint marginal."""
    edges = manhattan_edges()
    s = tether.Smoother()
    for k in range(1000):
        g, v = tether.FactorGraph(), tether.Values()
        if k == 0:
            g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
            v.insert(0, tether.Pose2())
        for i, j, z, info in edges.get(k, []):
            g.add_between_pose2(i, j, tether.Pose2(*z), info)
            if j == k and i == k - 1:
                v.insert(k, s.at(i) * tether.Pose2(*z))
        s.update(g, v)
    a_key, b_key = 120, 870
    candidate = s.at(a_key).between(s.at(b_key)) * tether.Pose2(0.05, -0.02, 0.01)

    def gate():
        sigma = s.joint_marginal([a_key, b_key])
        a, b = s.at(a_key), s.at(b_key)
        e = candidate.between(a.between(b)).log()
        # first order, right perturbations: e ≈ −Ad(b⁻¹a) δa + δb
        t = b.inverse() * a
        c, sn = math.cos(t.theta), math.sin(t.theta)
        adjoint = np.array([[c, -sn, t.y], [sn, c, -t.x], [0.0, 0.0, 1.0]])
        j = np.hstack([-adjoint, np.eye(3)])
        s_e = j @ sigma @ j.T + np.eye(3) * 0.01
        return float(e @ np.linalg.solve(s_e, e))

    gate_s, d2 = best(gate, args.repeat * 20)
    marginal_s, _ = best(lambda: s.joint_marginal([a_key, b_key]), args.repeat * 20)
    print(f"gating a closure candidate x{a_key}–x{b_key} on manhattan1000 streamed into the smoother: "
          f"{gate_s * 1e3:.3f} ms (joint marginal {marginal_s * 1e3:.3f} ms), Mahalanobis² {d2:.2f}")


def per_factor(args):
    sys.path.insert(0, str(REPO / "python" / "tests"))
    from test_custom import INFO, between_many, between_one
    from test_graph import chain, guess

    truth, edges, z = chain(2000)
    values = guess(truth)
    built_in, one, many = tether.FactorGraph(), tether.FactorGraph(), tether.FactorGraph()
    built_in.add_between_pose2_many(edges[:, 0], edges[:, 1], z, INFO)
    for (i, j), zi in zip(edges, z):
        one.add_custom([int(i), int(j)], between_one(zi), INFO)
    many.add_custom_many(edges, between_many(z), INFO)
    for name, g in (("built-in", built_in), ("python, one at a time", one), ("python, vectorised", many)):
        g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
        t, _ = best(lambda: tether.Marginals(g, values), args.repeat)
        print(f"one linearisation + factorisation + marginals of {len(g)} factors, {name}: "
              f"{t * 1e3:.2f} ms ({t / len(g) * 1e6:.2f} µs per factor)")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--shared", default=str(REPO.parent / "shared" / "datasets"))
    p.add_argument("--cli", default=str(REPO / "target" / "release" / "tether"))
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    files(args)
    examples(args)
    bulk(args)
    gating(args)
    per_factor(args)


if __name__ == "__main__":
    main()
