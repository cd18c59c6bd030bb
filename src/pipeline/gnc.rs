//! Graduated non-convexity (Yang, Antonante, Tzoumas & Carlone, 2020) for pose graphs with
//! outlier loop closures, needing no good guess.
//!
//! GNC minimises `Σᵢ ρ_μ(sᵢ)` (sᵢ = rᵢᵀ Ωᵢ rᵢ) by alternating a weighted least-squares solve
//! with closed-form weights, while the surrogate ρ_μ is moved from convex (μ far from its end)
//! to the robust loss:
//!
//! - truncated least squares (TLS), threshold c̄²: `wᵢ = 1` for `sᵢ ≤ μ c̄²/(μ+1)`, `wᵢ = 0` for
//!   `sᵢ ≥ (μ+1) c̄²/μ`, else `c̄ √(μ(μ+1)/sᵢ) − μ`; μ₀ = c̄²/(2 s_max − c̄²), μ ← 1.4 μ;
//! - Geman-McClure: `wᵢ = (μ c̄² / (sᵢ + μ c̄²))²`; μ₀ = 2 s_max / c̄², μ ← μ / 1.4 down to 1.
//!
//! The weighted solve is SE-Sync's chordal relaxation with every loop closure's κ and τ scaled
//! by its weight: a global, linear solve (rotations, then translations) that does not depend
//! on the previous estimate, as Yang et al. use a global solver, so that early weights computed
//! from a corrupted estimate cannot lock it in (warm-started Levenberg-Marquardt does lock in:
//! 35 m off on M3500 with 10 % false closures). A closure of weight 0 is left out of its
//! systems, so each solve gets cheaper as closures are rejected. Odometry (consecutive ids)
//! keeps weight 1; the candidates are the problem's loop closures.
//!
//! At the end every closure is in (weight ≥ ½: weight 1) or out (switched off by
//! `RobustKernel::Weighted(0)`, outside the pattern of `H`), and one Levenberg-Marquardt solve
//! from the inliers' chordal start gives the estimate: the inliers' optimum. On M3500 with
//! 545 false closures that is 10 chordal solves and one LM solve, 0.3 s, where one DCS solve
//! from the odometry chain takes 0.55 s (`benches/robust/run.sh`).

use std::collections::HashMap;

use serde::Serialize;

use super::Problem;
use crate::dataset::Dataset;
use crate::eval::chi_square_quantile;
use crate::graph::{FactorId, RobustKernel};
use crate::init::{InitError, RelativePose, chordal_initialisation_remembering};
use crate::solve::{Options, SolveError};

use super::with_initialised_poses;

/// The robust loss GNC ends at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum GncLoss {
    /// Truncated least squares: a closure beyond the threshold has no weight.
    TruncatedLeastSquares,
    /// Geman-McClure: weights fall smoothly beyond the threshold.
    GemanMcClure,
}

/// Settings of GNC.
#[derive(Clone, Debug)]
pub struct GncOptions {
    /// The loss at the end of the continuation.
    pub loss: GncLoss,
    /// The inlier probability whose χ² quantile (of each factor's residual dimension) is the
    /// threshold c̄².
    pub inlier_probability: f64,
    /// μ's factor per outer iteration.
    pub mu_step: f64,
    /// Outer iterations (weight updates) at most.
    pub max_iterations: usize,
    /// The final solve's LM settings (on the inliers, from their chordal start).
    pub inner: Options,
}

impl Default for GncOptions {
    fn default() -> Self {
        Self {
            loss: GncLoss::TruncatedLeastSquares,
            inlier_probability: 0.99,
            mu_step: 1.4,
            max_iterations: 100,
            inner: Options::default(),
        }
    }
}

/// What GNC did.
#[derive(Clone, Debug, Serialize)]
pub struct GncSummary {
    /// The loop closures and their final weights.
    #[serde(skip)]
    pub weights: Vec<(FactorId, f64)>,
    /// The loop closures GNC rejected (final weight below ½).
    #[serde(skip)]
    pub rejected: Vec<FactorId>,
    /// `rejected.len()`.
    pub rejected_count: usize,
    /// The loop closures weighed (the problem's [`loop_closures`](Problem::loop_closures));
    /// without any, GNC is the plain solve and runs no outer iteration.
    pub closures: usize,
    /// Outer iterations run.
    pub iterations: usize,
    /// Every weight within 10⁻³ of 0 or 1.
    pub converged: bool,
    /// chi2 of the final weighted estimate.
    pub final_chi2: f64,
}

