"""GTSAM's own Python examples ported to tether, each run beside the `gtsam` wheel in the same
test: the same optima and the same marginal covariances (both computed here, not recorded).

tether's residual is GTSAM's where it matters (`residual="lie"` on poses; range and bearing
on landmarks, with the information matrix over `(range, bearing)` where GTSAM's noise is over
`(bearing, range)`)."""

import math

import numpy as np
import pytest

import tether
from conftest import shared_dataset
from tether import noise

gtsam = pytest.importorskip("gtsam")


def gtsam_lm(graph, initial):
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(0)
    params.setMaxIterations(200)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()


TIGHT = tether.Options(function_tolerance=1e-12, gradient_tolerance=1e-12, step_tolerance=1e-14)


def pose2_rows(values, keys):
    return np.array([[values.atPose2(k).x(), values.atPose2(k).y(), values.atPose2(k).theta()] for k in keys])


def test_pose2_slam_example():
    prior_sigmas, odometry_sigmas = [0.3, 0.3, 0.1], [0.2, 0.2, 0.1]
    odometry = [(1, 2, (2, 0, 0)), (2, 3, (2, 0, math.pi / 2)), (3, 4, (2, 0, math.pi / 2)),
                (4, 5, (2, 0, math.pi / 2)), (5, 2, (2, 0, math.pi / 2))]  # the last closes the loop
    initial = {1: (0.5, 0.0, 0.2), 2: (2.3, 0.1, -0.2), 3: (4.1, 0.1, math.pi / 2),
               4: (4.0, 2.0, math.pi), 5: (2.1, 2.1, -math.pi / 2)}

    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorPose2(1, gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.array(prior_sigmas))))
    for i, j, z in odometry:
        g.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*z), gtsam.noiseModel.Diagonal.Sigmas(np.array(odometry_sigmas))))
    for k, p in initial.items():
        v.insert(k, gtsam.Pose2(*p))
    theirs = gtsam_lm(g, v)
    their_marginals = gtsam.Marginals(g, theirs)

    tg, tv = tether.FactorGraph(), tether.Values()
    tg.add_prior_pose2(1, tether.Pose2(), noise.Diagonal.sigmas(prior_sigmas), residual="lie")
    for i, j, z in odometry:
        tg.add_between_pose2(i, j, tether.Pose2(*z), noise.Diagonal.sigmas(odometry_sigmas), residual="lie")
    for k, p in initial.items():
        tv.insert(k, tether.Pose2(*p))
    ours, summary = tether.optimize(tg, tv, TIGHT)
    marginals = tether.Marginals(tg, ours)

    assert summary.final_error == pytest.approx(g.error(theirs), rel=1e-6, abs=1e-12)
    np.testing.assert_allclose(ours.poses2()[1], pose2_rows(theirs, range(1, 6)), atol=1e-6)
    for k in range(1, 6):
        np.testing.assert_allclose(marginals.marginal(k), their_marginals.marginalCovariance(k), rtol=1e-6, atol=1e-10)


