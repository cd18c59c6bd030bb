//! Preintegration against a fine integration, re-integration and Monte Carlo; the factors'
//! Jacobians against finite differences.

use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3, Vector6};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

use super::*;
use crate::geometry::{SE3, so3};
use crate::graph::{Key, Variable, check_jacobians};

/// Body rate and specific force of a smoothly turning, accelerating body at time `t`.
fn motion(t: f64) -> (Vector3<f64>, Vector3<f64>) {
    let gyro = Vector3::new(0.3 + 0.2 * (2.0 * t).sin(), -0.2, 0.5 * (1.3 * t).cos());
    let accel = Vector3::new(1.0 + 0.5 * t.cos(), 0.5 * (3.0 * t).sin(), 9.81);
    (accel, gyro)
}

fn params() -> ImuParams {
    ImuParams::z_up(9.81, 0.05, 0.005, 0.02, 0.002)
}

/// `(ΔR, Δv, Δp)` of zero-order-hold samples by RK4 on `Ṙ = R[ω]ₓ, v̇ = R a, ṗ = v`, with
/// `substeps` steps per sample.
fn rk4(samples: &[(Vector3<f64>, Vector3<f64>)], dt: f64, substeps: usize) -> Deltas {
    let (mut r, mut v, mut p) = (Matrix3::identity(), Vector3::zeros(), Vector3::zeros());
    let h = dt / substeps as f64;
    for (a, w) in samples {
        let wx = so3::hat(w);
        let f = |r: &Matrix3<f64>, v: &Vector3<f64>| (r * wx, r * a, *v);
        for _ in 0..substeps {
            let k1 = f(&r, &v);
            let k2 = f(&(r + k1.0 * (h / 2.0)), &(v + k1.1 * (h / 2.0)));
            let k3 = f(&(r + k2.0 * (h / 2.0)), &(v + k2.1 * (h / 2.0)));
            let k4 = f(&(r + k3.0 * h), &(v + k3.1 * h));
            r += (k1.0 + k2.0 * 2.0 + k3.0 * 2.0 + k4.0) * (h / 6.0);
            v += (k1.1 + k2.1 * 2.0 + k3.1 * 2.0 + k4.1) * (h / 6.0);
            p += (k1.2 + k2.2 * 2.0 + k3.2 * 2.0 + k4.2) * (h / 6.0);
        }
    }
    Deltas {
        rotation: UnitQuaternion::from_matrix(&r),
        position: p,
        velocity: v,
    }
}

fn samples(n: usize, dt: f64) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    (0..n).map(|k| motion(k as f64 * dt)).collect()
}

fn preintegrate(
    samples: &[(Vector3<f64>, Vector3<f64>)],
    dt: f64,
    bias: ImuBias,
) -> PreintegratedImu {
    let mut pim = PreintegratedImu::new(params(), bias).unwrap();
    for (a, w) in samples {
        pim.integrate(a, w, dt).unwrap();
    }
    pim
}

#[test]
fn deltas_equal_a_fine_integration_of_the_samples() {
    let (dt, n) = (0.01, 200);
    let s = samples(n, dt);
    let pim = preintegrate(&s, dt, ImuBias::default());
    let fine = rk4(&s, dt, 200);
    let d = pim.deltas();
    let rotation_error = d.rotation.angle_to(&fine.rotation);
    let (dv, dp) = (
        (d.velocity - fine.velocity).norm(),
        (d.position - fine.position).norm(),
    );
    assert!(
        rotation_error < 1e-9 && dv < 1e-9 && dp < 1e-9,
        "{rotation_error:e} {dv:e} {dp:e}"
    );
    // Not a trivial agreement: the deltas are far from the identity.
    assert!(d.rotation.angle() > 0.5 && d.velocity.norm() > 10.0 && d.position.norm() > 10.0);
}

