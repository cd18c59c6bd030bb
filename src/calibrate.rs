//! Noise models fitted from a log's ground truth: the range-bearing noise from the sightings'
//! residuals at the true poses, and the velocity-noise densities by maximum likelihood over
//! windows of dead reckoning started at the true pose.
//!
//! Motion: over a window the dead-reckoned pose's covariance, propagated as
//! `Σ ← G Σ Gᵀ + V (M₁/Δt) Vᵀ + σ² Δt I` from `Σ = 0`, is linear in the seven products
//! `α₁², α₁α₂, α₂², α₃², α₃α₄, α₄², σ²` (since `M₁ = diag((α₁|v| + α₂|ω|)², (α₃|v| + α₄|ω|)²)`),
//! so each window's seven basis matrices are propagated once and the negative log-likelihood
//! `½ Σ_w (e_wᵀ Σ_w⁻¹ e_w + ln det Σ_w)` of the windows' end-pose errors `e_w` is minimised
//! over `ln α, ln σ` by Nelder-Mead.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::Serialize;
use thiserror::Error;

use crate::eval::{average_chi_square_band, chi_square_quantile};
use crate::geometry::wrap_angle;
use crate::io::{self, Log, interpolate_pose};
use crate::models::{VelocityNoiseDensity, range_bearing, velocity_motion};

/// Why a log cannot be calibrated.
#[derive(Debug, Error, PartialEq)]
pub enum CalibrateError {
    /// No `truth` records.
    #[error("the log has no ground-truth poses (`truth` records): calibration needs them")]
    NoTruth,
    /// No labelled sighting of a mapped landmark within the truth's time span.
    #[error(
        "no sighting of a landmark with a true position lies within the ground truth's time span: the sensor noise needs `landmark` records and labelled sightings"
    )]
    NoSightings,
    /// Too few whole windows for the motion fit.
    #[error(
        "fewer than {needed} windows of {window} s lie within the ground truth's time span (found {found}): the motion noise cannot be fitted"
    )]
    TooFewWindows {
        /// The least number of windows the fit needs.
        needed: usize,
        /// The window length, in seconds.
        window: f64,
        /// The windows found.
        found: usize,
    },
}

/// The fitted range-bearing noise and how well it describes the residuals.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SensorFit {
    /// Sightings used.
    pub sightings: usize,
    /// Mean residuals (a bias the noise model does not have).
    pub range_bias: f64,
    /// Mean bearing residual, in radians.
    pub bearing_bias: f64,
    /// Standard deviations of the residuals about their mean.
    pub sigma_range: f64,
    /// Standard deviation of the bearing residuals, in radians.
    pub sigma_bearing: f64,
    /// Fraction of sightings whose normalised residual lies inside the 95 % χ² (2 dof)
    /// bound under the fitted model: 0.95 if the noise is Gaussian.
    pub inside_95: f64,
}

/// The fitted velocity-noise densities and how well they describe the windows.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct MotionFit {
    /// Windows used.
    pub windows: usize,
    /// Their length, in seconds.
    pub window_s: f64,
    /// The fitted densities.
    pub noise: VelocityNoiseDensity,
    /// Mean NEES of the windows' end-pose errors under the fitted model (3 if consistent),
    /// and its 95 % band.
    pub average_nees: f64,
    /// The 95 % band of the mean NEES over this many windows.
    pub nees_band: (f64, f64),
}