/// Why GNC stopped without an estimate.
#[derive(Debug, thiserror::Error)]
pub enum GncError {
    /// The weighted chordal start failed.
    #[error("the weighted chordal solve failed: {0}")]
    Init(#[from] InitError),
    /// A weighted solve failed.
    #[error("the weighted solve failed: {0}")]
    Solve(#[from] SolveError),
    /// A residual could not be evaluated.
    #[error("evaluating the residuals failed: {0}")]
    Evaluation(#[from] crate::graph::FactorError),
    /// A closure's weight could not be set (its factor is gone from the graph).
    #[error("setting a closure's weight failed: {0}")]
    Graph(#[from] crate::graph::GraphError),
}

/// TLS or Geman-McClure weight of a factor with `s = rᵀΩr` at control `mu`, threshold `c2`.
fn weight(loss: GncLoss, s: f64, mu: f64, c2: f64) -> f64 {
    match loss {
        GncLoss::TruncatedLeastSquares => {
            if s <= mu / (mu + 1.0) * c2 {
                1.0
            } else if s >= (mu + 1.0) / mu * c2 {
                0.0
            } else {
                ((c2 * mu * (mu + 1.0) / s).sqrt() - mu).clamp(0.0, 1.0)
            }
        }
        GncLoss::GemanMcClure => {
            let a = mu * c2;
            (a / (s + a)).powi(2)
        }
    }
}

/// Runs GNC on `problem` (a pose graph; `dataset` places landmarks after each chordal solve),
/// leaving the decision as kernels on the loop closures (`Weighted(1)` in, `Weighted(0)` out)
/// and the inliers' optimum in `problem.values`; [`GncSummary::weights`] keeps the
/// continuation's last weights. Without loop closures it is the plain solve.
///
/// ```
/// use tether::pipeline::{GncOptions, build_problem, graduated_non_convexity};
///
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
/// let (mut dataset, _) = tether::io::load(&path, &Default::default()).unwrap();
/// let planted = tether::sim::add_false_loop_closures(&mut dataset, 0.1, 5);
/// let mut problem = build_problem(&dataset, Default::default()).unwrap();
/// let gnc = graduated_non_convexity(&dataset, &mut problem, &GncOptions::default()).unwrap();
/// // The planted closures are the last edges; every one of them is rejected.
/// let false_ones = &problem.edge_factors[dataset.edges.len() - planted..];
/// assert!(false_ones.iter().all(|id| gnc.rejected.contains(id)));
/// assert!(gnc.converged && gnc.rejected_count < planted + planted / 20);
/// ```
pub fn graduated_non_convexity(
    dataset: &Dataset,
    problem: &mut Problem,
    options: &GncOptions,
) -> Result<GncSummary, GncError> {
    // Relative-pose index of every loop closure (relative poses come from the SE2/SE3 edges
    // in file order, as the factors do).
    let mut relative_of: HashMap<FactorId, usize> = HashMap::new();
    let mut next = 0;
    for (edge, &id) in dataset.edges.iter().zip(&problem.edge_factors) {
        if matches!(
            edge.measurement,
            crate::dataset::Measurement::SE2 { .. } | crate::dataset::Measurement::SE3 { .. }
        ) {
            relative_of.insert(id, next);
            next += 1;
        }
    }
    let candidates = problem.loop_closures.clone();
    let thresholds: Vec<f64> = candidates
        .iter()
        .map(|&id| {
            let dim = problem.graph.get(id).map_or(3, |f| f.residual_dim());
            chi_square_quantile(options.inlier_probability, dim as f64)
        })
        .collect();
    let inner = WeightedChordal {
        dataset,
        start: problem.values.clone(),
        relative_of,
    };
    let mut weights = vec![1.0; candidates.len()];
    let mut mu = 0.0;
    let mut iterations = 0;
    let mut converged = true;
    while !candidates.is_empty() {
        inner.solve(problem, &candidates, &weights)?;
        let squared: HashMap<FactorId, f64> = problem
            .graph
            .factor_errors(&problem.values)?
            .into_iter()
            .map(|r| (r.id, r.squared_error))
            .collect();
        let s: Vec<f64> = candidates.iter().map(|id| squared[id]).collect();
        if iterations == 0 {
            let ratio = s
                .iter()
                .zip(&thresholds)
                .map(|(s, c2)| s / c2)
                .fold(0.0, f64::max);
            mu = match options.loss {
                GncLoss::TruncatedLeastSquares => 1.0 / (2.0 * ratio - 1.0).max(1e-6),
                GncLoss::GemanMcClure => (2.0 * ratio).max(1.0),
            };
        }
        iterations += 1;
        weights = s
            .iter()
            .zip(&thresholds)
            .map(|(&s, &c2)| weight(options.loss, s, mu, c2))
            .collect();
        converged = weights.iter().all(|&w| !(1e-3..=1.0 - 1e-3).contains(&w));
        let at_end = match options.loss {
            GncLoss::TruncatedLeastSquares => converged,
            GncLoss::GemanMcClure => mu <= 1.0,
        };
        if at_end || iterations >= options.max_iterations {
            break;
        }
        mu = match options.loss {
            GncLoss::TruncatedLeastSquares => mu * options.mu_step,
            GncLoss::GemanMcClure => (mu / options.mu_step).max(1.0),
        };
    }
    // The decision: a closure is in (weight 1) or out (switched off, outside the pattern of
    // H); the estimate is the inliers' optimum, from their chordal start.
    let decided: Vec<f64> = weights
        .iter()
        .map(|&w| if w < 0.5 { 0.0 } else { 1.0 })
        .collect();
    for (&id, &w) in candidates.iter().zip(&decided) {
        problem
            .graph
            .set_factor_kernel(id, Some(RobustKernel::Weighted(w)))?;
    }
    if !candidates.is_empty() {
        inner.solve(problem, &candidates, &decided)?;
    }
    problem.optimize(&options.inner)?;
    let final_chi2 = problem.graph.chi2(&problem.values)?;
    let rejected: Vec<FactorId> = candidates
        .iter()
        .zip(&weights)
        .filter(|(_, w)| **w < 0.5)
        .map(|(id, _)| *id)
        .collect();
    Ok(GncSummary {
        weights: candidates.iter().copied().zip(weights).collect(),
        rejected_count: rejected.len(),
        closures: candidates.len(),
        rejected,
        iterations,
        converged,
        final_chi2,
    })
}

/// GNC's weighted solve: SE-Sync's chordal relaxation of the relative poses with every
/// loop closure's κ and τ scaled by its weight, from `start`; closures of weight 0 are left
/// out of its systems, so that it gets cheaper as closures are rejected.
struct WeightedChordal<'a> {
    dataset: &'a Dataset,
    start: crate::graph::Values,
    /// Each candidate's index among the problem's relative poses.
    relative_of: HashMap<FactorId, usize>,
}

impl WeightedChordal<'_> {
    /// `problem.values` ← the weighted chordal estimate (`weights` of the `candidates`).
    fn solve(
        &self,
        problem: &mut Problem,
        candidates: &[FactorId],
        weights: &[f64],
    ) -> Result<(), GncError> {
        let mut scale = vec![1.0; problem.relative_poses.len()];
        for (id, &w) in candidates.iter().zip(weights) {
            if let Some(&k) = self.relative_of.get(id) {
                scale[k] = w;
            }
        }
        let relative: Vec<RelativePose> = problem
            .relative_poses
            .iter()
            .zip(&scale)
            .filter(|(_, w)| **w > 0.0)
            .map(|(r, &w)| RelativePose {
                kappa: r.kappa * w,
                tau: r.tau * w,
                ..*r
            })
            .collect();
        let solved = chordal_initialisation_remembering(
            &relative,
            &[],
            &self.start,
            &problem.fixed,
            &problem.orderings,
        )?;
        problem.values = with_initialised_poses(self.dataset, &self.start, &solved);
        Ok(())
    }
}