/// The deltas as one 9-vector `[Log ΔR, Δp, Δv]` relative to `reference` (rotation as
/// `Log(ΔR_refᵀ ΔR)`).
fn difference(d: &Deltas, reference: &Deltas) -> SMatrix<f64, 9, 1> {
    let mut x = SMatrix::<f64, 9, 1>::zeros();
    x.fixed_rows_mut::<3>(0)
        .copy_from(&so3::log(&(reference.rotation.inverse() * d.rotation)));
    x.fixed_rows_mut::<3>(3)
        .copy_from(&(d.position - reference.position));
    x.fixed_rows_mut::<3>(6)
        .copy_from(&(d.velocity - reference.velocity));
    x
}

#[test]
fn bias_jacobians_are_the_derivatives_of_reintegration() {
    let (dt, n) = (0.01, 100);
    let s = samples(n, dt);
    let bias = ImuBias::new(
        Vector3::new(0.1, -0.05, 0.2),
        Vector3::new(0.01, 0.02, -0.01),
    );
    let pim = preintegrate(&s, dt, bias);
    let j = pim.bias_jacobians();
    let h = 1e-6;
    for k in 0..6 {
        let mut step = Vector6::zeros();
        step[k] = h;
        let plus = preintegrate(
            &s,
            dt,
            ImuBias::from_slice((bias.to_vector() + step).as_slice()),
        );
        let minus = preintegrate(
            &s,
            dt,
            ImuBias::from_slice((bias.to_vector() - step).as_slice()),
        );
        let numeric = (difference(plus.deltas(), pim.deltas())
            - difference(minus.deltas(), pim.deltas()))
            / (2.0 * h);
        let (rot, pos, vel) = if k < 3 {
            (Matrix3::zeros(), j.position_accel, j.velocity_accel)
        } else {
            (j.rotation_gyro, j.position_gyro, j.velocity_gyro)
        };
        let c = k % 3;
        let analytic = [rot.column(c), pos.column(c), vel.column(c)];
        for (block, a) in analytic.iter().enumerate() {
            let nb = numeric.fixed_rows::<3>(3 * block);
            assert!(
                (nb - a).norm() < 1e-6 * (1.0 + a.norm()),
                "bias {k}, block {block}: {nb} vs {a}"
            );
        }
    }
}

#[test]
fn bias_correction_is_exact_to_second_order() {
    let (dt, n) = (0.01, 100);
    let s = samples(n, dt);
    let pim = preintegrate(&s, dt, ImuBias::default());
    let change = Vector6::new(0.2, -0.1, 0.15, 0.02, -0.03, 0.01);
    let error = |scale: f64| {
        let b = ImuBias::from_slice((change * scale).as_slice());
        difference(&pim.corrected(&b), preintegrate(&s, dt, b).deltas()).norm()
    };
    let (big, small) = (error(1.0), error(0.1));
    // Halving the error ten times over for a tenth of the change: quadratic, not linear.
    let ratio = big / small;
    assert!(
        (80.0..125.0).contains(&ratio),
        "ratio {ratio}: {big:e} vs {small:e}"
    );
    // And small beside the correction itself.
    let b = ImuBias::from_slice(change.as_slice());
    let correction = difference(&pim.corrected(&b), pim.deltas()).norm();
    assert!(big < 0.01 * correction, "{big:e} of {correction:e}");
}

