"""tether for Python: factor-graph SLAM on tether's Rust solvers.

>>> import numpy as np, tether
>>> graph, values = tether.FactorGraph(), tether.Values()
>>> _ = graph.add_prior_pose2(0, tether.Pose2(), tether.noise.Diagonal.sigmas([0.1, 0.1, 0.05]))
>>> _ = graph.add_between_pose2(0, 1, tether.Pose2(1, 0, 0), np.eye(3))
>>> values.insert(0, tether.Pose2(0.2, 0.1, 0.1)); values.insert(1, tether.Pose2(0.9, -0.2, 0))
>>> result, summary = tether.optimize(graph, values)
>>> round(result.at(1).x, 6), summary.converged
(1.0, True)

Keys are integers (``symbol('x', 1)`` gives GTSAM's layout). Noise models are information
matrices (numpy) or the models of :mod:`tether.noise`. SE(3) tangent vectors and information
matrices are ordered ``(translation, rotation)``, as in g2o (GTSAM puts the rotation first).
"""

from . import noise
from ._tether import (
    FactorGraph,
    FusedRun,
    InertialRun,
    LoadError,
    Marginals,
    MethodResult,
    Options,
    PipelineResult,
    Pose2,
    Pose3,
    PreintegratedImu,
    Rot2,
    Rot3,
    Run,
    Smoother,
    ClosureGate,
    GateReport,
    innovation_distance,
    SolveError,
    Summary,
    UpdateReport,
    Values,
    ate,
    compare_methods,
    fuse_inertial,
    key_name,
    load,
    optimize,
    optimize_file,
    save,
    simulate,
    simulate_inertial,
    symbol,
)



def ekf_slam(run, unknown_correspondences=False):
    """EKF-SLAM on a simulated `run` (see :func:`compare_methods`)."""
    return compare_methods(run, ["ekf"], unknown_correspondences)[0]


def ukf_slam(run):
    """UKF-SLAM on `run` (known correspondences)."""
    return compare_methods(run, ["ukf"])[0]


def seif(run, unknown_correspondences=False):
    """The sparse extended information filter on `run`."""
    return compare_methods(run, ["seif"], unknown_correspondences)[0]


def fastslam(run, version=2, unknown_correspondences=False):
    """FastSLAM 1.0 or 2.0 on `run`."""
    if version not in (1, 2):
        raise ValueError(f"`version`: expected 1 or 2, got {version!r}")
    return compare_methods(run, [f"fastslam{version}"], unknown_correspondences)[0]


def graph_slam(run, incremental=False):
    """GraphSLAM on `run`: batch, or kept current step by step by the incremental smoother."""
    return compare_methods(run, ["isam" if incremental else "graph"])[0]


__all__ = [
    "FactorGraph",
    "FusedRun",
    "InertialRun",
    "LoadError",
    "Marginals",
    "MethodResult",
    "Options",
    "PipelineResult",
    "Pose2",
    "Pose3",
    "PreintegratedImu",
    "Rot2",
    "Rot3",
    "Run",
    "Smoother",
    "ClosureGate",
    "GateReport",
    "innovation_distance",
    "SolveError",
    "Summary",
    "UpdateReport",
    "Values",
    "ate",
    "compare_methods",
    "ekf_slam",
    "fastslam",
    "fuse_inertial",
    "graph_slam",
    "key_name",
    "load",
    "noise",
    "optimize",
    "optimize_file",
    "save",
    "seif",
    "simulate",
    "simulate_inertial",
    "symbol",
    "ukf_slam",
]
