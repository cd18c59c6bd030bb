//! The unscented transform (Probabilistic Robotics §3.4, Julier & Uhlmann): a Gaussian pushed
//! through a nonlinear function by `2n + 1` deterministically chosen sigma points.
//!
//! With `λ = α²(n + κ) − n` and `L Lᵀ = (n + λ) Σ` (Cholesky), the sigma points are
//! `X₀ = μ`, `Xᵢ = μ + Lᵢ`, `Xₙ₊ᵢ = μ − Lᵢ`, with weights
//! `w₀ᵐ = λ/(n + λ)`, `w₀ᶜ = w₀ᵐ + (1 − α² + β)`, `wᵢᵐ = wᵢᶜ = 1/(2(n + λ))`. The transformed
//! mean is `Σ wᵢᵐ f(Xᵢ)`, the covariance `Σ wᵢᶜ (f(Xᵢ) − μ′)(f(Xᵢ) − μ′)ᵀ` and the cross
//! covariance `Σ wᵢᶜ (Xᵢ − μ)(f(Xᵢ) − μ′)ᵀ` (for the Kalman gain). For an affine `f` the result
//! is exact. Angles in the output need a circular mean and wrapped differences: pass their
//! indices in [`UnscentedParams::angles`].
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use tether::filter::{UnscentedParams, unscented_transform};
//!
//! let (mean, cov) = (DVector::from_vec(vec![1.0, 2.0]), DMatrix::identity(2, 2) * 0.1);
//! let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
//! let t = unscented_transform(&mean, &cov, &UnscentedParams::default(), |x| &a * x).unwrap();
//! assert!((t.mean - &a * &mean).norm() < 1e-12);
//! assert!((t.covariance - &a * &cov * a.transpose()).norm() < 1e-12);
//! ```

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geometry::wrap_angle;

/// The sigma-point parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnscentedParams {
    /// Spread of the points around the mean (`0 < α ≤ 1`).
    pub alpha: f64,
    /// Prior knowledge of the distribution (2 is optimal for a Gaussian).
    pub beta: f64,
    /// Secondary scaling (`κ ≥ 0` keeps the covariance positive semidefinite).
    pub kappa: f64,
    /// Output components that are angles (circular mean, wrapped differences).
    pub angles: Vec<usize>,
}

impl Default for UnscentedParams {
    /// α = 1, β = 2, κ = 0: `n + λ = n`, all weights positive but the centre's.
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 2.0,
            kappa: 0.0,
            angles: Vec::new(),
        }
    }
}

/// Why the unscented transform cannot run.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum UnscentedError {
    /// `α` outside `(0, 1]`, or a parameter that is not finite.
    #[error(
        "alpha must be in (0, 1] and beta, kappa finite (found alpha {alpha}, beta {beta}, kappa {kappa})"
    )]
    InvalidParameters {
        /// α.
        alpha: f64,
        /// β.
        beta: f64,
        /// κ.
        kappa: f64,
    },
    /// `n + λ ≤ 0`: the sigma points' spread `(n + λ) Σ` is not positive definite.
    #[error(
        "n + lambda = {0} is not positive: the sigma points' spread (n + lambda) Σ is not positive definite (raise kappa or alpha)"
    )]
    NonPositiveSpread(f64),
    /// `Σ` is not positive definite (or not square, or not finite).
    #[error("the covariance is not positive definite")]
    CovarianceNotPositiveDefinite,
}

/// The transformed Gaussian.
#[derive(Clone, Debug)]
pub struct Transformed {
    /// `μ′ = Σ wᵢᵐ f(Xᵢ)`.
    pub mean: DVector<f64>,
    /// `Σ′ = Σ wᵢᶜ (f(Xᵢ) − μ′)(f(Xᵢ) − μ′)ᵀ`.
    pub covariance: DMatrix<f64>,
    /// `Σ wᵢᶜ (Xᵢ − μ)(f(Xᵢ) − μ′)ᵀ`.
    pub cross_covariance: DMatrix<f64>,
}

