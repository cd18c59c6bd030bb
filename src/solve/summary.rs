//! What a solve did: a one-screen report in the spirit of Ceres' summary, as serde data.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::gauge::PinnedDirections;
use super::options::Algorithm;
use crate::graph::Key;
use crate::linear::{Ordering, OrderingCandidate, SchurReport};

/// Seconds spent in each stage.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct Timings {
    /// Evaluating residuals and Jacobians.
    pub linearize: f64,
    /// Scattering `JᵀΩJ` and `JᵀΩr` into the normal equations.
    pub assemble: f64,
    /// Numeric Cholesky factorisations.
    pub factor: f64,
    /// Triangular solves.
    pub solve: f64,
    /// Retraction `x ⊞ δ` and the cost at the new point.
    pub retract: f64,
}

impl Timings {
    /// Adds `other`'s times to these.
    pub fn add(&mut self, other: &Timings) {
        self.linearize += other.linearize;
        self.assemble += other.assemble;
        self.factor += other.factor;
        self.solve += other.solve;
        self.retract += other.retract;
    }

    /// The sum of the phases.
    pub fn total(&self) -> f64 {
        self.linearize + self.assemble + self.factor + self.solve + self.retract
    }
}

/// One linear solve and the step it proposed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IterationRecord {
    /// 1-based.
    pub iteration: usize,
    /// The objective after this iteration (the new point if accepted, the old one if not):
    /// chi2, or the robust cost when factors have kernels.
    pub chi2: f64,
    /// LM damping used for the step (absent for Gauss-Newton and the dogleg).
    pub lambda: Option<f64>,
    /// Dogleg: the trust radius the step was taken within.
    #[serde(default)]
    pub trust_radius: Option<f64>,
    /// `‖δ‖` of the step tried.
    pub step_norm: f64,
    /// Whether the step was taken.
    pub accepted: bool,
    /// LM / dogleg gain ratio: actual over predicted decrease.
    pub gain_ratio: Option<f64>,
    /// Whether the step was solved through the Schur complement (g2o's `schur=` column).
    pub schur: bool,
    /// Time per phase.
    pub time: Timings,
    /// Time since the iterations began.
    pub cumulative_time_s: f64,
}

/// Why a solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// chi2 fell by less than `function_tolerance` (relative).
    FunctionTolerance,
    /// `max |g|` fell below `gradient_tolerance`.
    GradientTolerance,
    /// `‖δ‖` fell below `step_tolerance` (or the dogleg's radius did).
    StepTolerance,
    /// chi2 is zero.
    ZeroCost,
    /// `max_iterations` linear solves were done.
    MaxIterations,
    /// `time_limit_s` passed.
    TimeLimit,
    /// LM: λ grew beyond `max_lambda` without finding a better point.
    DampingLimit,
    /// Gauss-Newton met a matrix that is not positive definite.
    IndefiniteSystem,
    /// Gauss-Newton reached a point where a residual is not finite.
    NonFiniteCost,
    /// The iteration callback returned `ControlFlow::Break`.
    UserRequested,
}

impl StopReason {
    /// Whether the stop is a convergence criterion (not a limit or a failure).
    pub fn converged(self) -> bool {
        matches!(
            self,
            StopReason::FunctionTolerance
                | StopReason::GradientTolerance
                | StopReason::StepTolerance
                | StopReason::ZeroCost
        )
    }
}

/// A factor left out of the solve because its residual or Jacobian was not finite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DroppedFactor {
    /// Its index in the graph (block order), its type and its keys.
    pub factor: usize,
    /// Its type name.
    pub kind: String,
    /// Its keys.
    pub keys: Vec<Key>,
    /// The iteration at which it was dropped (0: at the initial values).
    pub iteration: usize,
}

/// Which ordering the factorisation used, and the factor sizes of those analysed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrderingReport {
    /// The ordering kept.
    pub used: Ordering,
    /// Every ordering analysed.
    pub candidates: Vec<OrderingCandidate>,
}

