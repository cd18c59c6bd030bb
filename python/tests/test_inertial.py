"""Inertial fusion from arrays: against the truth, GTSAM's preintegration on the same samples,
and refused input."""

import numpy as np
import pytest

import tether


def test_fused_run_follows_the_truth():
    run = tether.simulate_inertial(duration=30.0, seed=2)
    truth = dict(zip(np.round(run.truth_times, 9), run.truth_poses))
    p0 = run.truth_poses[0]
    start = tether.Pose3(tether.Rot3.from_quaternion(p0[3:]).matrix(), p0[:3])
    fused = tether.fuse_inertial(run.imu, run.gps, start, run.truth_velocities[0], 0.0, *run.noise,
                                 bias=run.truth_biases[0], lever_arm=run.lever_arm)
    assert fused.poses.shape == (31, 7) and fused.biases.shape == (31, 6)
    errors = [np.linalg.norm(pose[:3] - truth[round(t, 9)][:3]) for t, pose in zip(fused.times, fused.poses)]
    rms = float(np.sqrt(np.mean(np.square(errors))))
    # GPS alone (σ 0.5 m per axis) would leave 0.87 m RMS.
    assert rms < 0.35, rms
    assert 0.0 < fused.chi2 < 3.0 * (31 * 3 + 30 * 15 - 31 * 15 + 15)


def test_preintegration_agrees_with_gtsams():
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(4)
    n, dt = 200, 0.005
    accel = np.array([0.3, -0.2, 9.81]) + 0.1 * rng.standard_normal((n, 3))
    gyro = np.array([0.1, 0.2, -0.3]) + 0.05 * rng.standard_normal((n, 3))
    bias = np.array([0.02, -0.01, 0.03, 1e-3, -2e-3, 5e-4])
    ours = tether.PreintegratedImu(0.01, 1e-3, gravity=9.81, bias=bias)
    ours.integrate(accel, gyro, np.full(n, dt))
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setAccelerometerCovariance(np.eye(3) * 0.01 ** 2)
    params.setGyroscopeCovariance(np.eye(3) * 1e-3 ** 2)
    params.setIntegrationCovariance(np.zeros((3, 3)))
    theirs = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias(bias[:3], bias[3:]))
    for a, w in zip(accel, gyro):
        theirs.integrateMeasurement(a, w, dt)
    assert abs(ours.delta_t - theirs.deltaTij()) < 1e-12
    # Exact zero-order hold against Euler steps: equal to first order in Δt.
    rotation = np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(theirs.deltaRij().matrix().T @ ours.delta_rotation.matrix())))
    assert rotation < 1e-5  # GTSAM integrates the rotation in its tangent space, to first order
    assert np.linalg.norm(ours.delta_velocity - theirs.deltaVij()) < 2e-3 * np.linalg.norm(theirs.deltaVij())
    assert np.linalg.norm(ours.delta_position - theirs.deltaPij()) < 5e-3 * np.linalg.norm(theirs.deltaPij())
    # The covariances, in the same [φ, p, v] order, within 3 % on the diagonal.
    ratio = np.diag(ours.covariance) / np.diag(theirs.preintMeasCov())
    assert np.all(np.abs(ratio - 1.0) < 0.03), ratio
    # predict() from a state agrees with GTSAM's to the same order.
    pose, velocity = ours.predict(tether.Pose3(), [1.0, 0.0, 0.0], bias)
    state = theirs.predict(gtsam.NavState(gtsam.Pose3(), np.array([1.0, 0.0, 0.0])), theirs.biasHat())
    assert np.linalg.norm(velocity - state.velocity()) < 3e-3 * np.linalg.norm(state.velocity())


def test_a_fortran_ordered_array_reads_as_its_rows():
    run = tether.simulate_inertial(duration=5.0)
    p0 = run.truth_poses[0]
    start = tether.Pose3(tether.Rot3.from_quaternion(p0[3:]).matrix(), p0[:3])
    args = (start, run.truth_velocities[0], 0.0, *run.noise)
    c = tether.fuse_inertial(run.imu, run.gps, *args, lever_arm=run.lever_arm)
    f = tether.fuse_inertial(np.asfortranarray(run.imu), np.asfortranarray(run.gps), *args, lever_arm=run.lever_arm)
    assert np.array_equal(c.poses, f.poses)


def test_bad_samples_are_refused_and_change_nothing():
    pim = tether.PreintegratedImu(0.01, 1e-3)
    pim.integrate(np.zeros((2, 3)) + [0, 0, 9.81], np.zeros((2, 3)), [0.01, 0.01])
    before = pim.delta_t
    with pytest.raises(ValueError, match="sample 1: .*time step"):
        pim.integrate(np.zeros((3, 3)), np.zeros((3, 3)), [0.01, -0.01, 0.01])
    with pytest.raises(ValueError, match="accel"):
        pim.integrate(np.full((1, 3), np.nan), np.zeros((1, 3)), [0.01])
    with pytest.raises(ValueError, match="shape"):
        pim.integrate(np.zeros((2, 3)), np.zeros((2, 3)), [0.01])
    assert pim.delta_t == before
    run = tether.simulate_inertial(duration=3.0)
    imu = run.imu.copy()
    imu[[10, 11]] = imu[[11, 10]]
    with pytest.raises(ValueError, match="IMU sample at t = .* comes before"):
        tether.fuse_inertial(imu, run.gps, tether.Pose3(), run.truth_velocities[0], 0.0, *run.noise)
    with pytest.raises(ValueError, match="max_imu_gap .* must be below keyframe_interval"):
        tether.fuse_inertial(run.imu, run.gps, tether.Pose3(), run.truth_velocities[0], 0.0, *run.noise,
                             keyframe_interval=0.4)
    gps = run.gps.copy()
    gps[1, 4] = 0.0
    with pytest.raises(ValueError, match="standard deviation 0 is not positive"):
        tether.fuse_inertial(run.imu, gps, tether.Pose3(), run.truth_velocities[0], 0.0, *run.noise)
