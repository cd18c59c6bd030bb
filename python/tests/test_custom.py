"""Factors written in Python: one at a time and vectorised, against the built-in factor."""

import numpy as np
import pytest

import tether
from test_graph import chain, guess

INFO = np.diag([400.0, 400.0, 2500.0])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def between_one(z):
    """g2o's SE(2) between residual, (x, y, θ) of Z⁻¹ Xᵢ⁻¹ Xⱼ, for one factor."""
    zinv = tether.Pose2(*z).inverse()

    def residual(values):
        xi, xj = values
        e = zinv * xi.between(xj)
        return np.array([e.x, e.y, e.theta])

    return residual


def between_many(z):
    """The same for n factors at once: `xi`, `xj` are (n, 3) rows (x, y, θ), `rows` the
    factors' rows in `z`."""

    def compose(a, b):
        c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
        return np.c_[a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1], wrap(a[:, 2] + b[:, 2])]

    def inverse(a):
        c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
        return np.c_[-c * a[:, 0] - s * a[:, 1], s * a[:, 0] - c * a[:, 1], -a[:, 2]]

    zinv = inverse(z)

    def residual(slots, rows):
        xi, xj = slots
        return compose(zinv[rows], compose(inverse(xi), xj))

    return residual


def graphs(n=80):
    truth, edges, z = chain(n)
    built_in, one, many = tether.FactorGraph(), tether.FactorGraph(), tether.FactorGraph()
    for g in (built_in, one, many):
        g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
    built_in.add_between_pose2_many(edges[:, 0], edges[:, 1], z, INFO)
    for (i, j), zi in zip(edges, z):
        one.add_custom([int(i), int(j)], between_one(zi), INFO)
    counted = between_many(z)
    calls = []

    def residual(slots, rows):
        calls.append(len(rows))
        return counted(slots, rows)

    many.add_custom_many(edges, residual, INFO)
    return truth, built_in, one, many, calls


def test_python_factors_reach_the_built_in_optimum():
    truth, built_in, one, many, _ = graphs()
    values = guess(truth)
    assert one.chi2(values) == pytest.approx(built_in.chi2(values), rel=1e-12)
    assert many.chi2(values) == pytest.approx(built_in.chi2(values), rel=1e-12)
    reference, summary = tether.optimize(built_in, values)
    for g in (one, many):
        result, s = tether.optimize(g, values)
        assert s.converged
        assert s.final_chi2 == pytest.approx(summary.final_chi2, rel=1e-8)
        np.testing.assert_allclose(result.poses2()[1], reference.poses2()[1], atol=1e-7)
    np.testing.assert_allclose(tether.Marginals(many, reference).marginal(40),
                               tether.Marginals(built_in, reference).marginal(40), rtol=1e-5)


def test_a_vectorised_block_costs_a_fixed_number_of_calls():
    truth, _, _, many, calls = graphs(120)
    values = guess(truth)
    tether.Marginals(many, values)  # one linearisation: r, then ± h on 3 + 3 coordinates
    assert calls == [len(many) - 1] * (1 + 2 * 6)  # each call with every factor


def test_the_smoother_takes_python_factors():
    truth, edges, z = chain(40, loops=False)
    s = tether.Smoother(relinearize_threshold=0.0, relinearize_skip=1, extra_iterations=5)
    g, v = tether.FactorGraph(), tether.Values()
    g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
    v.insert(0, tether.Pose2())
    s.update(g, v)
    for (i, j), zi in zip(edges, z):
        g, v = tether.FactorGraph(), tether.Values()
        g.add_custom([int(i), int(j)], between_one(zi), INFO)
        v.insert(int(j), s.at(int(i)) * tether.Pose2(*zi))
        s.update(g, v)
    # odometry alone: the estimate is the odometry composed
    expected = tether.Pose2()
    for zi in z:
        expected = expected * tether.Pose2(*zi)
    np.testing.assert_allclose(s.at(39).vector(), expected.vector(), atol=1e-6)


def test_failing_callbacks_raise_with_their_message():
    g, v = tether.FactorGraph(), tether.Values()
    v.insert(0, tether.Pose2())

    def broken(values):
        raise RuntimeError("no sensor model yet")

    g.add_custom([0], broken, np.eye(3))
    with pytest.raises(tether.SolveError, match="broken.*no sensor model yet"):
        tether.optimize(g, v)
    g2 = tether.FactorGraph()
    g2.add_custom([0], lambda values: np.zeros(2), np.eye(3))
    with pytest.raises(tether.SolveError, match=r"returned shape \[2\], expected \[3\]"):
        tether.optimize(g2, v)
    with pytest.raises(TypeError, match="`residual`: expected a function"):
        g2.add_custom([0], 3.0, np.eye(3))
    with pytest.raises(ValueError, match="refused"):
        g2.add_custom([0], broken, -np.eye(3))
    with pytest.raises(ValueError, match=r"`keys`: expected shape \(N, K\)"):
        g2.add_custom_many([0, 1], broken, np.eye(3))
    assert len(g2) == 1
