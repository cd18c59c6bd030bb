//! Accuracy and consistency: ATE and RPE after SE(2) alignment (by index for simulated runs,
//! by timestamp with SE(2)/SE(3)/Sim(3) alignment in [`trajectory_errors`]), landmark RMSE, NEES/NIS with
//! chi-square bounds.

mod chi_square;
mod trajectory;

pub use chi_square::{chi_square_cdf, chi_square_quantile, ln_gamma, regularized_lower_gamma};
pub use trajectory::{
    Alignment, MapError, Similarity, StampedPose, TrajectoryErrors, associate, default_alignment,
    map_rmse, planar_pose, trajectory_errors, umeyama,
};

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::geometry::{SE2, wrap_angle};

/// The rigid motion `T` minimising `Σ ‖T pᵢ − qᵢ‖²` (2D Kabsch/Umeyama without scale).
pub fn align_se2(estimate: &[Vector2<f64>], truth: &[Vector2<f64>]) -> SE2 {
    let n = estimate.len().min(truth.len());
    if n == 0 {
        return SE2::identity();
    }
    let mean = |v: &[Vector2<f64>]| v[..n].iter().sum::<Vector2<f64>>() / n as f64;
    let (mp, mq) = (mean(estimate), mean(truth));
    let mut cov = Matrix2::zeros();
    for (p, q) in estimate.iter().zip(truth).take(n) {
        cov += (q - mq) * (p - mp).transpose();
    }
    // The optimal rotation angle maximises tr(R Cᵀ): θ = atan2(C₁₀ − C₀₁, C₀₀ + C₁₁).
    let theta = (cov[(1, 0)] - cov[(0, 1)]).atan2(cov[(0, 0)] + cov[(1, 1)]);
    let r = SE2::new(0.0, 0.0, theta);
    let t = mq - r.rotation() * mp;
    SE2::new(t.x, t.y, theta)
}

/// Trajectory and map errors of an estimate against the ground truth.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct Accuracy {
    /// Absolute trajectory error: RMSE of positions after alignment (m).
    pub ate: f64,
    /// Relative pose error over one step: RMSE of the translation of `ΔTₜᵣᵤₑ⁻¹ ΔTₑₛₜ` (m).
    pub rpe_translation: f64,
    /// ... and of its rotation (rad).
    pub rpe_rotation: f64,
    /// Position error of the final pose, without alignment (m).
    pub final_position_error: f64,
    /// RMSE of landmark positions after the trajectory's alignment (m), over mapped landmarks.
    pub landmark_rmse: f64,
    /// How many estimated landmarks are matched to a true one (two estimates of one true
    /// landmark count twice).
    pub landmarks_mapped: usize,
    /// How many distinct true landmarks the estimate has.
    pub distinct_landmarks_mapped: usize,
}

/// Errors of `poses` (aligned to `truth` by [`align_se2`]) and of `landmarks` given as
/// `(true id, estimated position)`.
pub fn accuracy(
    poses: &[SE2],
    truth: &[SE2],
    landmarks: &[(usize, Vector2<f64>)],
    true_landmarks: &[[f64; 2]],
) -> Accuracy {
    let n = poses.len().min(truth.len());
    if n == 0 {
        return Accuracy::default();
    }
    let est: Vec<Vector2<f64>> = poses[..n].iter().map(|p| p.t).collect();
    let gt: Vec<Vector2<f64>> = truth[..n].iter().map(|p| p.t).collect();
    let align = align_se2(&est, &gt);
    let rms = |sum: f64, count: usize| {
        if count == 0 {
            0.0
        } else {
            (sum / count as f64).sqrt()
        }
    };
    let ate = rms(
        est.iter()
            .zip(&gt)
            .map(|(p, q)| (align.act(p) - q).norm_squared())
            .sum(),
        n,
    );
    let (mut rt, mut rr) = (0.0, 0.0);
    for k in 1..n {
        let e = truth[k - 1]
            .between(&truth[k])
            .inverse()
            .compose(&poses[k - 1].between(&poses[k]));
        rt += e.t.norm_squared();
        rr += wrap_angle(e.theta).powi(2);
    }
    let mut lm = 0.0;
    for (id, m) in landmarks {
        let t = true_landmarks[*id];
        lm += (align.act(m) - Vector2::new(t[0], t[1])).norm_squared();
    }
    Accuracy {
        ate,
        rpe_translation: rms(rt, n - 1),
        rpe_rotation: rms(rr, n - 1),
        final_position_error: (poses[n - 1].t - truth[n - 1].t).norm(),
        landmark_rmse: rms(lm, landmarks.len()),
        landmarks_mapped: landmarks.len(),
        distinct_landmarks_mapped: landmarks
            .iter()
            .map(|(id, _)| *id)
            .collect::<std::collections::HashSet<_>>()
            .len(),
    }
}

/// Inverse of the standard normal CDF (Acklam's rational approximation, |error| < 1.2e-9).
pub fn standard_normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383_577_518_672_69e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Two-sided 95 % band for the average of `runs` independent chi-square(`dof`) values.
pub fn average_chi_square_band(dof: f64, runs: usize) -> (f64, f64) {
    let k = dof * runs as f64;
    (
        chi_square_quantile(0.025, k) / runs as f64,
        chi_square_quantile(0.975, k) / runs as f64,
    )
}

/// Normalised estimation error squared of a pose estimate: `eᵀ Σ⁻¹ e`, `e = x − x̂` (angle wrapped).
pub fn pose_nees(estimate: &SE2, covariance: &nalgebra::Matrix3<f64>, truth: &SE2) -> Option<f64> {
    let e = nalgebra::Vector3::new(
        truth.t.x - estimate.t.x,
        truth.t.y - estimate.t.y,
        wrap_angle(truth.theta - estimate.theta),
    );
    covariance
        .try_inverse()
        .map(|inv| (e.transpose() * inv * e)[(0, 0)])
}

/// The pose NEES of every step after the first (the first pose is known), skipping steps whose
/// covariance cannot be inverted.
pub fn pose_nees_series(
    poses: &[SE2],
    covariances: &[nalgebra::Matrix3<f64>],
    truth: &[SE2],
) -> Vec<f64> {
    poses
        .iter()
        .zip(covariances)
        .zip(truth)
        .skip(1)
        .filter_map(|((p, c), t)| pose_nees(p, c, t))
        .collect()
}

/// `(median, max)` of a set of durations (0 for an empty one).
pub fn median_and_max(times: &[f64]) -> (f64, f64) {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    (
        sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        sorted.last().copied().unwrap_or(0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_recovers_a_rigid_motion() {
        let truth: Vec<Vector2<f64>> = (0..10)
            .map(|k| Vector2::new(k as f64, (k * k) as f64 * 0.1))
            .collect();
        let t = SE2::new(3.0, -1.0, 0.7);
        let moved: Vec<Vector2<f64>> = truth.iter().map(|p| t.act(p)).collect();
        let a = align_se2(&moved, &truth);
        for (p, q) in moved.iter().zip(&truth) {
            assert!((a.act(p) - q).norm() < 1e-12);
        }
    }

    #[test]
    fn quantiles_match_tables() {
        assert!((standard_normal_quantile(0.975) - 1.959964).abs() < 1e-6);
    }
}
