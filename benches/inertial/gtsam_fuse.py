"""GTSAM's IMUKittiExampleGPS protocol (ISAM2 + CombinedImuFactor + GPSFactor) on a tether
inertial log, with tether fuse's keyframing, so that both libraries see the same factors.

Keyframes: one at each GPS fix and whenever KEYFRAME_INTERVAL seconds have passed; a sample
holds from its time to the next (split where a keyframe falls), as tether's
pipeline::InertialFusion does. Priors on the first pose (sigmas: rotation, position), velocity
and bias as tether fuse's --prior-* options; GPS factors (GPSFactorArm with the log's antenna)
of the fix's sigma. ISAM2 as in the example (Cholesky, relinearizeSkip 10; threshold 0.1) or as
given; a batch Levenberg-Marquardt on the final graph gives the optimum both should reach.

Differences from the wheel's example, which stops here after its first update with
IndeterminantLinearSystemException: it puts a zero-precision rotation on its GPS pose priors
and a zero-precision prior on the first rotation, integrates whole samples (GTSAM's dt
convention) and uses ImuFactor + a bias BetweenFactor whose sigma grows with the total sample
count; here the GPS is a position factor, the first rotation has a (weak) prior, and the factor
is the combined one with the log's bias random walk.

usage: gtsam_fuse.py LOG --output TUM [--keyframe-interval S] [--prior-* ...] [--json]
"""
import argparse
import json
import math
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

A, F = 6378137.0, 1.0 / 298.257223563
E2 = F * (2.0 - F)


def ecef(lat, lon, h):
    phi, lam = math.radians(lat), math.radians(lon)
    n = A / math.sqrt(1.0 - E2 * math.sin(phi) ** 2)
    return np.array([(n + h) * math.cos(phi) * math.cos(lam), (n + h) * math.cos(phi) * math.sin(lam),
                     (n * (1.0 - E2) + h) * math.sin(phi)])


def enu_frame(lat, lon, h):
    phi, lam = math.radians(lat), math.radians(lon)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    r = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
    o = ecef(lat, lon, h)
    return lambda la, lo, hh: r @ (ecef(la, lo, hh) - o)


def read_log(path):
    log = {"gravity": 9.81, "antenna": np.zeros(3), "origin": None, "imu": [], "gps": []}
    with open(path, encoding="utf-8") as f:
        for line in f:
            fields = line.split("#")[0].split()
            if not fields or fields[0] == "tether-log":
                continue
            tag, v = fields[0], fields[1:]
            if tag == "noise" and v[0] == "imu":
                log["noise"] = [float(x) for x in v[1:]]
            elif tag == "gravity":
                log["gravity"] = float(v[0])
            elif tag == "gps-antenna":
                log["antenna"] = np.array([float(x) for x in v])
            elif tag == "gps-origin":
                log["origin"] = [float(x) for x in v]
            elif tag == "start":
                x = [float(s) for s in v]
                log["start"] = (x[0], np.array(x[1:4]), x[4:8], np.array(x[8:11]))
            elif tag == "imu":
                x = [float(s) for s in v]
                log["imu"].append((x[0], np.array(x[1:4]), np.array(x[4:7])))
            elif tag == "gps":
                x = [float(s) for s in v]
                log["gps"].append((x[0], x[1], x[2], x[3], x[4]))
    origin = log["origin"] or log["gps"][0][1:4]
    to_enu = enu_frame(*origin)
    log["fixes"] = [(t, to_enu(la, lo, h), s) for (t, la, lo, h, s) in log["gps"]]
    return log