/// The one-screen report of a solve (Ceres-style; `Display` prints it, serde writes it).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    /// The step strategy used.
    pub algorithm: Algorithm,
    /// Number of variables.
    pub variables: usize,
    /// Number of factors.
    pub factors: usize,
    /// Scalar unknowns in the linear system.
    pub unknowns: usize,
    /// Nonzeros stored in the lower triangle of `H`, and in the Cholesky factor.
    pub hessian_nonzeros: usize,
    /// Nonzeros of the Cholesky factor (of the reduced system with elimination).
    pub factor_nonzeros: usize,
    /// The fill-reducing ordering of the full factorisation (`None` under elimination).
    pub ordering: Option<OrderingReport>,
    /// Landmark elimination, when the solver used it (`L` is then the reduced system's factor).
    pub schur: Option<SchurReport>,
    /// Whether the factor (of the reduced system with elimination) was computed by blocks
    /// (the left-looking block Cholesky of small sparse factors) rather than by faer.
    pub blockwise_factor: bool,
    /// Variables held fixed: the ones asked for, plus one per component otherwise free (gauge).
    pub fixed: Vec<Key>,
    /// The variables the gauge added to `fixed`.
    pub gauge_fixed: Vec<Key>,
    /// Tangent coordinates held by the gauge where priors anchor only some directions.
    pub pinned: Vec<PinnedDirections>,
    /// Number of connected components.
    pub components: usize,
    /// `Σ rᵀ Ω r` (without robust kernels) at the start and at the end.
    pub initial_chi2: f64,
    /// The chi2 at the end.
    pub final_chi2: f64,
    /// The objective minimised: `Σ ρ(rᵀ Ω r)` with robust kernels, else equal to the chi2.
    pub initial_cost: f64,
    /// The objective at the end.
    pub final_cost: f64,
    /// Gauss-Newton: the variable whose pivot made the system indefinite (unconstrained or
    /// under-constrained directions show up there).
    pub indefinite_at: Option<Key>,
    /// Factors dropped under [`NonFinitePolicy::Drop`](super::NonFinitePolicy::Drop); the
    /// costs above leave them out.
    pub dropped: Vec<DroppedFactor>,
    /// Linear solves done (accepted or not).
    pub iterations: usize,
    /// Steps taken.
    pub accepted_iterations: usize,
    /// Whether `stop_reason` is a convergence criterion.
    pub converged: bool,
    /// Why the solve stopped.
    pub stop_reason: StopReason,
    /// One record per iteration.
    pub records: Vec<IterationRecord>,
    /// Pattern, ordering and symbolic factorisation (once per problem).
    pub symbolic_s: f64,
    /// Time per phase, summed over the iterations.
    pub time: Timings,
    /// Wall-clock of the whole solve, symbolic analysis included.
    pub total_s: f64,
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = &self.time;
        writeln!(f, "algorithm          {:?}", self.algorithm)?;
        writeln!(
            f,
            "variables          {} ({} unknowns, {} fixed, {} component(s))",
            self.variables,
            self.unknowns,
            self.fixed.len(),
            self.components
        )?;
        writeln!(f, "factors            {}", self.factors)?;
        for p in &self.pinned {
            writeln!(
                f,
                "gauge              {} of {} directions free under the priors: pinned coordinate(s) {:?} of variable {}",
                p.directions.len(),
                p.motion_dim,
                p.directions,
                p.key
            )?;
        }
        writeln!(
            f,
            "nonzeros           H {} / L {}",
            self.hessian_nonzeros, self.factor_nonzeros
        )?;
        let by = if self.blockwise_factor {
            "by blocks"
        } else {
            "faer"
        };
        match self.schur {
            Some(s) => writeln!(
                f,
                "linear solver      Schur complement: {} landmarks ({} unknowns) eliminated, sparse Cholesky ({by}) of the {} left",
                s.eliminated_variables, s.eliminated_unknowns, s.reduced_unknowns
            )?,
            None => writeln!(
                f,
                "linear solver      sparse Cholesky ({by}) of the full system"
            )?,
        }
        if let Some(o) = &self.ordering {
            let name = |o: Ordering| match o {
                Ordering::Auto => "auto",
                Ordering::Amd => "AMD",
                Ordering::NestedDissection => "nested dissection",
            };
            write!(f, "ordering           {}", name(o.used))?;
            let sizes: Vec<String> = o
                .candidates
                .iter()
                .map(|c| {
                    format!(
                        "{} L {}, {:.2e} flops",
                        name(c.ordering),
                        c.factor_entries,
                        c.flops
                    )
                })
                .collect();
            let of = if o.candidates.len() > 1 { "of " } else { "" };
            write!(f, " ({of}{})", sizes.join("; "))?;
            writeln!(f)?;
        }
        writeln!(f, "initial chi2       {:.10e}", self.initial_chi2)?;
        writeln!(f, "final chi2         {:.10e}", self.final_chi2)?;
        if self.final_cost != self.final_chi2 {
            writeln!(
                f,
                "robust cost        {:.10e} -> {:.10e}",
                self.initial_cost, self.final_cost
            )?;
        }
        for d in &self.dropped {
            let keys: Vec<String> = d.keys.iter().map(Key::to_string).collect();
            writeln!(
                f,
                "dropped            factor {} ({}, keys {}) at iteration {}: not finite",
                d.factor,
                d.kind,
                keys.join(", "),
                d.iteration
            )?;
        }
        writeln!(
            f,
            "iterations         {} ({} accepted)",
            self.iterations, self.accepted_iterations
        )?;
        writeln!(
            f,
            "stop reason        {:?} (converged: {})",
            self.stop_reason, self.converged
        )?;
        if let Some(key) = self.indefinite_at {
            writeln!(
                f,
                "indefinite at      variable {key}: is it constrained in every direction?"
            )?;
        }
        writeln!(
            f,
            "time [s]           total {:.4} = symbolic {:.4} + linearize {:.4} + assemble {:.4} + factor {:.4} + solve {:.4} + retract {:.4}",
            self.total_s, self.symbolic_s, t.linearize, t.assemble, t.factor, t.solve, t.retract
        )
    }
}
