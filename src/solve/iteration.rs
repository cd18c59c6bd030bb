//! The iteration loop shared by Gauss-Newton, Levenberg-Marquardt and the dogleg, as a small
//! state machine: relinearise (when the point moved), factor the damped system, try the step,
//! decide whether to stop.
//!
//! Cost: `χ² = Σ rᵀ Ω r`, or `Σ ρ(rᵀ Ω r)` for factors with a robust kernel (IRLS weights).
//! Step: `(H + λ D) δ = −g` with `H = Σ JᵀΩJ`, `g = Σ JᵀΩr`, `D = diag(H)` clamped to
//! [1e-6, 1e32] (λ = 0 for Gauss-Newton). The quadratic model predicts the decrease
//! `χ²(x) − χ²(x ⊞ δ) ≈ δᵀ(λ D δ − g)`; LM accepts a step only if χ² falls, and moves λ by
//! Nielsen's rule on the gain ratio ρ = actual / predicted.

use std::ops::ControlFlow;
use std::time::Instant;

use super::error::SolveError;
use super::gauge::GaugeChoice;
use super::options::{NonFinitePolicy, Options};
use super::step::StepStrategy;
use super::summary::{
    DroppedFactor, IterationRecord, OrderingReport, StopReason, Summary, Timings,
};
use super::workspace::Workspace;
use crate::graph::{FactorGraph, Key, Values, Variable};
use crate::linear::{LinearError, LinearSolver, NormalEquations};

/// What the analysis decided, for the summary.
pub(super) struct Analysis {
    pub gauge: GaugeChoice,
    pub symbolic_s: f64,
}

/// The callback that sees every iteration and may stop the solve.
type OnIteration<'c> = &'c mut dyn FnMut(&IterationRecord) -> ControlFlow<()>;

/// The iterations of the step strategy (see [`super::step`]) on an analysed workspace, from
/// `values` (updated in place).
pub(super) fn iterate(
    graph: &FactorGraph,
    values: &mut Values,
    options: &Options,
    on_iteration: OnIteration,
    ws: &mut Workspace,
    chol: &mut LinearSolver,
    analysis: Analysis,
) -> Result<Summary, SolveError> {
    let mut state = State::start(graph, values, options, ws)?;
    let mut stop = StopReason::MaxIterations;
    for iteration in 1..=options.max_iterations {
        if let Some(reason) = state.next(iteration, ws, chol, values.keys(), on_iteration)? {
            stop = reason;
            break;
        }
    }
    values.variables_mut().copy_from_slice(&state.current);
    Ok(state.summary(values, ws, chol, analysis, stop))
}

/// The solve between iterations.
struct State<'a> {
    graph: &'a FactorGraph,
    options: &'a Options,
    strategy: StepStrategy,
    drop: bool,
    start: Instant,
    /// The current point and the trial point.
    current: Vec<Variable>,
    candidate: Vec<Variable>,
    /// The solution of the factored system and the step taken from it.
    newton: Vec<f64>,
    step: Vec<f64>,
    /// diag(H) at the last linearisation, the LM scaling D = clamp(diag(H)), and H + λD's
    /// diagonal.
    diag0: Vec<f64>,
    scaling: Vec<f64>,
    damped: Vec<f64>,
    /// The minimised cost (robust) and the plain chi2 at `current`, and at the start.
    chi2: f64,
    plain_chi2: f64,
    initial: (f64, f64),
    /// H and g need a new linearisation.
    stale: bool,
    /// `newton` solves the current system.
    factored: bool,
    accepted_iterations: usize,
    indefinite_at: Option<Key>,
    dropped: Vec<DroppedFactor>,
    records: Vec<IterationRecord>,
    total: Timings,
}

/// How the damped factorisation went, when it did not give a step.
enum Unfactored {
    /// Indefinite, and the strategy raised its damping: try again next iteration.
    Retry,
    /// The solve ends.
    Stop(StopReason),
}

impl<'a> State<'a> {
    /// The state at `values`, its cost evaluated (non-finite terms dropped under
    /// [`NonFinitePolicy::Drop`], an error otherwise).
    fn start(
        graph: &'a FactorGraph,
        values: &Values,
        options: &'a Options,
        ws: &mut Workspace,
    ) -> Result<Self, SolveError> {
        let start = Instant::now();
        let current: Vec<Variable> = values.variables().to_vec();
        let n = ws.normal.dim();
        let drop = options.non_finite == NonFinitePolicy::Drop;
        let mut dropped = Vec::new();
        ws.evaluate_residuals(graph, &current)?;
        let (chi2, plain_chi2) = ws.finite_cost(graph, drop, 0, &mut dropped)?;
        Ok(Self {
            graph,
            options,
            strategy: StepStrategy::new(options),
            drop,
            start,
            candidate: current.clone(),
            current,
            newton: vec![0.0; n],
            step: vec![0.0; n],
            diag0: vec![0.0; n],
            scaling: vec![0.0; n],
            damped: vec![0.0; n],
            chi2,
            plain_chi2,
            initial: (chi2, plain_chi2),
            stale: true,
            factored: false,
            accepted_iterations: 0,
            indefinite_at: None,
            dropped,
            records: Vec::new(),
            total: Timings::default(),
        })
    }

