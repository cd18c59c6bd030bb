//! Solver options, with defaults that suit pose graphs.

use serde::{Deserialize, Serialize};

use super::gauge::Gauge;
use crate::linear::Elimination;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Undamped steps `H δ = −g`; fast from a good guess, may diverge from a poor one.
    #[value(name = "gn")]
    GaussNewton,
    /// Steps `(H + λ D) δ = −g` with `D = diag(H)` and a gain-ratio rule for λ.
    #[default]
    #[value(name = "lm")]
    LevenbergMarquardt,
}

/// What to do with a factor whose residual or Jacobian is not finite at the current values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum NonFinitePolicy {
    /// Stop with an error naming the factor.
    #[default]
    Error,
    /// Leave the factor out of the rest of the solve and name it in the summary.
    Drop,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct Options {
    pub algorithm: Algorithm,
    /// Linear solves (accepted or not) at most.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers chi2 by less than this fraction of it.
    pub function_tolerance: f64,
    /// Stop when `max |g|` falls below this.
    pub gradient_tolerance: f64,
    /// Stop when `‖δ‖` falls below this.
    pub step_tolerance: f64,
    /// LM: the starting λ (relative to `diag(H)`); small, so good guesses take Gauss-Newton steps.
    pub initial_lambda: f64,
    /// LM: a rejected step is retried with at least this λ. Accepted steps may shrink λ far
    /// below it (pose graphs have eigenvalues many orders below their diagonal, so only a
    /// tiny λ gives Gauss-Newton's step), but after a failure climbing back by doubling from
    /// there would waste iterations.
    pub retry_lambda: f64,
    /// LM: give up when λ exceeds this.
    pub max_lambda: f64,
    /// Wall-clock limit in seconds for the iterations (none if `None`).
    pub time_limit_s: Option<f64>,
    /// Whether landmarks are eliminated (Schur complement) before each factorisation.
    pub elimination: Elimination,
    pub non_finite: NonFinitePolicy,
    /// How the gauge freedom is removed (see [`Gauge`]).
    pub gauge: Gauge,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::LevenbergMarquardt,
            max_iterations: 100,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-9,
            step_tolerance: 1e-10,
            initial_lambda: 1e-10,
            retry_lambda: 1e-8,
            max_lambda: 1e16,
            time_limit_s: None,
            elimination: Elimination::Auto,
            non_finite: NonFinitePolicy::Error,
            gauge: Gauge::Auto,
        }
    }
}