def test_planar_slam_example():
    x, l = (lambda i: tether.symbol("x", i)), (lambda i: tether.symbol("l", i))
    assert x(1) == gtsam.symbol("x", 1)
    sightings = [(1, 1, 45.0, math.sqrt(8.0)), (2, 1, 90.0, 2.0), (3, 2, 90.0, 2.0)]
    poses = {1: (-0.25, 0.2, 0.15), 2: (2.3, 0.1, -0.2), 3: (4.1, 0.1, 0.1)}
    points = {1: (1.8, 2.1), 2: (4.1, 1.8)}
    bearing_sigma, range_sigma = 0.1, 0.2

    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorPose2(x(1), gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.3, 0.3, 0.1]))))
    for i in (1, 2):
        g.add(gtsam.BetweenFactorPose2(x(i), x(i + 1), gtsam.Pose2(2, 0, 0),
                                       gtsam.noiseModel.Diagonal.Sigmas(np.array([0.2, 0.2, 0.1]))))
    for i, j, degrees, r in sightings:
        g.add(gtsam.BearingRangeFactor2D(x(i), l(j), gtsam.Rot2.fromDegrees(degrees), r,
                                         gtsam.noiseModel.Diagonal.Sigmas(np.array([bearing_sigma, range_sigma]))))
    for k, p in poses.items():
        v.insert(x(k), gtsam.Pose2(*p))
    for k, p in points.items():
        v.insert(l(k), np.array(p))
    theirs = gtsam_lm(g, v)
    their_marginals = gtsam.Marginals(g, theirs)

    tg, tv = tether.FactorGraph(), tether.Values()
    tg.add_prior_pose2(x(1), tether.Pose2(), noise.Diagonal.sigmas([0.3, 0.3, 0.1]), residual="lie")
    for i in (1, 2):
        tg.add_between_pose2(x(i), x(i + 1), tether.Pose2(2, 0, 0), noise.Diagonal.sigmas([0.2, 0.2, 0.1]),
                             residual="lie")
    for i, j, degrees, r in sightings:
        tg.add_range_bearing(x(i), l(j), r, math.radians(degrees), noise.Diagonal.sigmas([range_sigma, bearing_sigma]))
    for k, p in poses.items():
        tv.insert(x(k), tether.Pose2(*p))
    for k, p in points.items():
        tv.insert(l(k), p)
    ours, summary = tether.optimize(tg, tv, TIGHT)
    marginals = tether.Marginals(tg, ours)

    assert summary.final_error == pytest.approx(g.error(theirs), rel=1e-6, abs=1e-12)
    for k in poses:
        np.testing.assert_allclose(ours.at(x(k)).vector(), pose2_rows(theirs, [x(k)])[0], atol=1e-6)
        np.testing.assert_allclose(marginals.marginal(x(k)), their_marginals.marginalCovariance(x(k)),
                                   rtol=1e-6, atol=1e-10)
    for k in points:
        np.testing.assert_allclose(ours.at(l(k)), theirs.atPoint2(l(k)), atol=1e-6)
        np.testing.assert_allclose(marginals.marginal(l(k)), their_marginals.marginalCovariance(l(k)),
                                   rtol=1e-6, atol=1e-10)


def test_pose2_isam2_example():
    """Pose2ISAM2Example's protocol (a square driven with noisy odometry, the loop detected by
    proximity), streamed into tether's smoother and GTSAM's ISAM2 side by side."""
    rng = np.random.default_rng(42)
    prior_sigmas = np.array([0.3, 0.3, math.radians(5)])
    odometry_sigmas = np.array([0.2, 0.2, math.radians(5)])
    true_odometry = [(2, 0, 0)] + [(2, 0, math.pi / 2)] * 4
    measured = [rng.multivariate_normal(z, np.diag(odometry_sigmas ** 2)) for z in true_odometry]

    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.1)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    smoother = tether.Smoother(relinearize_threshold=0.0, relinearize_skip=1, wildfire_threshold=0.0,
                               extra_iterations=10)
    all_factors = gtsam.NonlinearFactorGraph()
    g_noise = gtsam.noiseModel.Diagonal.Sigmas(odometry_sigmas)

    for i, z in enumerate(measured):
        gg, gv, tg, tv = gtsam.NonlinearFactorGraph(), gtsam.Values(), tether.FactorGraph(), tether.Values()
        if i == 0:
            gg.add(gtsam.PriorFactorPose2(1, gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(prior_sigmas)))
            gv.insert(1, gtsam.Pose2(0.5, 0.0, 0.2))
            tg.add_prior_pose2(1, tether.Pose2(), noise.Diagonal.sigmas(prior_sigmas), residual="lie")
            tv.insert(1, tether.Pose2(0.5, 0.0, 0.2))
        # the example's loop test: the predicted pose within 0.8 m and 25° of an earlier one
        last = smoother.at(i + 1) if i > 0 else tether.Pose2(0.5, 0.0, 0.2)
        predicted = last * tether.Pose2(*z)
        loop = next((k for k in range(1, i + 1)
                     if np.all(np.abs(smoother.at(k).vector()[:2] - predicted.vector()[:2]) <= 0.8)
                     and abs(smoother.at(k).theta - predicted.theta) <= math.radians(25)), None) if i > 0 else None
        j = loop if loop else i + 2
        gg.add(gtsam.BetweenFactorPose2(i + 1, j, gtsam.Pose2(*z), g_noise))
        tg.add_between_pose2(i + 1, j, tether.Pose2(*z), noise.Diagonal.sigmas(odometry_sigmas), residual="lie")
        if not loop:
            gv.insert(i + 2, gtsam.Pose2(*predicted.vector()))
            tv.insert(i + 2, predicted)
        all_factors.push_back(gg)
        isam.update(gg, gv)
        smoother.update(tg, tv)
    assert loop == 2  # the square closes on pose 2, as in GTSAM's example

    keys = list(range(1, 6))
    theirs = pose2_rows(isam.calculateEstimate(), keys)
    optimum = gtsam_lm(all_factors, isam.calculateEstimate())
    # tether's smoother relinearises everything and iterates: the batch optimum; ISAM2 with
    # the example's threshold 0.1 and one pass per update stays within millimetres of it.
    np.testing.assert_allclose(smoother.estimate().poses2()[1], pose2_rows(optimum, keys), atol=1e-6)
    assert np.abs(theirs - pose2_rows(optimum, keys)).max() < 1e-2
    their_marginals = gtsam.Marginals(all_factors, optimum)
    for k in keys:
        np.testing.assert_allclose(smoother.marginal_covariance(k), their_marginals.marginalCovariance(k),
                                   rtol=1e-5, atol=1e-10)