    /// One iteration; `Some` when the solve stops.
    fn next(
        &mut self,
        iteration: usize,
        ws: &mut Workspace,
        chol: &mut LinearSolver,
        keys: &[Key],
        on_iteration: OnIteration,
    ) -> Result<Option<StopReason>, SolveError> {
        if let Some(limit) = self.options.time_limit_s
            && self.start.elapsed().as_secs_f64() > limit
        {
            return Ok(Some(StopReason::TimeLimit));
        }
        if self.chi2 == 0.0 {
            return Ok(Some(StopReason::ZeroCost));
        }
        let mut time = Timings::default();
        if self.stale && self.relinearise(ws, iteration, &mut time)? {
            return Ok(Some(StopReason::GradientTolerance));
        }
        let mut record = IterationRecord {
            iteration,
            chi2: self.chi2,
            lambda: self.strategy.lambda(),
            trust_radius: self.strategy.trust_radius(),
            step_norm: 0.0,
            accepted: false,
            gain_ratio: None,
            schur: matches!(chol, LinearSolver::Schur(_)),
            time,
            cumulative_time_s: 0.0,
        };
        if !self.factored || self.strategy.refactors_on_retry() {
            match self.factor_damped(ws, chol, &mut record, keys)? {
                None => {}
                Some(Unfactored::Stop(reason)) => return Ok(Some(reason)),
                Some(Unfactored::Retry) => {
                    if self.finish(record, on_iteration).is_break() {
                        return Ok(Some(StopReason::UserRequested));
                    }
                    return Ok(self.strategy.exhausted(self.options));
                }
            }
        }
        Ok(self.try_step(ws, record, on_iteration))
    }

    /// Linearises at the current point and assembles `H` and `g` (factors with a non-finite
    /// Jacobian dropped under the drop policy, the cost then re-evaluated); `true` when the
    /// gradient is below the tolerance.
    fn relinearise(
        &mut self,
        ws: &mut Workspace,
        iteration: usize,
        time: &mut Timings,
    ) -> Result<bool, SolveError> {
        let t0 = Instant::now();
        ws.linearize(self.graph, &self.current)?;
        let t1 = Instant::now();
        let newly_dropped = ws.assemble(self.graph, self.drop)?;
        if !newly_dropped.is_empty() {
            // The objective lost terms: its value at the current point changes.
            for &k in &newly_dropped {
                self.dropped
                    .push(ws.dropped_factor(self.graph, k, iteration));
            }
            (self.chi2, self.plain_chi2) =
                ws.finite_cost(self.graph, self.drop, iteration, &mut self.dropped)?;
        }
        time.linearize = (t1 - t0).as_secs_f64();
        time.assemble = t1.elapsed().as_secs_f64();
        ws.normal.diagonal(&mut self.diag0);
        for (d, &h) in self.scaling.iter_mut().zip(&self.diag0) {
            *d = h.clamp(1e-6, 1e32);
        }
        self.stale = false;
        self.factored = false;
        let largest_gradient = ws
            .normal
            .gradient()
            .iter()
            .fold(0.0f64, |m, g| m.max(g.abs()));
        Ok(largest_gradient < self.options.gradient_tolerance)
    }

    /// Factors `H + λ D` (damping on the diagonal only: the pattern, and so the symbolic
    /// analysis, stays) and solves for the Newton step; `None` when it did.
    fn factor_damped(
        &mut self,
        ws: &mut Workspace,
        chol: &mut LinearSolver,
        record: &mut IterationRecord,
        keys: &[Key],
    ) -> Result<Option<Unfactored>, SolveError> {
        let t0 = Instant::now();
        let lambda = self.strategy.damping();
        for ((d, &h), &sc) in self.damped.iter_mut().zip(&self.diag0).zip(&self.scaling) {
            *d = h + lambda * sc;
        }
        ws.normal.set_diagonal(&self.damped);
        let result = chol.factorize(&ws.normal);
        record.time.factor = t0.elapsed().as_secs_f64();
        if let Err(e) = result {
            if let LinearError::FactorTooLarge { .. } = e {
                // Not a numerical failure: no damping can help, and nothing was allocated.
                return Err(e.into());
            }
            if self.strategy.recover_from_indefinite(self.options) {
                return Ok(Some(Unfactored::Retry));
            }
            if let LinearError::NotPositiveDefinite { column } = e {
                self.indefinite_at = ws.normal.variable_of(column).map(|v| keys[v]);
            }
            return Ok(Some(Unfactored::Stop(StopReason::IndefiniteSystem)));
        }
        let t0 = Instant::now();
        for (s, g) in self.newton.iter_mut().zip(ws.normal.gradient()) {
            *s = -g;
        }
        chol.solve_in_place(&ws.normal, &mut self.newton);
        self.factored = true;
        record.time.solve = t0.elapsed().as_secs_f64();
        Ok(None)
    }

