//! Sampling shared by the particle filters (FastSLAM, Monte Carlo localisation): draws from a
//! pose Gaussian, low-variance resampling, log-weights, and the moments of a weighted set of
//! pose beliefs.

use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand::rngs::StdRng;
use rand_distr::StandardNormal;

use crate::geometry::wrap_angle;

/// A draw of `N(mean, covariance)` for a positive semidefinite 3×3 covariance (a zero or
/// rank-deficient one samples only its range).
pub fn sample_gaussian(
    mean: &Vector3<f64>,
    covariance: &Matrix3<f64>,
    rng: &mut StdRng,
) -> Vector3<f64> {
    let n = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
    let draw = match covariance.cholesky() {
        Some(c) => c.l() * n,
        None => {
            let e = covariance.symmetric_eigen();
            let scale = e.eigenvalues.map(|v| v.max(0.0).sqrt());
            e.eigenvectors * scale.component_mul(&n)
        }
    };
    let mut x = mean + draw;
    x.z = wrap_angle(x.z);
    x
}

/// Low-variance resampling (Probabilistic Robotics Table 4.4): M indices drawn with one random
/// offset, spaced `1/M` along the cumulative weights.
pub fn low_variance_indices(weights: &[f64], rng: &mut StdRng) -> Vec<usize> {
    let m = weights.len();
    let r = rng.random::<f64>() / m as f64;
    let (mut c, mut i) = (weights[0], 0);
    (0..m)
        .map(|k| {
            let u = r + k as f64 / m as f64;
            while u > c && i + 1 < m {
                i += 1;
                c += weights[i];
            }
            i
        })
        .collect()
}

/// Normalised weights from log-weights: `wᵢ = exp(ℓᵢ − max ℓ) / Σⱼ exp(ℓⱼ − max ℓ)`, which
/// neither underflows nor overflows; uniform when no log-weight is finite.
pub fn normalised_weights(log_weights: &[f64]) -> Vec<f64> {
    let max = log_weights
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return vec![1.0 / log_weights.len() as f64; log_weights.len()];
    }
    let w: Vec<f64> = log_weights.iter().map(|l| (l - max).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.into_iter().map(|v| v / sum).collect()
}

/// The effective sample size `1 / Σ wᵢ²` of normalised weights.
pub fn effective_sample_size(weights: &[f64]) -> f64 {
    1.0 / weights.iter().map(|w| w * w).sum::<f64>()
}

/// The mixture of `N(μᵢ, Σᵢ)` with weights `wᵢ`: the weighted mean (circular in θ) and the
/// covariance `Σ wᵢ (Σᵢ + dᵢ dᵢᵀ)`, `dᵢ = μᵢ − μ`.
pub fn mixture<'a>(
    weights: &[f64],
    beliefs: impl Iterator<Item = (&'a Vector3<f64>, &'a Matrix3<f64>)> + Clone,
) -> (Vector3<f64>, Matrix3<f64>) {
    let (mut mean, mut s, mut c) = (Vector3::zeros(), 0.0, 0.0);
    for ((m, _), w) in beliefs.clone().zip(weights) {
        mean += m * *w;
        s += w * m.z.sin();
        c += w * m.z.cos();
    }
    mean.z = s.atan2(c);
    let mut cov = Matrix3::zeros();
    for ((m, spread), w) in beliefs.zip(weights) {
        let mut d = m - mean;
        d.z = wrap_angle(d.z);
        cov += (d * d.transpose() + spread) * *w;
    }
    (mean, cov)
}