#[test]
fn covariances_match_monte_carlo() {
    let (dt, n, runs) = (0.01, 50, 10_000);
    let s = samples(n, dt);
    let p = params();
    let pim = preintegrate(&s, dt, ImuBias::default());
    let mut rng = StdRng::seed_from_u64(7);
    let unit = Normal::new(0.0, 1.0).unwrap();
    let (sa, sg) = (
        p.accel_noise_density / dt.sqrt(),
        p.gyro_noise_density / dt.sqrt(),
    );
    let (wa, wg) = (
        p.accel_bias_random_walk * dt.sqrt(),
        p.gyro_bias_random_walk * dt.sqrt(),
    );
    let draw = |rng: &mut StdRng, sigma: f64| {
        Vector3::new(unit.sample(rng), unit.sample(rng), unit.sample(rng)) * sigma
    };
    let (mut second, mut second_combined) = (
        SMatrix::<f64, 9, 9>::zeros(),
        SMatrix::<f64, 15, 15>::zeros(),
    );
    for _ in 0..runs {
        // White noise alone (the ImuFactor's covariance) …
        let mut noisy = PreintegratedImu::new(p, ImuBias::default()).unwrap();
        for (a, w) in &s {
            noisy.integrate_mean(&(a + draw(&mut rng, sa)), &(w + draw(&mut rng, sg)), dt);
        }
        let e = difference(noisy.deltas(), pim.deltas());
        second += e * e.transpose();
        // … and with the biases wandering from zero (the combined one).
        let (mut ba, mut bg) = (Vector3::zeros(), Vector3::zeros());
        let mut noisy = PreintegratedImu::new(p, ImuBias::default()).unwrap();
        for (a, w) in &s {
            noisy.integrate_mean(
                &(a + ba + draw(&mut rng, sa)),
                &(w + bg + draw(&mut rng, sg)),
                dt,
            );
            ba += draw(&mut rng, wa);
            bg += draw(&mut rng, wg);
        }
        let mut e = SMatrix::<f64, 15, 1>::zeros();
        e.fixed_rows_mut::<9>(0)
            .copy_from(&difference(noisy.deltas(), pim.deltas()));
        e.fixed_rows_mut::<3>(9).copy_from(&ba);
        e.fixed_rows_mut::<3>(12).copy_from(&bg);
        second_combined += e * e.transpose();
    }
    let correlation =
        |c: &dyn Fn(usize, usize) -> f64, i: usize, j: usize| c(i, j) / (c(i, i) * c(j, j)).sqrt();
    let mut worst: f64 = 0.0;
    for i in 0..15 {
        for j in 0..15 {
            let mc = correlation(&|a, b| second_combined[(a, b)], i, j);
            let model = correlation(&|a, b| pim.combined_covariance()[(a, b)], i, j);
            worst = worst.max((mc - model).abs());
        }
    }
    // The cross terms too: every correlation within 0.05 (the Monte Carlo's own spread is
    // about 0.01; measured 0.021 at worst).
    assert!(worst < 0.05, "a correlation differs by {worst}");
    for k in 0..9 {
        let (mc, model) = (second[(k, k)] / runs as f64, pim.covariance()[(k, k)]);
        assert!(
            (mc / model - 1.0).abs() < 0.05,
            "entry {k}: Monte Carlo {mc:e}, propagated {model:e}"
        );
    }
    for k in 0..15 {
        let (mc, model) = (
            second_combined[(k, k)] / runs as f64,
            pim.combined_covariance()[(k, k)],
        );
        assert!(
            (mc / model - 1.0).abs() < 0.05,
            "combined entry {k}: Monte Carlo {mc:e}, propagated {model:e}"
        );
    }
}

/// Two states a second apart, off the prediction by a little, and their variables.
fn states(pim: &PreintegratedImu, bias: &ImuBias) -> Vec<Variable> {
    let start = NavState::new(
        SE3::exp(&Vector6::new(1.0, -2.0, 0.5, 0.3, -0.4, 1.2)),
        Vector3::new(2.0, 0.5, -0.3),
    );
    let end = pim.predict(&start, bias);
    let pose_j = end
        .pose
        .retract(&Vector6::new(0.01, -0.02, 0.03, 0.02, 0.01, -0.015));
    vec![
        Variable::Pose3(start.pose),
        velocity_variable(&start.velocity),
        Variable::Pose3(pose_j),
        velocity_variable(&(end.velocity + Vector3::new(0.05, -0.02, 0.01))),
        bias.variable(),
    ]
}

