"""The incremental smoother from Python: equal to the batch optimum, removals, marginals."""

import numpy as np
import pytest

import tether

from test_graph import chain

INFO = np.diag([400.0, 400.0, 2500.0])


def exact_smoother():
    return tether.Smoother(relinearize_threshold=0.0, relinearize_skip=1, wildfire_threshold=0.0,
                           extra_iterations=10)


def stream(smoother, truth, edges, z):
    """Pose by pose: the prior, then each pose's edges to earlier poses; returns factor ids."""
    ids = {}
    for k in range(len(truth)):
        g, v = tether.FactorGraph(), tether.Values()
        if k == 0:
            g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
            v.insert(0, tether.Pose2())
        mine = [n for n, (i, j) in enumerate(edges) if j == k]
        for n in mine:
            g.add_between_pose2(int(edges[n, 0]), k, tether.Pose2(*z[n]), INFO)
        if k > 0:
            v.insert(k, smoother.at(k - 1) * tether.Pose2(*z[mine[0]]))
        report = smoother.update(g, v)
        assert len(g) == 0  # the factors moved into the smoother
        ids.update(zip(mine, report.factor_ids))
    return ids


def batch(truth, edges, z, skip=()):
    g = tether.FactorGraph()
    g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
    keep = [n for n in range(len(edges)) if n not in skip]
    g.add_between_pose2_many(edges[keep, 0], edges[keep, 1], z[keep], INFO)
    v = tether.Values()
    v.insert_poses2(np.arange(len(truth)), np.array([p.vector() for p in truth]))
    return g, tether.optimize(g, v, tether.Options(function_tolerance=1e-12))


def test_streamed_estimate_is_the_batch_optimum():
    truth, edges, z = chain(150)
    s = exact_smoother()
    stream(s, truth, edges, z)
    g, (optimum, summary) = batch(truth, edges, z)
    assert s.chi2() == pytest.approx(summary.final_chi2, rel=1e-8)
    np.testing.assert_allclose(s.estimate().poses2()[1], optimum.poses2()[1], atol=1e-7)
    # the smoother's joint marginal of a loop closure's ends is the batch one
    m = tether.Marginals(g, optimum)
    np.testing.assert_allclose(s.joint_marginal([3, 140]), m.joint([3, 140]), rtol=1e-5, atol=1e-12)


def test_removing_a_closure_gives_the_batch_optimum_without_it():
    truth, edges, z = chain(100)
    s = exact_smoother()
    ids = stream(s, truth, edges, z)
    closure = len(truth) + 3  # an edge past the odometry: a loop closure
    report = s.update(tether.FactorGraph(), tether.Values(), remove=[ids[closure]])
    assert report.factor_ids == []
    _, (optimum, summary) = batch(truth, edges, z, skip={closure})
    assert s.chi2() == pytest.approx(summary.final_chi2, rel=1e-8)


def test_a_refused_update_leaves_the_smoother_as_it_was():
    truth, edges, z = chain(30, loops=False)
    s = exact_smoother()
    stream(s, truth, edges, z)
    before = s.estimate().poses2()[1]
    g = tether.FactorGraph()
    g.add_between_pose2(3, 999, tether.Pose2(), INFO)  # 999 has no value
    with pytest.raises(KeyError, match="999 has no value"):
        s.update(g, tether.Values())
    assert len(g) == 1  # refused before the factors moved
    with pytest.raises(KeyError, match="factor 123456 is not in the smoother"):
        s.update(tether.FactorGraph(), tether.Values(), remove=[123456])
    again = tether.Values()
    again.insert(5, tether.Pose2())
    with pytest.raises(KeyError, match="5 already has a value"):
        s.update(tether.FactorGraph(), again)
    np.testing.assert_array_equal(s.estimate().poses2()[1], before)
    assert len(s) == 30


def test_a_closure_gate_holds_back_a_closure_until_the_evidence_agrees():
    # Odometry says 1 m where the robot drove 2 m; the closure says 2 m.
    s = tether.Smoother()
    g, v = tether.FactorGraph(), tether.Values()
    g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
    g.add_between_pose2(0, 1, tether.Pose2(1.0, 0.0, 0.0), np.eye(3) * 100.0)
    v.insert(0, tether.Pose2())
    v.insert(1, tether.Pose2(1.0, 0.0, 0.0))
    s.update(g, v)
    closure = tether.FactorGraph()
    closure.add_between_pose2(0, 1, tether.Pose2(2.0, 0.0, 0.0), np.eye(3) * 100.0)
    # r = 1 m against variances 0.01 (odometry) + 0.01 (closure).
    assert tether.innovation_distance(s, closure) == pytest.approx(50.0, rel=1e-9)
    gate = tether.ClosureGate(retest_every=2)
    gate.offer(7, closure)
    assert len(closure) == 0
    gate.update(s)
    fix = tether.FactorGraph()
    fix.add_prior_pose2(1, tether.Pose2(2.0, 0.0, 0.0), np.eye(3) * 1e4)
    s.update(fix, tether.Values())
    gate.update(s)
    report = gate.finish(s)
    assert (report.admitted, report.held_back, report.readmitted, report.tests) == ([7], [], 1, 2)
    with pytest.raises(ValueError, match="finished"):
        gate.update(s)
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        tether.ClosureGate(probability=1.0)
    two = tether.FactorGraph()
    two.add_between_pose2(0, 1, tether.Pose2(), np.eye(3))
    two.add_between_pose2(0, 1, tether.Pose2(), np.eye(3))
    with pytest.raises(ValueError, match="one factor"):
        tether.ClosureGate().offer(1, two)
    assert len(two) == 2