    /// Shapes the step, evaluates the trial point, accepts or rejects it, reports the
    /// iteration and decides whether to stop.
    fn try_step(
        &mut self,
        ws: &mut Workspace,
        mut record: IterationRecord,
        on_iteration: OnIteration,
    ) -> Option<StopReason> {
        let options = self.options;
        self.strategy
            .shape(&self.newton, &ws.normal, &mut self.step);
        let t0 = Instant::now();
        retract(&ws.normal, &self.current, &self.step, &mut self.candidate);
        // A factor that cannot be evaluated at the trial point makes its cost infinite: LM and
        // the dogleg reject the step, Gauss-Newton stops with NonFiniteCost.
        let evaluated = ws.evaluate_residuals(self.graph, &self.candidate).is_ok();
        let (new_chi2, new_plain_chi2) = match evaluated {
            true => ws
                .cost(self.graph)
                .unwrap_or((f64::INFINITY, f64::INFINITY)),
            false => (f64::INFINITY, f64::INFINITY),
        };
        record.time.retract = t0.elapsed().as_secs_f64();
        let step_norm = self.step.iter().map(|s| s * s).sum::<f64>().sqrt();
        let predicted = self
            .strategy
            .predicted_decrease(&self.step, &ws.normal, &self.scaling);
        let gain = (self.chi2 - new_chi2) / predicted;
        record.step_norm = step_norm;
        record.gain_ratio = self.strategy.adaptive().then_some(gain);
        let accept = self.strategy.accepts(self.chi2, new_chi2);
        if !new_chi2.is_finite() && !self.strategy.adaptive() {
            // The solve ends here whatever the callback says.
            let _ = self.finish(record, on_iteration);
            return Some(StopReason::NonFiniteCost);
        }
        let old_chi2 = self.chi2;
        if accept {
            std::mem::swap(&mut self.current, &mut self.candidate);
            (self.chi2, self.plain_chi2) = (new_chi2, new_plain_chi2);
            self.stale = true;
            self.accepted_iterations += 1;
        }
        self.strategy.update(accept, gain, step_norm, options);
        record.accepted = accept;
        record.chi2 = self.chi2;
        if self.finish(record, on_iteration).is_break() {
            return Some(StopReason::UserRequested);
        }
        let decrease = old_chi2 - new_chi2;
        if step_norm < options.step_tolerance {
            return Some(StopReason::StepTolerance);
        }
        if (accept && decrease >= 0.0 && decrease <= options.function_tolerance * old_chi2)
            || predicted <= options.function_tolerance * old_chi2 * 1e-3
        {
            return Some(StopReason::FunctionTolerance);
        }
        self.strategy.exhausted(options)
    }

    /// Closes an iteration: adds its time to the total, stamps it, reports it and keeps it;
    /// returns what the callback said.
    fn finish(
        &mut self,
        mut record: IterationRecord,
        on_iteration: OnIteration,
    ) -> ControlFlow<()> {
        self.total.add(&record.time);
        record.cumulative_time_s = self.start.elapsed().as_secs_f64();
        let flow = on_iteration(&record);
        self.records.push(record);
        flow
    }

    /// The summary of the solve that stopped for `stop`.
    fn summary(
        self,
        values: &Values,
        ws: &Workspace,
        chol: &LinearSolver,
        analysis: Analysis,
        stop: StopReason,
    ) -> Summary {
        let Analysis { gauge, symbolic_s } = analysis;
        Summary {
            algorithm: self.options.algorithm,
            variables: values.len(),
            factors: self.graph.len(),
            unknowns: ws.normal.dim(),
            hessian_nonzeros: ws.normal.hessian_nonzeros(),
            factor_nonzeros: chol.factor_len(),
            ordering: chol.ordering().map(|(used, candidates)| OrderingReport {
                used,
                candidates: candidates.to_vec(),
            }),
            schur: chol.schur_report(),
            blockwise_factor: chol.is_blockwise(),
            fixed: gauge.fixed,
            gauge_fixed: gauge.added,
            pinned: gauge.pinned,
            components: gauge.components,
            initial_chi2: self.initial.1,
            final_chi2: self.plain_chi2,
            initial_cost: self.initial.0,
            final_cost: self.chi2,
            indefinite_at: self.indefinite_at,
            dropped: self.dropped,
            iterations: self.records.len(),
            accepted_iterations: self.accepted_iterations,
            converged: stop.converged(),
            stop_reason: stop,
            records: self.records,
            symbolic_s,
            time: self.total,
            total_s: symbolic_s + self.start.elapsed().as_secs_f64(),
        }
    }
}

/// `x ⊞ δ` for every free variable.
fn retract(normal: &NormalEquations, current: &[Variable], step: &[f64], out: &mut [Variable]) {
    for (v, (x, o)) in current.iter().zip(out.iter_mut()).enumerate() {
        *o = match normal.offset(v) {
            Some(off) => x.retract(&step[off..off + x.dim()]),
            None => *x,
        };
    }
}