#[test]
fn imu_factors_have_their_jacobians() {
    let (dt, n) = (0.01, 100);
    let s = samples(n, dt);
    let pim = preintegrate(
        &s,
        dt,
        ImuBias::new(Vector3::new(0.05, 0.0, -0.02), Vector3::new(0.0, 0.01, 0.0)),
    );
    // The state's bias away from the integration bias, so that the correction is exercised.
    let bias = ImuBias::new(
        Vector3::new(0.1, -0.05, 0.02),
        Vector3::new(0.01, -0.02, 0.015),
    );
    let mut vars = states(&pim, &bias);
    let imu = ImuFactor::new([Key(0), Key(1), Key(2), Key(3), Key(4)], pim.clone()).unwrap();
    let check = check_jacobians(&imu, &vars).unwrap();
    assert!(check.passes(1e-6), "{check:?}");
    vars.push(ImuBias::new(bias.accel * 1.1, bias.gyro * 0.9).variable());
    let combined =
        CombinedImuFactor::new([Key(0), Key(1), Key(2), Key(3), Key(4), Key(5)], pim).unwrap();
    let check = check_jacobians(&combined, &vars).unwrap();
    assert!(check.passes(1e-6), "{check:?}");
}

#[test]
fn the_residual_vanishes_at_the_prediction() {
    let (dt, n) = (0.005, 300);
    let pim = preintegrate(&samples(n, dt), dt, ImuBias::default());
    let bias = ImuBias::new(
        Vector3::new(0.03, 0.01, -0.02),
        Vector3::new(0.002, -0.001, 0.003),
    );
    let start = NavState::new(
        SE3::exp(&Vector6::new(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)),
        Vector3::new(1.0, 0.0, 0.5),
    );
    let end = pim.predict(&start, &bias);
    let vars = [
        Variable::Pose3(start.pose),
        velocity_variable(&start.velocity),
        Variable::Pose3(end.pose),
        velocity_variable(&end.velocity),
        bias.variable(),
    ];
    let imu = ImuFactor::new([Key(0), Key(1), Key(2), Key(3), Key(4)], pim).unwrap();
    let mut r = [0.0; 9];
    crate::graph::Factor::residual(&imu, &vars, &mut r).unwrap();
    assert!(r.iter().all(|v| v.abs() < 1e-10), "{r:?}");
}

#[test]
fn bad_samples_and_empty_preintegrations_are_refused() {
    let mut pim = PreintegratedImu::new(params(), ImuBias::default()).unwrap();
    let (a, w) = motion(0.0);
    pim.integrate(&a, &w, 0.01).unwrap();
    let before = pim.clone();
    assert_eq!(
        pim.integrate(&a, &w, 0.0),
        Err(ImuError::NonPositiveStep { sample: 1, dt: 0.0 })
    );
    assert_eq!(
        pim.integrate(&a, &w, -0.01),
        Err(ImuError::NonPositiveStep {
            sample: 1,
            dt: -0.01
        })
    );
    assert_eq!(
        pim.integrate(&Vector3::new(f64::NAN, 0.0, 0.0), &w, 0.01),
        Err(ImuError::NonFinite {
            sample: 1,
            what: "acceleration"
        })
    );
    assert_eq!(
        pim.integrate(&a, &Vector3::new(0.0, f64::INFINITY, 0.0), 0.01),
        Err(ImuError::NonFinite {
            sample: 1,
            what: "angular rate"
        })
    );
    assert_eq!(pim, before);
    let keys = [Key(0), Key(1), Key(2), Key(3), Key(4)];
    let empty = PreintegratedImu::new(params(), ImuBias::default()).unwrap();
    assert_eq!(ImuFactor::new(keys, empty).unwrap_err(), ImuError::Empty);
    let mut silent = PreintegratedImu::new(
        ImuParams::z_up(9.81, 0.0, 0.0, 0.0, 0.0),
        ImuBias::default(),
    )
    .unwrap();
    silent.integrate(&a, &w, 0.01).unwrap();
    assert_eq!(
        ImuFactor::new(keys, silent).unwrap_err(),
        ImuError::SingularCovariance
    );
    let mut bad = params();
    bad.gyro_noise_density = -1.0;
    assert!(matches!(
        PreintegratedImu::new(bad, ImuBias::default()),
        Err(ImuError::InvalidParams(_))
    ));
}

