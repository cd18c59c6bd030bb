//! The unscented transform: exact on linear-Gaussian models (a UKF equals the Kalman filter),
//! closer than the EKF's linearisation to a Monte Carlo reference on the seeds' "robot moves on
//! a circle" prediction, and clear errors for parameters that cannot work.

use nalgebra::{DMatrix, DVector, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use tether::filter::{UnscentedError, UnscentedParams, unscented_transform};
use tether::geometry::wrap_angle;
use tether::models::{VelocityControl, velocity_motion};

fn relative(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm().max(1e-300)
}

#[test]
fn ukf_on_a_linear_gaussian_model_equals_the_kalman_filter() {
    let f = DMatrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, 0.0, 1.0, 0.1, 0.0, 0.0, 1.0]);
    let u = DVector::from_vec(vec![0.05, -0.02, 0.01]);
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![0.01, 0.02, 0.005]));
    let h = DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.3, 1.0, -0.2]);
    let r = DMatrix::from_row_slice(2, 2, &[0.04, 0.01, 0.01, 0.09]);
    for params in [
        UnscentedParams::default(),
        UnscentedParams {
            alpha: 0.5,
            beta: 2.0,
            kappa: 1.0,
            angles: Vec::new(),
        },
    ] {
        let (mut m_kf, mut p_kf) = (
            DVector::from_vec(vec![0.0, 1.0, -1.0]),
            DMatrix::identity(3, 3),
        );
        let (mut m_ukf, mut p_ukf) = (m_kf.clone(), p_kf.clone());
        for k in 0..20 {
            let z = DVector::from_vec(vec![0.1 * k as f64, (0.3 * k as f64).sin()]);
            // Kalman filter.
            m_kf = &f * &m_kf + &u;
            p_kf = &f * &p_kf * f.transpose() + &q;
            let s = &h * &p_kf * h.transpose() + &r;
            let gain = &p_kf * h.transpose() * s.clone().try_inverse().unwrap();
            m_kf = &m_kf + &gain * (&z - &h * &m_kf);
            p_kf = &p_kf - &gain * s * gain.transpose();
            // Unscented Kalman filter.
            let pred = unscented_transform(&m_ukf, &p_ukf, &params, |x| &f * x + &u).unwrap();
            let (m_pred, p_pred) = (pred.mean, pred.covariance + &q);
            let meas = unscented_transform(&m_pred, &p_pred, &params, |x| &h * x).unwrap();
            let s = meas.covariance + &r;
            let gain = &meas.cross_covariance * s.clone().try_inverse().unwrap();
            m_ukf = &m_pred + &gain * (&z - &meas.mean);
            p_ukf = &p_pred - &gain * s * gain.transpose();
        }
        let dm = (&m_ukf - &m_kf).norm() / m_kf.norm();
        let dp = relative(&p_ukf, &p_kf);
        assert!(
            dm < 1e-12 && dp < 1e-12,
            "α {}: mean off by {dm:e}, covariance by {dp:e}",
            params.alpha
        );
    }
}

#[test]
fn unscented_prediction_on_a_circle_is_closer_to_monte_carlo_than_the_ekf() {
    let u = VelocityControl {
        v: 1.0,
        omega: 0.6,
        dt: 1.5,
    };
    let mean = Vector3::new(0.0, 0.0, 0.3);
    let sigma = Vector3::new(0.1, 0.1, 0.6);
    let cov = DMatrix::from_diagonal(&DVector::from_iterator(3, sigma.iter().map(|s| s * s)));
    let g = |x: &Vector3<f64>| velocity_motion(x, &u).0;
    // Monte Carlo reference, 1e5 samples.
    let mut rng = StdRng::seed_from_u64(3);
    let samples: Vec<Vector3<f64>> = (0..100_000)
        .map(|_| {
            let n = Vector3::from_fn(|i, _| {
                sigma[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)
            });
            g(&(mean + n))
        })
        .collect();
    let count = samples.len() as f64;
    let (s, c) = samples
        .iter()
        .fold((0.0, 0.0), |(s, c), y| (s + y.z.sin(), c + y.z.cos()));
    let mut mc_mean = samples.iter().fold(Vector3::zeros(), |a, y| a + y) / count;
    mc_mean.z = s.atan2(c);
    let mut mc_cov = DMatrix::<f64>::zeros(3, 3);
    for y in &samples {
        let mut d = y - mc_mean;
        d.z = wrap_angle(d.z);
        let d = DVector::from_column_slice(d.as_slice());
        mc_cov += &d * d.transpose() / count;
    }
    // EKF: linearise at the mean.
    let (ekf_mean, jac, _) = velocity_motion(&mean, &u);
    let jac = DMatrix::from_column_slice(3, 3, jac.as_slice());
    let ekf_cov = &jac * &cov * jac.transpose();
    // UKF.
    let params = UnscentedParams {
        angles: vec![2],
        ..UnscentedParams::default()
    };
    let t = unscented_transform(
        &DVector::from_column_slice(mean.as_slice()),
        &cov,
        &params,
        |x| DVector::from_column_slice(g(&Vector3::new(x[0], x[1], x[2])).as_slice()),
    )
    .unwrap();
    let ukf_mean = Vector3::new(t.mean[0], t.mean[1], t.mean[2]);
    let (e_ekf, e_ukf) = ((ekf_mean - mc_mean).norm(), (ukf_mean - mc_mean).norm());
    let (c_ekf, c_ukf) = (
        relative(&ekf_cov, &mc_cov),
        relative(&t.covariance, &mc_cov),
    );
    eprintln!(
        "mean error: EKF {e_ekf:.4} m, UKF {e_ukf:.4} m; covariance error: EKF {c_ekf:.3}, UKF {c_ukf:.3}"
    );
    assert!(e_ukf < 0.5 * e_ekf, "UKF mean {e_ukf} vs EKF {e_ekf}");
    assert!(c_ukf < c_ekf, "UKF covariance {c_ukf} vs EKF {c_ekf}");
}

#[test]
fn parameters_that_cannot_work_are_refused() {
    let (m, p) = (DVector::zeros(3), DMatrix::identity(3, 3));
    let id = |x: &DVector<f64>| x.clone();
    for alpha in [0.0, -0.1, 1.5, f64::NAN] {
        let params = UnscentedParams {
            alpha,
            ..UnscentedParams::default()
        };
        assert!(matches!(
            unscented_transform(&m, &p, &params, id),
            Err(UnscentedError::InvalidParameters { .. })
        ));
    }
    // n + λ = α²(n + κ) = 0 with κ = −n.
    let params = UnscentedParams {
        kappa: -3.0,
        ..UnscentedParams::default()
    };
    assert_eq!(
        unscented_transform(&m, &p, &params, id).unwrap_err(),
        UnscentedError::NonPositiveSpread(0.0)
    );
    let indefinite = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, -1.0, 1.0]));
    assert_eq!(
        unscented_transform(&m, &indefinite, &UnscentedParams::default(), id).unwrap_err(),
        UnscentedError::CovarianceNotPositiveDefinite
    );
}