def main():
    p = argparse.ArgumentParser()
    p.add_argument("log")
    p.add_argument("--output", required=True)
    p.add_argument("--keyframe-interval", type=float, default=1.0)
    p.add_argument("--prior-rotation-sigma", type=float, default=0.01)
    p.add_argument("--prior-position-sigma", type=float, default=0.1)
    p.add_argument("--prior-velocity-sigma", type=float, default=0.1)
    p.add_argument("--prior-accel-bias-sigma", type=float, default=0.1)
    p.add_argument("--prior-gyro-bias-sigma", type=float, default=5e-3)
    p.add_argument("--relinearize-threshold", type=float, default=0.1)
    p.add_argument("--relinearize-skip", type=int, default=10)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()

    log = read_log(a.log)
    sa, sg, sba, sbg = log["noise"]
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(log["gravity"])
    params.setAccelerometerCovariance(np.eye(3) * sa ** 2)
    params.setGyroscopeCovariance(np.eye(3) * sg ** 2)
    params.setIntegrationCovariance(np.zeros((3, 3)))
    params.setBiasAccCovariance(np.eye(3) * sba ** 2)
    params.setBiasOmegaCovariance(np.eye(3) * sbg ** 2)

    t0, p0, q0, v0 = log["start"]
    pose0 = gtsam.Pose3(gtsam.Rot3.Quaternion(q0[3], q0[0], q0[1], q0[2]), p0)
    isam_params = gtsam.ISAM2Params()
    isam_params.setFactorization("CHOLESKY")
    isam_params.relinearizeSkip = a.relinearize_skip
    isam_params.setRelinearizeThreshold(a.relinearize_threshold)
    isam = gtsam.ISAM2(isam_params)
    graph = gtsam.NonlinearFactorGraph()  # everything, for the batch optimum

    factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    sr, sp = a.prior_rotation_sigma, a.prior_position_sigma
    factors.add(gtsam.PriorFactorPose3(X(0), pose0, gtsam.noiseModel.Diagonal.Sigmas(np.array([sr] * 3 + [sp] * 3))))
    factors.add(gtsam.PriorFactorVector(V(0), v0, gtsam.noiseModel.Isotropic.Sigma(3, a.prior_velocity_sigma)))
    bias0 = gtsam.imuBias.ConstantBias()
    factors.add(gtsam.PriorFactorConstantBias(B(0), bias0, gtsam.noiseModel.Diagonal.Sigmas(
        np.array([a.prior_accel_bias_sigma] * 3 + [a.prior_gyro_bias_sigma] * 3))))
    values.insert(X(0), pose0)
    values.insert(V(0), v0)
    values.insert(B(0), bias0)

    times = [t0]
    state, bias = gtsam.NavState(pose0, v0), bias0
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    update_seconds = []

    def update():
        nonlocal factors, values
        graph.push_back(factors)
        clock = time.perf_counter()
        isam.update(factors, values)
        update_seconds.append(time.perf_counter() - clock)
        factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()

    def gps_factor(k, fix):
        return gtsam.GPSFactorArm(X(k), fix[1], log["antenna"], gtsam.noiseModel.Isotropic.Sigma(3, fix[2]))

    def keyframe(at, fix):
        nonlocal pim, state, bias
        k = len(times)
        factors.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        if fix is not None:
            factors.add(gps_factor(k, fix))
        predicted = pim.predict(state, bias)
        values.insert(X(k), predicted.pose())
        values.insert(V(k), predicted.velocity())
        values.insert(B(k), bias)
        update()
        times.append(at)
        estimate = isam.calculateEstimate()
        state = gtsam.NavState(estimate.atPose3(X(k)), estimate.atVector(V(k)))
        bias = estimate.atConstantBias(B(k))
        pim = gtsam.PreintegratedCombinedMeasurements(params, bias)

    cursor, held = t0, None

    def advance(t):
        nonlocal cursor
        while True:
            boundary = times[-1] + a.keyframe_interval
            until = min(t, boundary)
            if until > cursor:
                pim.integrateMeasurement(held[1], held[2], until - cursor)
                cursor = until
            if boundary >= t:
                return
            keyframe(cursor, None)

    fixes = log["fixes"]
    fi = 0
    started = time.perf_counter()

    def gps(fix):
        if fix[0] == times[-1]:
            factors.add(gps_factor(len(times) - 1, fix))
            update()
            return
        advance(fix[0])
        keyframe(fix[0], fix)

    update()  # the priors
    for sample in log["imu"]:
        while fi < len(fixes) and fixes[fi][0] <= sample[0]:
            gps(fixes[fi])
            fi += 1
        if held is not None:
            advance(sample[0])
        held = sample
    for fix in fixes[fi:]:
        gps(fix)
    total = time.perf_counter() - started

    estimate = isam.calculateEstimate()
    chi2_isam = 2.0 * graph.error(estimate)
    batch = gtsam.LevenbergMarquardtOptimizer(graph, estimate, gtsam.LevenbergMarquardtParams()).optimize()
    chi2_batch = 2.0 * graph.error(batch)
    for name, result in (("", estimate), (".batch", batch)):
        path = a.output.replace(".tum", name + ".tum") if name else a.output
        with open(path, "w", encoding="utf-8") as out:
            out.write("# timestamp tx ty tz qx qy qz qw\n")
            for k, t in enumerate(times):
                pose = result.atPose3(X(k))
                q, tr = pose.rotation().toQuaternion(), pose.translation()
                row = [t, tr[0], tr[1], tr[2], q.x(), q.y(), q.z(), q.w()]
                out.write(" ".join(repr(float(v)) for v in row) + "\n")
    report = {
        "lib": "gtsam", "log": a.log, "keyframes": len(times), "fixes": len(fixes), "imu_samples": len(log["imu"]),
        "mean_update_ms": 1e3 * float(np.mean(update_seconds[1:])), "max_update_ms": 1e3 * max(update_seconds[1:]),
        "total_s": total, "chi2_isam2": chi2_isam, "chi2_batch": chi2_batch,
    }
    print(json.dumps(report) if a.json else report)


if __name__ == "__main__":
    main()