/// The `2n + 1` sigma points of a Gaussian with their weights.
#[derive(Clone, Debug)]
pub struct SigmaPoints {
    /// `μ`, then `μ + Lᵢ`, then `μ − Lᵢ`.
    pub points: Vec<DVector<f64>>,
    /// `wᵢᵐ`.
    pub mean_weights: Vec<f64>,
    /// `wᵢᶜ`.
    pub covariance_weights: Vec<f64>,
}

/// The sigma points of `N(mean, covariance)`: `μ`, `μ ± Lᵢ` with `L Lᵀ = (n + λ) Σ`,
/// `λ = α²(n + κ) − n`.
pub fn sigma_points(
    mean: &DVector<f64>,
    covariance: &DMatrix<f64>,
    params: &UnscentedParams,
) -> Result<SigmaPoints, UnscentedError> {
    let (alpha, beta, kappa) = (params.alpha, params.beta, params.kappa);
    if !(alpha > 0.0 && alpha <= 1.0 && beta.is_finite() && kappa.is_finite()) {
        return Err(UnscentedError::InvalidParameters { alpha, beta, kappa });
    }
    let n = mean.len() as f64;
    let lambda = alpha * alpha * (n + kappa) - n;
    let spread = n + lambda;
    if spread <= 0.0 {
        return Err(UnscentedError::NonPositiveSpread(spread));
    }
    if covariance.nrows() != mean.len()
        || covariance.ncols() != mean.len()
        || covariance.iter().any(|v| !v.is_finite())
    {
        return Err(UnscentedError::CovarianceNotPositiveDefinite);
    }
    let l = (covariance * spread)
        .cholesky()
        .ok_or(UnscentedError::CovarianceNotPositiveDefinite)?
        .unpack();
    let mut points = Vec::with_capacity(2 * mean.len() + 1);
    points.push(mean.clone());
    for i in 0..mean.len() {
        points.push(mean + l.column(i));
    }
    for i in 0..mean.len() {
        points.push(mean - l.column(i));
    }
    let w = 1.0 / (2.0 * spread);
    let mut wm = vec![w; points.len()];
    let mut wc = wm.clone();
    wm[0] = lambda / spread;
    wc[0] = lambda / spread + (1.0 - alpha * alpha + beta);
    Ok(SigmaPoints {
        points,
        mean_weights: wm,
        covariance_weights: wc,
    })
}

/// Pushes `N(mean, covariance)` through `f`: `μ′ = Σ wᵢᵐ f(Xᵢ)`,
/// `Σ′ = Σ wᵢᶜ (f(Xᵢ) − μ′)(f(Xᵢ) − μ′)ᵀ` and the cross covariance with the input.
pub fn unscented_transform(
    mean: &DVector<f64>,
    covariance: &DMatrix<f64>,
    params: &UnscentedParams,
    f: impl Fn(&DVector<f64>) -> DVector<f64>,
) -> Result<Transformed, UnscentedError> {
    let SigmaPoints {
        points,
        mean_weights: wm,
        covariance_weights: wc,
    } = sigma_points(mean, covariance, params)?;
    let images: Vec<DVector<f64>> = points.iter().map(&f).collect();
    let m = images[0].len();
    let mut out_mean = DVector::zeros(m);
    for (y, w) in images.iter().zip(&wm) {
        out_mean += y * *w;
    }
    // Angles: the weighted circular mean.
    for &a in &params.angles {
        let (s, c) = images.iter().zip(&wm).fold((0.0, 0.0), |(s, c), (y, w)| {
            (s + w * y[a].sin(), c + w * y[a].cos())
        });
        out_mean[a] = s.atan2(c);
    }
    let mut cov = DMatrix::zeros(m, m);
    let mut cross = DMatrix::zeros(mean.len(), m);
    for ((x, y), w) in points.iter().zip(&images).zip(&wc) {
        let mut dy = y - &out_mean;
        for &a in &params.angles {
            dy[a] = wrap_angle(dy[a]);
        }
        cov += &dy * dy.transpose() * *w;
        cross += (x - mean) * dy.transpose() * *w;
    }
    Ok(Transformed {
        mean: out_mean,
        covariance: cov,
        cross_covariance: cross,
    })
}