#[test]
fn a_lever_arm_turns_the_samples_into_the_body_frame() {
    // An IMU mounted off the body's origin and rotated: its samples preintegrate to the
    // body's motion, which the body-frame samples (at the origin) give directly.
    let mounting = SE3::exp(&Vector6::new(0.3, -0.1, 0.2, 0.4, -0.2, 0.9));
    let r = mounting.rotation_matrix();
    let (dt, n) = (0.01, 100);
    let body = samples(n, dt);
    let mut p = params();
    p.body_from_sensor = Some(mounting);
    let mut mounted = PreintegratedImu::new(p, ImuBias::default()).unwrap();
    for (a, w) in &body {
        // Constant rates per sample: the sensor feels a + ω×(ω×t) (no angular acceleration).
        let a_sensor = r.transpose() * (a + w.cross(&w.cross(&mounting.translation)));
        mounted
            .integrate(&a_sensor, &(r.transpose() * w), dt)
            .unwrap();
    }
    let direct = preintegrate(&body, dt, ImuBias::default());
    assert!(difference(mounted.deltas(), direct.deltas()).norm() < 1e-12);
    // The bias Jacobians are those of the mounted sensor's bias.
    let b = ImuBias::new(
        Vector3::new(0.1, 0.2, -0.1),
        Vector3::new(0.01, -0.02, 0.01),
    );
    let error = |scale: f64| {
        let b = ImuBias::from_slice((b.to_vector() * scale).as_slice());
        let mut again = PreintegratedImu::new(p, b).unwrap();
        for (a, w) in &body {
            let a_sensor = r.transpose() * (a + w.cross(&w.cross(&mounting.translation)));
            again
                .integrate(&a_sensor, &(r.transpose() * w), dt)
                .unwrap();
        }
        difference(&mounted.corrected(&b), again.deltas()).norm()
    };
    // Second order (the centripetal term's derivative in the gyro bias included).
    let ratio = error(1.0) / error(0.1);
    assert!((80.0..125.0).contains(&ratio), "ratio {ratio}");
}

/// The navigation residual written a second time, generic over the scalar, so that autodiff
/// differentiates it exactly: an independent check of the analytic Jacobian.
mod autodiff_check {
    use super::*;
    use crate::graph::{Factor, Kinds, Measured, Real, TypedResidual, VectorOf};

    type Q<T> = [T; 4];

    fn mul<T: Real>(a: &Q<T>, b: &Q<T>) -> Q<T> {
        let ([ax, ay, az, aw], [bx, by, bz, bw]) = (*a, *b);
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    }

    fn conj<T: Real>(q: &Q<T>) -> Q<T> {
        [-q[0], -q[1], -q[2], q[3]]
    }

    fn normalised<T: Real>(q: &Q<T>) -> Q<T> {
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    }

