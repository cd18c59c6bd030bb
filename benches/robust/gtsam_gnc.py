#!/usr/bin/env python3
"""GTSAM 4.3's GncLMOptimizer (truncated least squares) on a g2o pose graph, the odometry
(edges between consecutive ids) and a gauge prior on the first pose as known inliers, from
the file's values — GTSAM's recipe for outlier loop closures.

usage: gtsam_gnc.py CORRUPTED.g2o OUT.g2o REPORT.json

Writes the estimate (g2o) and a report in the shape `tether optimize --report` uses for
the fields benches/robust/score.py reads: `gnc_rejected` (the file lines of the edges whose
final weight is below ½) and `time_s.total` (optimizer construction and optimize(), file
reading excluded).
"""
import json
import sys
import time

import gtsam


def main():
    path, out, report = sys.argv[1:4]
    is3d = any(line.startswith("VERTEX_SE3") for line in open(path))
    graph, initial = gtsam.readG2o(path, is3d)
    edge_lines = [n for n, line in enumerate(open(path), 1) if line.startswith("EDGE")]
    assert graph.size() == len(edge_lines), "one factor per EDGE line"
    known = [i for i in range(graph.size()) if abs(graph.at(i).keys()[0] - graph.at(i).keys()[1]) == 1]
    first = min(initial.keys())
    if is3d:
        noise = gtsam.noiseModel.Diagonal.Sigmas([1e-6] * 6)
        graph.add(gtsam.PriorFactorPose3(first, initial.atPose3(first), noise))
    else:
        noise = gtsam.noiseModel.Diagonal.Sigmas([1e-6] * 3)
        graph.add(gtsam.PriorFactorPose2(first, initial.atPose2(first), noise))
    known.append(graph.size() - 1)
    t0 = time.perf_counter()
    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers(known)
    optimizer = gtsam.GncLMOptimizer(graph, initial, params)
    result = optimizer.optimize()
    seconds = time.perf_counter() - t0
    weights = optimizer.getWeights()
    rejected = [
        {"line": edge_lines[i], "weight": float(weights[i])}
        for i in range(len(edge_lines))
        if weights[i] < 0.5
    ]
    file_graph = gtsam.NonlinearFactorGraph()
    for i in range(len(edge_lines)):
        file_graph.add(graph.at(i))
    gtsam.writeG2o(file_graph, result, out)
    json.dump({"gnc_rejected": rejected, "time_s": {"total": seconds}}, open(report, "w"))


main()