/// Residuals `z − h(x_true, m_true)` of every labelled sighting of a landmark with a true
/// position, at the truth interpolated to its time.
pub fn calibrate_sensor(log: &Log) -> Result<SensorFit, CalibrateError> {
    if log.truth.is_empty() {
        return Err(CalibrateError::NoTruth);
    }
    let landmarks: std::collections::HashMap<u64, Vector2<f64>> = log
        .landmarks
        .iter()
        .map(|(id, p)| (*id, Vector2::new(p[0], p[1])))
        .collect();
    let residuals: Vec<Vector2<f64>> = log
        .sightings
        .iter()
        .filter_map(|s| {
            let m = landmarks.get(&s.landmark?)?;
            let x = interpolate_pose(&log.truth, s.t)?.to_vector();
            let (h, _, _) = range_bearing(&x, m)?;
            Some(Vector2::new(
                s.z.range - h.range,
                wrap_angle(s.z.bearing - h.bearing),
            ))
        })
        .collect();
    if residuals.is_empty() {
        return Err(CalibrateError::NoSightings);
    }
    let n = residuals.len() as f64;
    let mean = residuals.iter().sum::<Vector2<f64>>() / n;
    let var = residuals
        .iter()
        .map(|r| (r - mean).component_mul(&(r - mean)))
        .sum::<Vector2<f64>>()
        / n;
    let (sr, sb) = (var.x.sqrt(), var.y.sqrt());
    let info = Matrix2::new(1.0 / (sr * sr), 0.0, 0.0, 1.0 / (sb * sb));
    let bound = chi_square_quantile(0.95, 2.0);
    let inside = residuals
        .iter()
        .map(|r| r - mean)
        .filter(|r| (r.transpose() * info * r)[(0, 0)] <= bound)
        .count();
    Ok(SensorFit {
        sightings: residuals.len(),
        range_bias: mean.x,
        bearing_bias: mean.y,
        sigma_range: sr,
        sigma_bearing: sb,
        inside_95: inside as f64 / n,
    })
}

/// A window's end-pose error and the seven basis covariances (see the module docs).
struct Window {
    error: Vector3<f64>,
    basis: [Matrix3<f64>; 7],
}

/// The seven products of the parameters that weight the basis covariances.
fn weights(noise: &VelocityNoiseDensity) -> [f64; 7] {
    let a = noise.alpha;
    let s = noise.floor;
    [
        a[0] * a[0],
        2.0 * a[0] * a[1],
        a[1] * a[1],
        a[2] * a[2],
        2.0 * a[2] * a[3],
        a[3] * a[3],
        s * s,
    ]
}

fn windows(log: &Log, window: f64) -> Vec<Window> {
    let steps = io::log_steps(log, None);
    let mut out = Vec::new();
    let mut k = 0;
    while k < steps.len() {
        let start = steps[k].t - steps[k].control.dt;
        let Some(x0) = interpolate_pose(&log.truth, start) else {
            k += 1;
            continue;
        };
        let mut x = x0.to_vector();
        let mut basis = [Matrix3::zeros(); 7];
        let mut end = start;
        while k < steps.len() && end - start < window {
            let u = &steps[k].control;
            let (next, g, v) = velocity_motion(&x, u);
            if u.dt > 0.0 {
                let (av, aw) = (u.v.abs(), u.omega.abs());
                let controls = [av * av, av * aw, aw * aw];
                for (j, b) in basis.iter_mut().enumerate() {
                    let added = match j {
                        0..=2 => {
                            let c = v.column(0);
                            c * c.transpose() * (controls[j] / u.dt)
                        }
                        3..=5 => {
                            let c = v.column(1);
                            c * c.transpose() * (controls[j - 3] / u.dt)
                        }
                        _ => Matrix3::identity() * u.dt,
                    };
                    *b = g * *b * g.transpose() + added;
                }
            }
            x = next;
            end = steps[k].t;
            k += 1;
        }
        if end - start < window * (1.0 - 1e-9) {
            break;
        }
        if let Some(truth) = interpolate_pose(&log.truth, end) {
            let t = truth.to_vector();
            out.push(Window {
                error: Vector3::new(t.x - x.x, t.y - x.y, wrap_angle(t.z - x.z)),
                basis,
            });
        }
    }
    out
}

/// The windows' covariance under `noise` and its (NLL term, NEES).
fn window_terms(w: &Window, c: &[f64; 7]) -> Option<(f64, f64)> {
    let mut sigma = Matrix3::identity() * 1e-12;
    for (b, cj) in w.basis.iter().zip(c) {
        sigma += b * *cj;
    }
    let chol = sigma.cholesky()?;
    let nees = (w.error.transpose() * chol.inverse() * w.error)[(0, 0)];
    let log_det = 2.0 * chol.l().diagonal().map(f64::ln).sum();
    Some((0.5 * (nees + log_det), nees))
}

fn noise_from(p: &[f64; 5]) -> VelocityNoiseDensity {
    VelocityNoiseDensity {
        alpha: [p[0].exp(), p[1].exp(), p[2].exp(), p[3].exp()],
        floor: p[4].exp(),
    }
}

