//! Step strategies over one evaluation workspace: each turns the factored normal equations
//! into a step, predicts what the step gains, and adapts after seeing what it gained.
//!
//! With `χ²(x) = Σ rᵀΩr`, `g = JᵀΩr` and `H = JᵀΩJ`, the quadratic model is
//! `m(δ) = χ² + 2gᵀδ + δᵀHδ` and its predicted decrease `−2gᵀδ − δᵀHδ`.
//! - Gauss-Newton: `H δ = −g`, always taken.
//! - Levenberg-Marquardt: `(H + λD) δ = −g` with `D = clamp(diag H)`; the decrease simplifies
//!   to `δᵀ(λDδ − g)`; λ follows Nielsen's rule on the gain ratio ρ = actual / predicted.
//! - Powell's dogleg: the Gauss-Newton step `δ_gn` and the Cauchy point
//!   `δ_sd = −(gᵀg / gᵀHg) g`; inside the trust radius Δ take `δ_gn`, else the point where the
//!   path `δ_sd → δ_gn` leaves the ball (or `δ_sd` cut to Δ). Δ triples (to at least 3‖δ‖)
//!   when ρ > 0.75 and halves when ρ < 0.25; a rejected step is retried with the same
//!   factorisation and a smaller Δ.

use super::options::{Algorithm, Options};
use super::summary::StopReason;
use crate::linear::NormalEquations;