    /// `Exp(φ)` as a quaternion (`φ` away from zero here).
    fn exp<T: Real>(phi: [T; 3]) -> Q<T> {
        let angle = (phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]).sqrt();
        let s = (angle * 0.5).sin() / angle;
        [phi[0] * s, phi[1] * s, phi[2] * s, (angle * 0.5).cos()]
    }

    /// `Log(q)` (`q` away from the identity and from a half turn here).
    fn log<T: Real>(q: &Q<T>) -> [T; 3] {
        let q = if q[3].value() < 0.0 {
            [-q[0], -q[1], -q[2], -q[3]]
        } else {
            *q
        };
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
        let scale = n.atan2(q[3]) * 2.0 / n;
        [q[0] * scale, q[1] * scale, q[2] * scale]
    }

    /// `R p` for the matrix of a preintegration Jacobian times a scalar vector.
    fn times<T: Real>(m: &Matrix3<f64>, v: &[T]) -> [T; 3] {
        std::array::from_fn(|r| v[0] * m[(r, 0)] + v[1] * m[(r, 1)] + v[2] * m[(r, 2)])
    }

    struct Navigation(PreintegratedImu);

    impl TypedResidual for Navigation {
        type Variables = (SE3, VectorOf<3>, SE3, VectorOf<3>, VectorOf<6>);
        const DIM: usize = 9;
        fn evaluate<T: Real>(
            &self,
            (xi, vi, xj, vj, b): <Self::Variables as Kinds>::Of<T>,
            r: &mut [T],
        ) {
            let pim = &self.0;
            let (j, bar) = (pim.bias_jacobians(), pim.bias().to_vector());
            let db: [T; 6] = std::array::from_fn(|k| b[k] - bar[k]);
            let (da, dg) = (&db[..3], &db[3..]);
            let d = pim.deltas();
            let dq = d.rotation.quaternion();
            let corrected = mul(
                &[
                    T::constant(dq.i),
                    T::constant(dq.j),
                    T::constant(dq.k),
                    T::constant(dq.w),
                ],
                &exp(times(&j.rotation_gyro, dg)),
            );
            let (qi, qj) = (normalised(&xi.rotation), normalised(&xj.rotation));
            let r_phi = log(&mul(&conj(&corrected), &mul(&conj(&qi), &qj)));
            let (g, dt) = (pim.params().gravity, pim.delta_t());
            let inv = conj(&qi);
            let w_p = crate::graph::rotate(
                &inv,
                std::array::from_fn(|k| {
                    xj.translation[k]
                        - xi.translation[k]
                        - vi[k] * dt
                        - T::constant(0.5 * g[k] * dt * dt)
                }),
            );
            let w_v = crate::graph::rotate(
                &inv,
                std::array::from_fn(|k| vj[k] - vi[k] - T::constant(g[k] * dt)),
            );
            let (pa, pg, va, vg) = (
                times(&j.position_accel, da),
                times(&j.position_gyro, dg),
                times(&j.velocity_accel, da),
                times(&j.velocity_gyro, dg),
            );
            for k in 0..3 {
                r[k] = r_phi[k];
                r[3 + k] = w_p[k] - (pa[k] + pg[k] + d.position[k]);
                r[6 + k] = w_v[k] - (va[k] + vg[k] + d.velocity[k]);
            }
        }
    }

    #[test]
    fn the_analytic_jacobian_equals_autodiff() {
        let (dt, n) = (0.01, 100);
        let pim = preintegrate(
            &samples(n, dt),
            dt,
            ImuBias::new(Vector3::new(0.05, 0.0, -0.02), Vector3::new(0.0, 0.01, 0.0)),
        );
        let bias = ImuBias::new(
            Vector3::new(0.1, -0.05, 0.02),
            Vector3::new(0.01, -0.02, 0.015),
        );
        let vars = states(&pim, &bias);
        let keys = [Key(0), Key(1), Key(2), Key(3), Key(4)];
        let analytic = ImuFactor::new(keys, pim.clone()).unwrap();
        let automatic = Measured::typed(
            Navigation(pim),
            keys,
            SMatrix::<f64, 9, 9>::identity().as_slice(),
        );
        let (mut ra, mut rb) = ([0.0; 9], [0.0; 9]);
        let (mut ja, mut jb) = (vec![0.0; 9 * 24], vec![0.0; 9 * 24]);
        analytic.linearize(&vars, &mut ra, &mut ja).unwrap();
        automatic.linearize(&vars, &mut rb, &mut jb).unwrap();
        let residual = ra
            .iter()
            .zip(&rb)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let jacobian = ja
            .iter()
            .zip(&jb)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let scale = ja.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(residual < 1e-12, "residuals differ by {residual:e}");
        assert!(
            jacobian < 1e-9 * scale,
            "Jacobians differ by {jacobian:e} (largest entry {scale:e})"
        );
    }
}