/// Minimises `f` from `start` by Nelder-Mead (reflection 1, expansion 2, contraction ½,
/// shrink ½) until the simplex's values agree to `1e-9` relative or `iterations` pass.
fn nelder_mead(f: impl Fn(&[f64; 5]) -> f64, start: [f64; 5], iterations: usize) -> [f64; 5] {
    let mut simplex: Vec<([f64; 5], f64)> = (0..=5)
        .map(|i| {
            let mut p = start;
            if i > 0 {
                p[i - 1] += 0.5;
            }
            (p, f(&p))
        })
        .collect();
    let along = |a: &[f64; 5], b: &[f64; 5], t: f64| -> [f64; 5] {
        std::array::from_fn(|i| a[i] + t * (b[i] - a[i]))
    };
    for _ in 0..iterations {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (best, worst) = (simplex[0].1, simplex[5].1);
        if (worst - best).abs() <= 1e-9 * best.abs().max(1.0) {
            break;
        }
        let centroid: [f64; 5] =
            std::array::from_fn(|i| simplex[..5].iter().map(|(p, _)| p[i]).sum::<f64>() / 5.0);
        let reflected = along(&centroid, &simplex[5].0, -1.0);
        let fr = f(&reflected);
        if fr < simplex[0].1 {
            let expanded = along(&centroid, &simplex[5].0, -2.0);
            let fe = f(&expanded);
            simplex[5] = if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            };
        } else if fr < simplex[4].1 {
            simplex[5] = (reflected, fr);
        } else {
            let contracted = along(&centroid, &simplex[5].0, 0.5);
            let fc = f(&contracted);
            if fc < simplex[5].1 {
                simplex[5] = (contracted, fc);
            } else {
                let best = simplex[0].0;
                for entry in simplex.iter_mut().skip(1) {
                    entry.0 = along(&best, &entry.0, 0.5);
                    entry.1 = f(&entry.0);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    simplex[0].0
}

/// Fits the velocity-noise densities to windows of `window` seconds (see the module docs).
pub fn calibrate_motion(log: &Log, window: f64) -> Result<MotionFit, CalibrateError> {
    const NEEDED: usize = 10;
    if log.truth.is_empty() {
        return Err(CalibrateError::NoTruth);
    }
    let windows = windows(log, window);
    if windows.len() < NEEDED {
        return Err(CalibrateError::TooFewWindows {
            needed: NEEDED,
            window,
            found: windows.len(),
        });
    }
    let nll = |p: &[f64; 5]| {
        let c = weights(&noise_from(p));
        windows
            .iter()
            .map(|w| window_terms(w, &c).map_or(f64::INFINITY, |t| t.0))
            .sum::<f64>()
    };
    let d = io::DEFAULT_MOTION_NOISE;
    let start = [d.alpha[0], d.alpha[1], d.alpha[2], d.alpha[3], d.floor].map(f64::ln);
    // Restarts from the last optimum: Nelder-Mead stalls on long valleys.
    let mut p = start;
    for _ in 0..4 {
        p = nelder_mead(nll, p, 2000);
    }
    let noise = noise_from(&p);
    let c = weights(&noise);
    let nees: Vec<f64> = windows
        .iter()
        .filter_map(|w| window_terms(w, &c).map(|t| t.1))
        .collect();
    Ok(MotionFit {
        windows: windows.len(),
        window_s: window,
        noise,
        average_nees: nees.iter().sum::<f64>() / nees.len() as f64,
        nees_band: average_chi_square_band(3.0, nees.len()),
    })
}

/// The covariance a motion model predicts for `window` seconds of a constant command
/// `(v, ω)` from the origin: what two fits can be compared by when their α's trade off
/// (a run at one speed cannot separate `α₁|v|` from `α₂|ω|`).
pub fn predicted_covariance(
    noise: &VelocityNoiseDensity,
    v: f64,
    omega: f64,
    window: f64,
    steps: usize,
) -> Matrix3<f64> {
    let u = crate::models::VelocityControl {
        v,
        omega,
        dt: window / steps as f64,
    };
    let (mut x, mut sigma) = (Vector3::zeros(), Matrix3::zeros());
    for _ in 0..steps {
        let (next, g, vj) = velocity_motion(&x, &u);
        sigma = g * sigma * g.transpose() + noise.state_noise(&vj, &u);
        x = next;
    }
    sigma
}