/// The state of one strategy.
#[derive(Clone, Copy, Debug)]
pub(super) enum StepStrategy {
    GaussNewton,
    LevenbergMarquardt { lambda: f64, nu: f64 },
    Dogleg { radius: f64 },
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl StepStrategy {
    pub(super) fn new(options: &Options) -> Self {
        match options.algorithm {
            Algorithm::GaussNewton => StepStrategy::GaussNewton,
            Algorithm::LevenbergMarquardt => StepStrategy::LevenbergMarquardt {
                lambda: options.initial_lambda,
                nu: 2.0,
            },
            Algorithm::Dogleg => StepStrategy::Dogleg {
                radius: options.initial_trust_radius,
            },
        }
    }

    /// λ, added as `λD` to the diagonal before factoring (0 but for LM).
    pub(super) fn damping(&self) -> f64 {
        match *self {
            StepStrategy::LevenbergMarquardt { lambda, .. } => lambda,
            _ => 0.0,
        }
    }

    /// LM's λ, for the iteration record.
    pub(super) fn lambda(&self) -> Option<f64> {
        match *self {
            StepStrategy::LevenbergMarquardt { lambda, .. } => Some(lambda),
            _ => None,
        }
    }

    /// The dogleg's trust radius, for the iteration record.
    pub(super) fn trust_radius(&self) -> Option<f64> {
        match *self {
            StepStrategy::Dogleg { radius } => Some(radius),
            _ => None,
        }
    }

    /// Whether the gain ratio is part of the strategy (LM, dogleg).
    pub(super) fn adaptive(&self) -> bool {
        !matches!(self, StepStrategy::GaussNewton)
    }

    /// Whether a retry at the same linearisation needs a new factorisation (LM's λ changed);
    /// the dogleg reuses its Gauss-Newton step.
    pub(super) fn refactors_on_retry(&self) -> bool {
        matches!(self, StepStrategy::LevenbergMarquardt { .. })
    }

    /// After a factorisation that failed (not positive definite): LM raises λ and goes on
    /// (true); the others stop.
    pub(super) fn recover_from_indefinite(&mut self, options: &Options) -> bool {
        match self {
            StepStrategy::LevenbergMarquardt { lambda, nu } => {
                raise_damping(lambda, nu, options.retry_lambda);
                true
            }
            _ => false,
        }
    }

    /// The step from `newton`, the solution of the factored system, into `step`.
    pub(super) fn shape(&self, newton: &[f64], normal: &NormalEquations, step: &mut [f64]) {
        let StepStrategy::Dogleg { radius } = *self else {
            step.copy_from_slice(newton);
            return;
        };
        let g = normal.gradient();
        let gn_norm = dot(newton, newton).sqrt();
        if gn_norm <= radius {
            step.copy_from_slice(newton);
            return;
        }
        let (gg, ghg) = (dot(g, g), normal.quadratic_form(g));
        // Along −g the model is convex when gᵀHg > 0; otherwise go to the boundary.
        let alpha = if ghg > 0.0 { gg / ghg } else { f64::INFINITY };
        let sd_norm = alpha * gg.sqrt();
        if sd_norm >= radius {
            let scale = radius / gg.sqrt();
            for (s, gi) in step.iter_mut().zip(g) {
                *s = -scale * gi;
            }
            return;
        }
        // δ = δ_sd + β (δ_gn − δ_sd) with ‖δ‖ = Δ: a quadratic in β with one root in [0, 1].
        // With δ_sd = −α g, d = δ_gn + α g; the sums run without a temporary (this is inside
        // the solver's iteration loop).
        let (mut a, mut b) = (0.0, 0.0);
        for (n, gi) in newton.iter().zip(g) {
            let d = n + alpha * gi;
            a += d * d;
            b += -2.0 * alpha * gi * d;
        }
        let c = alpha * alpha * gg - radius * radius;
        let beta = (-b + (b * b - 4.0 * a * c).max(0.0).sqrt()) / (2.0 * a);
        for ((s, n), gi) in step.iter_mut().zip(newton).zip(g) {
            *s = -alpha * gi + beta * (n + alpha * gi);
        }
    }

    /// The model's predicted decrease of χ² for `step` (`scaling` is LM's `D`).
    pub(super) fn predicted_decrease(
        &self,
        step: &[f64],
        normal: &NormalEquations,
        scaling: &[f64],
    ) -> f64 {
        let g = normal.gradient();
        match *self {
            StepStrategy::Dogleg { .. } => -2.0 * dot(g, step) - normal.quadratic_form(step),
            _ => {
                let lambda = self.damping();
                step.iter()
                    .zip(g)
                    .zip(scaling)
                    .map(|((s, g), sc)| s * (lambda * sc * s - g))
                    .sum()
            }
        }
    }

    /// Whether a step from cost `old` to `new` is taken.
    pub(super) fn accepts(&self, old: f64, new: f64) -> bool {
        match self {
            StepStrategy::GaussNewton => new.is_finite(),
            _ => new < old,
        }
    }

    /// Adapts λ or Δ to a step's outcome.
    pub(super) fn update(&mut self, accepted: bool, gain: f64, step_norm: f64, options: &Options) {
        match self {
            StepStrategy::GaussNewton => {}
            StepStrategy::LevenbergMarquardt { lambda, nu } => {
                if accepted {
                    *lambda *= (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
                    *nu = 2.0;
                } else {
                    raise_damping(lambda, nu, options.retry_lambda);
                }
            }
            StepStrategy::Dogleg { radius } => {
                if accepted && gain > 0.75 {
                    *radius = radius.max(3.0 * step_norm);
                } else if !accepted || gain < 0.25 {
                    *radius = 0.5 * radius.min(step_norm.max(f64::MIN_POSITIVE));
                }
            }
        }
    }

    /// A stop the strategy itself calls: λ past its limit, Δ below its floor.
    pub(super) fn exhausted(&self, options: &Options) -> Option<StopReason> {
        match *self {
            StepStrategy::LevenbergMarquardt { lambda, .. } if lambda > options.max_lambda => {
                Some(StopReason::DampingLimit)
            }
            StepStrategy::Dogleg { radius } if radius < options.step_tolerance => {
                Some(StopReason::StepTolerance)
            }
            _ => None,
        }
    }
}

/// LM after a failed step: `λ ← max(λ ν, λ_retry)`, `ν ← 2ν`.
fn raise_damping(lambda: &mut f64, nu: &mut f64, retry_lambda: f64) {
    *lambda = (*lambda * *nu).max(retry_lambda);
    *nu *= 2.0;
}
