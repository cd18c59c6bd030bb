"""The filters beside GraphSLAM on one simulated run, from Python."""

import numpy as np
import pytest

import tether


def aligned_rmse(estimate, truth):
    """RMSE of the positions after the best rotation and translation (Kabsch)."""
    e, t = estimate - estimate.mean(0), truth - truth.mean(0)
    u, _, vt = np.linalg.svd(e.T @ t)
    d = np.sign(np.linalg.det(u @ vt))
    r = (u @ np.diag([1, d]) @ vt).T
    return float(np.sqrt(np.mean(np.sum((e @ r.T - t) ** 2, axis=1))))


def test_runs_are_drawn_from_their_seed():
    assert tether.simulate(seed=3, steps=50).to_json() == tether.simulate(seed=3, steps=50).to_json()
    assert tether.simulate(seed=3, steps=50).to_json() != tether.simulate(seed=4, steps=50).to_json()
    run = tether.simulate(landmarks=20, steps=80, seed=1)
    assert len(run) == 80 and run.true_poses().shape == (81, 3) and run.landmarks().shape == (20, 2)


def test_every_family_on_the_same_run():
    run = tether.simulate(seed=3, steps=300)
    results = {r.method: r for r in tether.compare_methods(run, ["ekf", "ukf", "seif", "fastslam1", "fastslam2", "graph", "isam"])}
    truth = run.true_poses()
    for name, r in results.items():
        assert r.poses.shape == truth.shape
        # the library's ATE is the aligned RMSE of the positions it returned
        assert r.ate == pytest.approx(aligned_rmse(r.poses[:, :2], truth[:, :2]), rel=1e-6), name
        np.testing.assert_allclose(r.position_errors, np.linalg.norm(r.poses[:, :2] - truth[:, :2], axis=1), atol=1e-12)
        assert r.ate < 0.5, name
        # tether.ate on the returned poses is the comparison's own score
        assert tether.ate(r.poses, truth)["ate_rmse"] == pytest.approx(r.ate, rel=1e-9), name
    # the incremental smoother tracks the batch GraphSLAM solution
    assert results["isam"].ate == pytest.approx(results["graph"].ate, rel=0.1)


def test_one_method_at_a_time_is_the_comparison_s_own_run():
    run = tether.simulate(seed=2, steps=150)
    together = {r.method: r for r in tether.compare_methods(run, ["ekf", "ukf", "seif", "fastslam1", "graph", "isam"])}
    alone = {"ekf": tether.ekf_slam(run), "ukf": tether.ukf_slam(run), "seif": tether.seif(run),
             "fastslam1": tether.fastslam(run, version=1), "graph": tether.graph_slam(run),
             "isam": tether.graph_slam(run, incremental=True)}
    for name, r in alone.items():
        assert r.method == name
        np.testing.assert_array_equal(r.poses, together[name].poses)
    with pytest.raises(ValueError, match="`version`"):
        tether.fastslam(run, version=3)


def test_bad_arguments_are_refused():
    run = tether.simulate(steps=10)
    with pytest.raises(ValueError, match='no method "kalman"'):
        tether.compare_methods(run, ["kalman"])
    with pytest.raises(ValueError, match="at least 1"):
        tether.simulate(steps=0)
    with pytest.raises(ValueError, match=r"`truth`: expected shape \(N, 3\)"):
        tether.ate(np.zeros((5, 3)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="`align`"):
        tether.ate(np.zeros((5, 3)), np.zeros((5, 3)), align="affine")
    with pytest.raises(ValueError, match="detection"):
        tether.simulate(detection=1.5)
