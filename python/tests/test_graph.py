"""Building graphs: one factor at a time and in bulk from arrays, and what is refused."""

import doctest

import numpy as np
import pytest

import tether
from tether import noise

rng = np.random.default_rng(3)


def chain(n, loops=True):
    """A noisy 2D walk of `n` poses: its truth, odometry and loop-closure edges."""
    truth = [tether.Pose2()]
    for _ in range(n - 1):
        truth.append(truth[-1] * tether.Pose2(1.0, 0.0, rng.normal(scale=0.3)))
    edges = [(i, i + 1) for i in range(n - 1)]
    if loops:
        edges += [(i, i + 17) for i in range(0, n - 17, 5)]
    z = np.array([(truth[i].between(truth[j]) * tether.Pose2(*rng.normal(scale=0.02, size=3))).vector()
                  for i, j in edges])
    return truth, np.array(edges, dtype=np.uint64), z


def guess(truth):
    values = tether.Values()
    keys = np.arange(len(truth))
    values.insert_poses2(keys, np.array([p.vector() for p in truth]) + rng.normal(scale=0.1, size=(len(truth), 3)))
    return values


def test_doc_examples():
    for module in (tether, tether.noise):
        assert doctest.testmod(module).failed == 0


def test_bulk_and_one_by_one_give_the_same_graph():
    truth, edges, z = chain(120)
    info = np.broadcast_to(np.diag([400.0, 400.0, 2500.0]), (len(edges), 3, 3))
    bulk, single = tether.FactorGraph(), tether.FactorGraph()
    ids = bulk.add_between_pose2_many(edges[:, 0], edges[:, 1], z, info)
    for (i, j), zi, om in zip(edges, z, info):
        single.add_between_pose2(int(i), int(j), tether.Pose2(*zi), om)
    for g in (bulk, single):
        g.add_prior_pose2(0, tether.Pose2(), np.eye(3) * 1e6)
    assert len(ids) == len(edges) and len(bulk) == len(single) == len(edges) + 1
    values = guess(truth)
    assert bulk.chi2(values) == single.chi2(values)
    a, sa = tether.optimize(bulk, values)
    b, sb = tether.optimize(single, values)
    assert sa.converged and sa.final_chi2 == sb.final_chi2 and sa.iterations == sb.iterations
    np.testing.assert_array_equal(a.poses2()[1], b.poses2()[1])
    # optimize leaves its input as it was and returns new values
    assert values.poses2()[1][5, 0] != a.poses2()[1][5, 0]


def test_bulk_converts_ints_strides_and_one_shared_information():
    truth, edges, z = chain(40, loops=False)
    padded = np.zeros((len(z), 6))
    padded[:, ::2] = z  # a strided view
    g1, g2 = tether.FactorGraph(), tether.FactorGraph()
    g1.add_between_pose2_many(edges[:, 0].astype(np.int64), list(edges[:, 1]), padded[:, ::2], np.eye(3, dtype=int))
    g2.add_between_pose2_many(edges[:, 0], edges[:, 1], np.ascontiguousarray(z), np.tile(np.eye(3), (len(z), 1, 1)))
    values = guess(truth)
    assert g1.chi2(values) == g2.chi2(values)


def test_refused_input_names_the_parameter_and_adds_nothing():
    truth, edges, z = chain(30, loops=False)
    g = tether.FactorGraph()
    with pytest.raises(ValueError, match=r"`measurements`: expected shape \(29, 3\), got \[29, 2\]"):
        g.add_between_pose2_many(edges[:, 0], edges[:, 1], z[:, :2], np.eye(3))
    with pytest.raises(TypeError, match="`i`: expected integer keys, got dtype float64"):
        g.add_between_pose2_many(edges[:, 0].astype(float), edges[:, 1], z, np.eye(3))
    with pytest.raises(ValueError, match="`i`: a key is negative"):
        g.add_between_pose2_many(-np.ones(29, dtype=int), edges[:, 1], z, np.eye(3))
    with pytest.raises(TypeError, match="`information`: expected an array of numbers, got str"):
        g.add_between_pose2_many(edges[:, 0], edges[:, 1], z, "eye")
    bad = np.tile(np.eye(3), (29, 1, 1))
    bad[17] = np.diag([100.0, 100.0, -1.0])  # indefinite
    with pytest.raises(ValueError, match="row 17: .*refused"):
        g.add_between_pose2_many(edges[:, 0], edges[:, 1], z, bad)
    nan = z.copy()
    nan[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"`measurements`: row 4, entry 1 is NaN"):
        g.add_between_pose2_many(edges[:, 0], edges[:, 1], nan, np.eye(3))
    assert len(g) == 0
    with pytest.raises(ValueError, match="refused"):
        g.add_prior_pose2(0, tether.Pose2(), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"`noise`: expected shape \(3, 3\)"):
        g.add_prior_pose2(0, tether.Pose2(), np.eye(2))
    with pytest.raises(ValueError, match="`kernel`"):
        g.add_prior_pose2(0, tether.Pose2(), noise.Robust("hubber", noise.Isotropic.sigma(3, 1)))
    with pytest.raises(ValueError, match="`residual`"):
        g.add_prior_pose2(0, tether.Pose2(), np.eye(3), residual="chordal2")
    assert len(g) == 0


def test_values_refuse_repeats_and_wrong_kinds():
    v = tether.Values()
    v.insert(1, tether.Pose2())
    with pytest.raises(KeyError, match="already has a value"):
        v.insert(1, tether.Pose2())
    with pytest.raises(KeyError, match="nothing was inserted"):
        v.insert_poses2([2, 3, 1], np.zeros((3, 3)))
    assert len(v) == 1
    with pytest.raises(TypeError, match="is a Pose2, not a Point2"):
        v.update(1, [0.0, 1.0])
    with pytest.raises(KeyError, match="x4 has no value"):
        v.at(tether.symbol("x", 4))
    v.insert(7, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(v.at(7), [1.0, 2.0, 3.0])
    assert list(v.keys()) == [1, 7]


def test_bearing_and_range_bearing_residuals():
    # a pose at (1, 0) heading 0.3 sees a landmark at (2, 1): range √2, bearing π/4 − 0.3
    v = tether.Values()
    v.insert(0, tether.Pose2(1, 0, 0.3))
    v.insert(1, [2.0, 1.0])
    g = tether.FactorGraph()
    g.add_bearing(0, 1, 0.4, [[100.0]])
    assert g.chi2(v) == pytest.approx(100 * (np.pi / 4 - 0.3 - 0.4) ** 2, rel=1e-12)
    g = tether.FactorGraph()
    g.add_range_bearing(0, 1, 1.5, 0.4, np.diag([4.0, 100.0]))
    assert g.chi2(v) == pytest.approx(4 * (np.sqrt(2) - 1.5) ** 2 + 100 * (np.pi / 4 - 0.7) ** 2, rel=1e-12)
    with pytest.raises(ValueError, match=r"`noise`: expected shape \(1, 1\)"):
        g.add_bearing(0, 1, 0.4, np.eye(2))
