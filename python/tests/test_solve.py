"""optimize, Marginals and files, checked against GTSAM on the same file in the same run."""

import numpy as np
import pytest

import tether
from tether import noise


def test_manhattan_reaches_gtsams_optimum(manhattan):
    gtsam = pytest.importorskip("gtsam")
    graph, initial = gtsam.readG2o(str(manhattan), False)
    file_factors = gtsam.NonlinearFactorGraph(graph)
    graph.add(gtsam.PriorFactorPose2(0, initial.atPose2(0), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(0)
    peer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()

    g, values = tether.load(manhattan, residual="lie")  # GTSAM's residual
    result, summary = tether.optimize(g, values, tether.Options(function_tolerance=1e-10))
    assert summary.converged
    assert summary.final_chi2 == pytest.approx(2 * file_factors.error(peer), rel=1e-9)
    keys, poses = result.poses2()
    theirs = np.array([[peer.atPose2(int(k)).x(), peer.atPose2(int(k)).y(), peer.atPose2(int(k)).theta()]
                       for k in keys])
    assert np.abs(poses - theirs).max() < 1e-5


def test_summary_matches_the_graph(manhattan):
    g, values = tether.load(manhattan)
    for algorithm in ("lm", "gn", "dogleg"):
        result, summary = tether.optimize(g, values, tether.Options(algorithm=algorithm))
        assert summary.converged, summary
        assert summary.initial_chi2 == pytest.approx(g.chi2(values), rel=1e-12)
        assert summary.final_chi2 == pytest.approx(g.chi2(result), rel=1e-12)
        assert summary.final_error == pytest.approx(g.error(result), rel=1e-12)
        assert summary.chi2_per_iteration[-1] == pytest.approx(summary.final_chi2, rel=1e-12)
        assert summary.final_chi2 == pytest.approx(1044.4293419, rel=1e-9)  # tether optimize's
    assert '"stop_reason"' in summary.to_json()


def test_marginals_of_a_two_pose_chain_are_the_inverse_hessian():
    # Prior Ω = I on x0, between x0→x1 with Ω = I at the identity: H = [[2I, −I], [−I, I]].
    g, v = tether.FactorGraph(), tether.Values()
    g.add_prior_pose2(0, tether.Pose2(), np.eye(3))
    g.add_between_pose2(0, 1, tether.Pose2(), noise.Gaussian.covariance(np.eye(3)))
    v.insert(0, tether.Pose2())
    v.insert(1, tether.Pose2())
    m = tether.Marginals(g, v)
    h = np.block([[2 * np.eye(3), -np.eye(3)], [-np.eye(3), np.eye(3)]])
    np.testing.assert_allclose(m.joint([0, 1]), np.linalg.inv(h), atol=1e-12)
    np.testing.assert_allclose(m.marginal(1), 2 * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(m.marginal_world(1), 2 * np.eye(3), atol=1e-12)
    with pytest.raises(KeyError, match="5 has no value"):
        m.marginal(5)


def test_save_and_load_round_trip(manhattan, tmp_path):
    g, values = tether.load(manhattan)
    result, summary = tether.optimize(g, values)
    out = tmp_path / "out.g2o"
    tether.save(out, g, result)
    g2, v2 = tether.load(out)
    assert len(g2) == len(g) and len(v2) == len(result)
    assert g2.chi2(v2) == pytest.approx(summary.final_chi2, rel=1e-6)
    tether.save(tmp_path / "again.g2o", g2, v2)
    assert (tmp_path / "again.g2o").read_bytes() == out.read_bytes()
    for name, fmt in (("out.graph", None), ("out.isam", "isam")):
        tether.save(tmp_path / name, g, result, format=fmt)
        g3, v3 = tether.load(tmp_path / name)
        assert len(g3) == len(g)
        assert g3.chi2(result) == pytest.approx(summary.final_chi2, rel=1e-6)
    with pytest.raises(ValueError, match="`format`"):
        tether.save(tmp_path / "x.g2o", g, result, format="csv")


def test_bad_files_and_options_are_refused(tmp_path):
    bad = tmp_path / "bad.g2o"
    bad.write_text("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0\n")
    with pytest.raises(tether.LoadError, match="bad.g2o:2"):
        tether.load(bad)
    with pytest.raises(OSError):
        tether.load(tmp_path / "missing.g2o")
    with pytest.raises(ValueError, match="no option `max_iters`"):
        tether.Options(max_iters=3)
    with pytest.raises(ValueError, match="`algorithm`"):
        tether.Options(algorithm="newton")
    with pytest.raises(ValueError):
        tether.Options(max_iterations=0)


def test_a_factor_on_a_variable_without_a_value_fails_the_solve():
    g, v = tether.FactorGraph(), tether.Values()
    g.add_prior_pose2(0, tether.Pose2(), np.eye(3))
    g.add_between_pose2(0, 1, tether.Pose2(1, 0, 0), np.eye(3))
    v.insert(0, tether.Pose2())
    with pytest.raises(tether.SolveError, match="1"):
        tether.optimize(g, v)


def test_the_readme_example_runs(monkeypatch):
    from conftest import REPO

    text = (REPO / "README.md").read_text()
    block = text.split("```python\n", 1)[1].split("```\n", 1)[0]
    monkeypatch.chdir(REPO)
    exec(compile(block, "README.md", "exec"), {})


def test_the_examples_run():
    import runpy

    from conftest import REPO

    for example in sorted((REPO / "python" / "examples").glob("*.py")):
        runpy.run_path(str(example), run_name="__main__")


def test_optimize_file_runs_the_cli_recipe(manhattan):
    graph, estimate, result = tether.optimize_file(manhattan, certify=True)
    assert result.init in ("none", "chordal") and result.init_reason
    assert result.summary.converged and result.certified is True
    assert result.final_chi2 == pytest.approx(graph.chi2(estimate), rel=1e-12)
    assert result.objectives["chi2_g2o"] == pytest.approx(result.final_chi2, rel=1e-12)
    assert result.likely_local_minimum is None and result.final_cost == result.final_chi2
    # from the file's own guess the pipeline's solve is tether.optimize's
    _, none_estimate, none_result = tether.optimize_file(manhattan, init="none")
    g, v = tether.load(manhattan)
    direct, summary = tether.optimize(g, v)
    assert none_result.summary.final_chi2 == summary.final_chi2
    np.testing.assert_array_equal(none_estimate.poses2()[1], direct.poses2()[1])
    with pytest.raises(ValueError, match="`init`"):
        tether.optimize_file(manhattan, init="best")
    with pytest.raises(ValueError, match="`gnc`"):
        tether.optimize_file(manhattan, gnc="huber")
