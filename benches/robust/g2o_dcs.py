#!/usr/bin/env python3
"""g2o 2.3 (pip `g2opy`) with DCS (phi = 1) on the loop closures of a g2o pose graph, from its
odometry guess (g2o's -guessOdometry: the edges between consecutive ids), Levenberg-Marquardt
with g2o's CLI stopping rule (gain 1e-6, 100 iterations) — g2o's recipe for outlier closures.

usage: g2o_dcs.py CORRUPTED.g2o OUT.g2o REPORT.json

Writes the estimate (g2o) and `{"time_s": {"total": …}}` (initialize_optimization, the
guess and optimize(); loading excluded) for benches/robust/score.py.
"""
import json
import sys
import time

import g2opy as g2o


def main():
    path, out, report = sys.argv[1:4]
    is3d = any(line.startswith("VERTEX_SE3") for line in open(path))
    opt = g2o.SparseOptimizer()
    solver = g2o.BlockSolverSE3(g2o.LinearSolverEigenSE3()) if is3d else g2o.BlockSolverSE2(g2o.LinearSolverEigenSE2())
    algorithm = g2o.OptimizationAlgorithmLevenberg(solver)
    opt.set_algorithm(algorithm)
    if not opt.load(path):
        sys.exit("g2o failed to load " + path)
    first = min(opt.vertices())
    opt.vertex(first).set_fixed(True)
    kernels = []
    for edge in opt.edges():
        a, b = (v.id() for v in edge.vertices())
        if abs(a - b) != 1:
            kernel = g2o.RobustKernelDCS(1.0)
            edge.set_robust_kernel(kernel)
            kernels.append(kernel)
    term = g2o.SparseOptimizerTerminateAction()
    term.set_gain_threshold(1e-6)
    term.set_max_iterations(100)
    opt.add_post_iteration_action(term)
    t0 = time.perf_counter()
    opt.initialize_optimization()
    opt.compute_initial_guess(g2o.EstimatePropagatorCostOdometry(opt))
    opt.optimize(100)
    seconds = time.perf_counter() - t0
    opt.save(out)
    json.dump({"time_s": {"total": seconds}}, open(report, "w"))


main()