def test_pose3_slam_example_g2o_on_sphere2500():
    path = shared_dataset("se-sync/sphere2500.g2o")
    graph, initial = gtsam.readG2o(str(path), True)
    file_factors = gtsam.NonlinearFactorGraph(graph)
    first = min(initial.keys())
    graph.add(gtsam.PriorFactorPose3(first, initial.atPose3(first), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    theirs = gtsam_lm(graph, initial)

    tg, tv = tether.load(path, residual="lie")
    ours, summary = tether.optimize(tg, tv, tether.Options(function_tolerance=1e-12))
    assert summary.converged
    assert summary.final_error == pytest.approx(file_factors.error(theirs), rel=1e-6)
    keys, rows = ours.poses3()
    t = np.array([theirs.atPose3(int(k)).translation() for k in keys])
    # the gauges differ (GTSAM's prior vs tether's fixed first pose): compare relative poses
    ours_rel = rows[:, :3] - rows[0, :3]
    np.testing.assert_allclose(ours_rel, t - t[0], atol=1e-4)


def test_pose3_marginals_match_gtsams_with_the_tangent_halves_swapped():
    """A 3D loop of four poses: GTSAM orders Pose3's tangent (rotation, translation), tether
    (translation, rotation); the covariances agree once the halves are swapped."""
    rng = np.random.default_rng(5)
    rot_sigma, t_sigma = np.array([0.05, 0.05, 0.1]), np.array([0.2, 0.2, 0.1])
    swap = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
    truth = [tether.Pose3.exp(np.r_[2.0 * k, 0.5 * k, 0.1 * k, 0.1, -0.2, 0.3 * k]) for k in range(4)]
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)]

    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    tg, tv = tether.FactorGraph(), tether.Values()
    prior_g = gtsam.noiseModel.Diagonal.Sigmas(np.r_[rot_sigma, t_sigma] / 10)
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(truth[0].matrix()), prior_g))
    tg.add_prior_pose3(0, truth[0], noise.Diagonal.sigmas(np.r_[t_sigma, rot_sigma] / 10), residual="lie")
    for i, j in edges:
        z = truth[i].between(truth[j]) * tether.Pose3.exp(rng.normal(scale=0.02, size=6))
        g.add(gtsam.BetweenFactorPose3(i, j, gtsam.Pose3(z.matrix()), gtsam.noiseModel.Diagonal.Sigmas(np.r_[rot_sigma, t_sigma])))
        tg.add_between_pose3(i, j, z, noise.Diagonal.sigmas(np.r_[t_sigma, rot_sigma]), residual="lie")
    for k, p in enumerate(truth):
        guess = p * tether.Pose3.exp(rng.normal(scale=0.05, size=6))
        v.insert(k, gtsam.Pose3(guess.matrix()))
        tv.insert(k, guess)
    theirs = gtsam_lm(g, v)
    ours, summary = tether.optimize(tg, tv, TIGHT)
    assert summary.final_error == pytest.approx(g.error(theirs), rel=1e-6)
    their_marginals, marginals = gtsam.Marginals(g, theirs), tether.Marginals(tg, ours)
    for k in range(4):
        np.testing.assert_allclose(ours.at(k).matrix(), theirs.atPose3(k).matrix(), atol=1e-6)
        np.testing.assert_allclose(swap @ marginals.marginal(k) @ swap, their_marginals.marginalCovariance(k),
                                   rtol=1e-5, atol=1e-10)
