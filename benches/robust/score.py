#!/usr/bin/env python3
"""Scores one robust run against the clean optimum.

usage: score.py CLEAN.g2o ESTIMATE.g2o CORRUPTED.g2o ADDED [REPORT.json]

Prints `deviation precision recall`: the RMS position difference (m) of the estimate's
vertices from the clean optimum's, and, when the report lists the rejected loop closures
(`gnc_rejected` for GNC, `down_weighted` for a kernel; by file line), their precision and recall against the ADDED planted ones
(the corrupted file's last ADDED edge lines, where `tether corrupt` appends them); `-`
where the run rejects nothing by name.
"""
import json
import math
import sys

VERTEX = {"VERTEX_SE2": 2, "VERTEX2": 2, "VERTEX_SE3:QUAT": 3, "VERTEX3": 3}


def positions(path):
    out = {}
    for line in open(path):
        t = line.split()
        if t and t[0] in VERTEX:
            xyz = [float(x) for x in t[2 : 2 + VERTEX[t[0]]]]
            out[int(t[1])] = xyz + [0.0] * (3 - len(xyz))
    return out


def edge_lines(path):
    return [n for n, line in enumerate(open(path), 1) if line.startswith("EDGE")]


def main():
    clean, estimate, corrupted, added = sys.argv[1:5]
    a, b = positions(clean), positions(estimate)
    keys = sorted(set(a) & set(b))
    if not keys:
        sys.exit(f"{estimate}: no vertex shared with {clean}")
    dev = math.sqrt(sum(sum((x - y) ** 2 for x, y in zip(a[k], b[k])) for k in keys) / len(keys))
    precision = recall = "-"
    if len(sys.argv) > 5:
        report = json.load(open(sys.argv[5]))
        rejected = report.get("gnc_rejected", report.get("down_weighted"))
        if rejected is not None:
            planted = set(edge_lines(corrupted)[-int(added):]) if int(added) else set()
            got = {e["line"] for e in rejected}
            hits = len(got & planted)
            precision = "%.3f" % (hits / len(got) if got else 1.0)
            recall = "%.3f" % (hits / len(planted) if planted else 1.0)
    print(f"{dev:.3g} {precision} {recall}")


main()
