//! Solver options, with defaults that suit pose graphs.

use crate::linear::available_cores;
use serde::{Deserialize, Serialize};

use super::gauge::Gauge;
use crate::linear::{Elimination, Factorisation, Ordering};

/// The step strategy (see the `step` module's formulas).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Undamped steps `H δ = −g`; fast from a good guess, may diverge from a poor one.
    #[cfg_attr(feature = "cli", value(name = "gn"))]
    GaussNewton,
    /// Steps `(H + λ D) δ = −g` with `D = diag(H)` and a gain-ratio rule for λ.
    #[default]
    #[cfg_attr(feature = "cli", value(name = "lm"))]
    LevenbergMarquardt,
    /// Powell's dogleg: the Gauss-Newton step inside a trust region, blended with the
    /// steepest-descent (Cauchy) step where it reaches outside.
    #[cfg_attr(feature = "cli", value(name = "dogleg"))]
    Dogleg,
}

/// What to do with a factor whose residual or Jacobian is not finite at the current values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum NonFinitePolicy {
    /// Stop with an error naming the factor.
    #[default]
    Error,
    /// Leave the factor out of the rest of the solve and name it in the summary.
    Drop,
}

/// What a solve does, with defaults that suit pose graphs ([`Options::validate`] checks them).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct Options {
    /// The step strategy.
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
    /// Dogleg: the first trust radius Δ (tangent units). Ceres' default 1e4: the first step is
    /// Gauss-Newton's unless it fails, which suits good guesses and did best from poor ones
    /// (MIT, M3500b) against GTSAM's 1.
    pub initial_trust_radius: f64,
    /// Wall-clock limit in seconds for the iterations (none if `None`).
    pub time_limit_s: Option<f64>,
    /// Whether landmarks are eliminated (Schur complement) before each factorisation.
    pub elimination: Elimination,
    /// The fill-reducing ordering of the sparse Cholesky.
    pub ordering: Ordering,
    /// The sparse Cholesky's numeric factorisation of the full system: by variable blocks for
    /// sparse factors and supernodal on faer's structure for dense ones (`Auto`), or one of
    /// them always.
    pub factorisation: Factorisation,
    /// Threads of the factors' evaluation (residuals and Jacobians, in contiguous ranges of at
    /// least 4096 factors per thread) and of the supernodal factorisation (two subtrees of its
    /// elimination tree side by side, then faer's parallel dense kernels above them); 1, the
    /// default, is sequential and the basis of every peer comparison (the CLI's default is
    /// every core). At most the machine's cores.
    pub threads: usize,
    /// Refuse a problem whose Cholesky factor's values need more bytes than this, after the
    /// symbolic analysis and before allocating them; `None`, the default, takes the machine's
    /// available memory (`MemAvailable`), where it can be read.
    pub memory_limit_bytes: Option<u64>,
    /// What to do with a factor that is not finite.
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
            initial_trust_radius: 1e4,
            time_limit_s: None,
            elimination: Elimination::Auto,
            ordering: Ordering::Auto,
            factorisation: Factorisation::Auto,
            threads: 1,
            memory_limit_bytes: None,
            non_finite: NonFinitePolicy::Error,
            gauge: Gauge::Auto,
        }
    }
}

/// An option out of its range, found by [`Options::validate`] before any work.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum OptionsError {
    /// `max_iterations` is zero.
    #[error("max_iterations must be at least 1")]
    NoIterations,
    /// A tolerance, damping or radius that must be a finite number ≥ 0 (or > 0) is not.
    #[error("{name} must be a finite number {bound}, found {value}")]
    OutOfRange {
        /// The option's field name.
        name: &'static str,
        /// What it must be (`≥ 0`, `> 0`).
        bound: &'static str,
        /// The value given.
        value: f64,
    },
    /// `threads` is zero or more than the machine's cores.
    #[error("threads must be between 1 and the machine's {cores} cores, found {threads}")]
    Threads {
        /// The value given.
        threads: usize,
        /// `std::thread::available_parallelism`.
        cores: usize,
    },
    /// `retry_lambda` above `max_lambda`: LM would give up at its first rejected step.
    #[error("retry_lambda ({retry}) must not exceed max_lambda ({max})")]
    RetryAboveMaximum {
        /// `retry_lambda`.
        retry: f64,
        /// `max_lambda`.
        max: f64,
    },
}

impl Options {
    /// Checks every option's range; the solver calls it before any work.
    ///
    /// ```
    /// use tether::solve::{Options, OptionsError};
    /// assert!(Options::default().validate().is_ok());
    /// let bad = Options { function_tolerance: -1.0, ..Options::default() };
    /// assert!(matches!(bad.validate(), Err(OptionsError::OutOfRange { name: "function_tolerance", .. })));
    /// ```
    pub fn validate(&self) -> Result<(), OptionsError> {
        if self.max_iterations == 0 {
            return Err(OptionsError::NoIterations);
        }
        let non_negative = [
            ("function_tolerance", self.function_tolerance),
            ("gradient_tolerance", self.gradient_tolerance),
            ("step_tolerance", self.step_tolerance),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(OptionsError::OutOfRange {
                    name,
                    bound: "≥ 0",
                    value,
                });
            }
        }
        let positive = [
            ("initial_lambda", self.initial_lambda),
            ("retry_lambda", self.retry_lambda),
            ("max_lambda", self.max_lambda),
            ("initial_trust_radius", self.initial_trust_radius),
            ("time_limit_s", self.time_limit_s.unwrap_or(1.0)),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(OptionsError::OutOfRange {
                    name,
                    bound: "> 0",
                    value,
                });
            }
        }
        let cores = available_cores();
        if self.threads == 0 || self.threads > cores {
            return Err(OptionsError::Threads {
                threads: self.threads,
                cores,
            });
        }
        if self.retry_lambda > self.max_lambda {
            return Err(OptionsError::RetryAboveMaximum {
                retry: self.retry_lambda,
                max: self.max_lambda,
            });
        }
        Ok(())
    }
}
