//! The iteration loop shared by Gauss-Newton and Levenberg-Marquardt.
//!
//! Cost: `χ² = Σ rᵀ Ω r`, or `Σ ρ(rᵀ Ω r)` for factors with a robust kernel (IRLS weights). Step: `(H + λ D) δ = −g` with `H = Σ JᵀΩJ`, `g = Σ JᵀΩr`,
//! `D = diag(H)` clamped to [1e-6, 1e32] (λ = 0 for Gauss-Newton). The quadratic model
//! predicts the decrease `χ²(x) − χ²(x ⊞ δ) ≈ δᵀ(λ D δ − g)`; LM accepts a step only if χ²
//! falls, and moves λ by Nielsen's rule on the gain ratio ρ = actual / predicted.

use std::ops::{ControlFlow, Range};
use std::time::Instant;

use thiserror::Error;

use super::gauge::{GaugeChoice, choose_gauge};
use super::linearization::WeightedLinearization;
use super::options::NonFinitePolicy;
use super::options::Options;
use super::step::StepStrategy;
use super::summary::{
    DroppedFactor, IterationRecord, OrderingReport, StopReason, Summary, Timings,
};
use crate::graph::{FactorError, FactorGraph, Key, RobustKernel, Values, Variable, squared_error};
use crate::linear::{
    AssemblyPlan, Elimination, LinearError, LinearSolver, NormalEquations, choose_eliminated,
};

/// Why a solve (or a marginal) could not be computed.
#[derive(Debug, Error)]
pub enum SolveError {
    /// A factor names a variable that has no value.
    #[error("factor {factor} ({kind}) refers to variable {key}, which has no value")]
    MissingVariable {
        /// The factor's position in the solver's order.
        factor: usize,
        /// Its type name.
        kind: &'static str,
        /// The variable.
        key: Key,
    },
    /// A factor names the same variable twice.
    #[error("factor {factor} ({kind}) names variable {key} twice")]
    RepeatedVariable {
        /// The factor's position in the solver's order.
        factor: usize,
        /// Its type name.
        kind: &'static str,
        /// The variable.
        key: Key,
    },
    /// A factor could not be evaluated.
    #[error("factor {factor} ({kind}, keys {keys:?}): {source}")]
    Factor {
        /// The factor's position in the solver's order.
        factor: usize,
        /// Its type name.
        kind: &'static str,
        /// Its keys.
        keys: Vec<Key>,
        /// What went wrong.
        source: FactorError,
    },
    #[error(
        "the residual of factor {factor} ({kind}, keys {keys:?}) is not finite at the initial values"
    )]
    /// A residual is not finite at the initial values (error policy).
    NonFiniteInitialCost {
        /// The factor's position in the solver's order.
        factor: usize,
        /// Its type name.
        kind: &'static str,
        /// Its keys.
        keys: Vec<Key>,
    },
    /// Every variable is fixed.
    #[error("every variable is fixed: nothing to optimise")]
    NothingToOptimise,
    /// A marginal was asked of a fixed (or gauge) variable.
    #[error("variable {key} is held fixed (or is the gauge), so it has no marginal covariance")]
    FixedVariable {
        /// The variable.
        key: Key,
    },
    /// A typed marginal was asked of a variable of another kind.
    #[error("variable {key} is a {found:?}, not a {expected:?}")]
    WrongKind {
        /// The variable.
        key: Key,
        /// The kind asked for.
        expected: crate::graph::VariableKind,
        /// Its kind.
        found: crate::graph::VariableKind,
    },
    /// [`Solver::solve`] on a graph of another structure.
    #[error(
        "the graph's structure (factors, their variables or the variables) is not the one the solver was built for"
    )]
    StructureChanged,
    /// [`super::Options::validate`] refused the options.
    #[error("invalid options: {0}")]
    InvalidOptions(#[from] super::OptionsError),
    /// The linear algebra failed (e.g. `H` not positive definite for the marginals).
    #[error(transparent)]
    Linear(#[from] LinearError),
}

/// Per-factor layout of the linearisation buffers.
#[derive(Clone, Copy)]
struct Slot {
    residual: usize,
    dim: usize,
    jacobian: usize,
}

/// A factor's failure: its block, its index in the block and the error.
type BlockError = (usize, (usize, FactorError));

/// What [`Workspace::evaluate`] computes at each factor.
#[derive(Clone, Copy)]
enum Evaluation {
    Residuals,
    Linearization,
}

/// The fewest factors a thread of [`Workspace::evaluate`] is given, so that its work (4096
/// factors take some hundreds of microseconds to linearise: city10000's 20 687, 1.6 ms) stays
/// well above a thread's start-up.
const MIN_FACTORS_PER_THREAD: usize = 4096;

/// Everything allocated once per problem.
pub(super) struct Workspace {
    var_indices: Vec<usize>,
    /// Per block: start in `var_indices`, first factor index.
    block_starts: Vec<(usize, usize)>,
    slots: Vec<Slot>,
    /// Number of variables of each factor.
    arities: Vec<usize>,
    kinds: Vec<&'static str>,
    kernels: Vec<Option<RobustKernel>>,
    /// Scratch for `ρ′(s) Ω`.
    scaled_information: Vec<f64>,
    residuals: Vec<f64>,
    jacobians: Vec<f64>,
    /// Scratch of `NormalEquations::accumulate`, sized for the largest factor.
    assembly_scratch: Vec<f64>,
    /// Per factor (and one past the last), its first entry in `var_indices`.
    var_starts: Vec<usize>,
    /// A factor's variables, gathered for its evaluation on the calling thread.
    scratch: Vec<Variable>,
    /// Threads of the factors' evaluation ([`Workspace::evaluate`]).
    threads: usize,
    pub(super) normal: NormalEquations,
    plan: AssemblyPlan,
    /// Factors left out (non-finite under the drop policy).
    dropped: Vec<bool>,
}

impl Workspace {
    /// The workspace of `graph` at `values` under `gauge`, with the `eliminable` variables
    /// that [`choose_eliminated`] picks stored for the Schur complement (none for an
    /// empty slice).
    pub(super) fn new(
        graph: &FactorGraph,
        values: &Values,
        gauge: &GaugeChoice,
        eliminable: &[bool],
    ) -> Result<Self, SolveError> {
        let fixed = &gauge.fixed;
        let mut var_indices = Vec::new();
        let mut block_starts = Vec::new();
        let mut slots = Vec::with_capacity(graph.len());
        let mut arities = Vec::with_capacity(graph.len());
        let mut kinds = Vec::with_capacity(graph.len());
        let mut kernels = Vec::with_capacity(graph.len());
        let mut max_d = 0;
        let (mut r, mut j, mut max_scratch) = (0, 0, 0);
        let mut factor = 0;
        let mut factor_kernels = graph.robust_kernels();
        for block in graph.blocks() {
            block_starts.push((var_indices.len(), factor));
            let kind = block.type_name();
            for i in 0..block.len() {
                let f = block.factor(i);
                let first = var_indices.len();
                for &key in f.keys() {
                    let idx = values.index_of(key).ok_or(SolveError::MissingVariable {
                        factor,
                        kind: block.type_name(),
                        key,
                    })?;
                    if var_indices[first..].contains(&idx) {
                        return Err(SolveError::RepeatedVariable {
                            factor,
                            kind: block.type_name(),
                            key,
                        });
                    }
                    var_indices.push(idx);
                }
                let cols: usize = var_indices[first..]
                    .iter()
                    .map(|&v| values.variables()[v].dim())
                    .sum();
                let d = f.residual_dim();
                arities.push(f.keys().len());
                slots.push(Slot {
                    residual: r,
                    dim: d,
                    jacobian: j,
                });
                kinds.push(kind);
                kernels.push(factor_kernels.next().expect("one kernel per factor"));
                max_d = max_d.max(d);
                r += d;
                j += d * cols;
                max_scratch = max_scratch.max(NormalEquations::scratch_len(d, cols));
                factor += 1;
            }
        }
        let dims: Vec<usize> = values.variables().iter().map(Variable::dim).collect();
        let mut free = vec![true; values.len()];
        for k in fixed {
            if let Some(i) = values.index_of(*k) {
                free[i] = false;
            }
        }
        let mut var_starts = Vec::with_capacity(arities.len() + 1);
        var_starts.push(0);
        for a in &arities {
            var_starts.push(var_starts.last().expect("non-empty") + a);
        }
        let factor_vars = FactorVars {
            indices: &var_indices,
            starts: &var_starts,
        };
        let eliminated = match eliminable.is_empty() {
            true => Vec::new(),
            false => choose_eliminated(&dims, &free, eliminable, factor_vars.iter()),
        };
        let (mut normal, plan) =
            NormalEquations::with_eliminated(&dims, &free, &eliminated, factor_vars.iter());
        if normal.dim() == 0 {
            return Err(SolveError::NothingToOptimise);
        }
        let pinned: Vec<usize> = gauge
            .pinned
            .iter()
            .filter_map(|p| {
                let offset = normal.offset(values.index_of(p.key)?)?;
                Some(p.directions.iter().map(move |d| offset + d))
            })
            .flatten()
            .collect();
        normal.pin(&pinned);
        Ok(Self {
            var_indices,
            block_starts,
            slots,
            arities,
            kinds,
            kernels,
            scaled_information: vec![0.0; max_d * max_d],
            residuals: vec![0.0; r],
            jacobians: vec![0.0; j],
            assembly_scratch: vec![0.0; max_scratch],
            var_starts,
            scratch: Vec::with_capacity(8),
            threads: 1,
            normal,
            plan,
            dropped: vec![false; graph.len()],
        })
    }

    /// Whether `graph` and `values` have the structure this workspace was built for: the same
    /// variables (count and kinds) and factors naming the same variables in the same order.
    fn matches(&self, graph: &FactorGraph, values: &Values) -> bool {
        if graph.len() != self.slots.len()
            || values.len() != self.normal.dims().len()
            || values
                .variables()
                .iter()
                .zip(self.normal.dims())
                .any(|(v, &d)| v.dim() != d)
        {
            return false;
        }
        let mut indices = self.var_indices.iter();
        graph.factors().all(|f| {
            f.keys().iter().all(|&k| {
                values
                    .index_of(k)
                    .is_some_and(|i| indices.next() == Some(&i))
            })
        })
    }

    fn dropped_factor(&self, graph: &FactorGraph, k: usize, iteration: usize) -> DroppedFactor {
        DroppedFactor {
            factor: k,
            kind: self.kinds[k].to_string(),
            keys: self.keys_of(graph, k),
            iteration,
        }
    }

    fn keys_of(&self, graph: &FactorGraph, factor: usize) -> Vec<Key> {
        graph
            .factors()
            .nth(factor)
            .map(|f| f.keys().to_vec())
            .unwrap_or_default()
    }

    fn factor_error(
        &self,
        graph: &FactorGraph,
        block: usize,
        (i, source): (usize, FactorError),
    ) -> SolveError {
        let factor = self.block_starts[block].1 + i;
        SolveError::Factor {
            factor,
            kind: self.kinds[factor],
            keys: self.keys_of(graph, factor),
            source,
        }
    }

    /// Residuals at `vars` into the buffer.
    fn evaluate_residuals(
        &mut self,
        graph: &FactorGraph,
        vars: &[Variable],
    ) -> Result<(), SolveError> {
        self.evaluate(graph, vars, Evaluation::Residuals)
    }

    /// The factors' residuals (and Jacobians) at `vars` into the buffers, on up to
    /// `self.threads` threads: the factors, in graph order, are cut into contiguous ranges of
    /// equal count, at least [`MIN_FACTORS_PER_THREAD`] each, and every worker writes its
    /// range's part of the buffers, so the result does not depend on the thread count. A
    /// failure is reported at the first failing factor in graph order.
    fn evaluate(
        &mut self,
        graph: &FactorGraph,
        vars: &[Variable],
        what: Evaluation,
    ) -> Result<(), SolveError> {
        let n = self.slots.len();
        let workers = self.threads.min(n / MIN_FACTORS_PER_THREAD).max(1);
        let (slots, block_starts) = (&self.slots, &self.block_starts);
        let (var_indices, var_starts) = (&self.var_indices, &self.var_starts);
        let total = (self.residuals.len(), self.jacobians.len());
        // Where factor k's outputs start in the buffers (the ends for k = n).
        let offset = |k: usize| slots.get(k).map_or(total, |s| (s.residual, s.jacobian));
        // One worker: its range of factors, block by block, into its part of the buffers.
        let run = |range: Range<usize>,
                   residuals: &mut [f64],
                   jacobians: &mut [f64],
                   scratch: &mut Vec<Variable>|
         -> Result<(), BlockError> {
            let (r_base, j_base) = offset(range.start);
            for (b, block) in graph.blocks().enumerate() {
                let (_, first) = block_starts[b];
                let (lo, hi) = (range.start.max(first), range.end.min(first + block.len()));
                if lo >= hi {
                    continue;
                }
                let (r, j) = (slots[lo].residual - r_base, slots[lo].jacobian - j_base);
                let indices = &var_indices[var_starts[lo]..];
                let factors = lo - first..hi - first;
                match what {
                    Evaluation::Residuals => {
                        block.residual_all(factors, vars, indices, &mut residuals[r..], scratch)
                    }
                    Evaluation::Linearization => block.linearize_all(
                        factors,
                        vars,
                        indices,
                        &mut residuals[r..],
                        &mut jacobians[j..],
                        scratch,
                    ),
                }
                .map_err(|e| (b, e))?;
            }
            Ok(())
        };
        let result = if workers == 1 {
            // Every iteration comes here on one thread: no allocation.
            run(
                0..n,
                &mut self.residuals,
                &mut self.jacobians,
                &mut self.scratch,
            )
        } else {
            // Each worker's part of the buffers, cut at its first factor's offsets.
            let bound = |w: usize| w * n / workers;
            let (mut residuals, mut jacobians) = (&mut self.residuals[..], &mut self.jacobians[..]);
            let mut parts = Vec::with_capacity(workers);
            for w in 0..workers {
                let ((r0, j0), (r1, j1)) = (offset(bound(w)), offset(bound(w + 1)));
                let (r, rest_r) = std::mem::take(&mut residuals).split_at_mut(r1 - r0);
                let (j, rest_j) = std::mem::take(&mut jacobians).split_at_mut(j1 - j0);
                (residuals, jacobians) = (rest_r, rest_j);
                parts.push((bound(w)..bound(w + 1), r, j));
            }
            std::thread::scope(|scope| {
                let mut parts = parts.into_iter();
                let (range, r, j) = parts.next().expect("one part per worker");
                let handles: Vec<_> = parts
                    .map(|(range, r, j)| {
                        scope.spawn(move || run(range, r, j, &mut Vec::with_capacity(8)))
                    })
                    .collect();
                // Workers in order: the first failure in graph order is reported.
                std::iter::once(run(range, r, j, &mut Vec::with_capacity(8)))
                    .chain(
                        handles
                            .into_iter()
                            .map(|h| h.join().expect("factor evaluation does not panic")),
                    )
                    .collect::<Result<(), BlockError>>()
            })
        };
        result.map_err(|(b, e)| self.factor_error(graph, b, e))
    }

    /// `sₖ = rᵀ Ω r` of factor `k`'s buffered residual.
    fn squared_error(&self, k: usize, omega: &[f64]) -> f64 {
        let s = self.slots[k];
        squared_error(&self.residuals[s.residual..s.residual + s.dim], omega)
    }

    /// `(Σ ρ(sₖ), Σ sₖ)` of the buffered residuals (the two agree without robust kernels);
    /// `Err(factor)` names the first non-finite term.
    fn cost(&self, graph: &FactorGraph) -> Result<(f64, f64), usize> {
        let (mut cost, mut chi2) = (0.0, 0.0);
        for (k, f) in graph.factors().enumerate() {
            if self.dropped[k] {
                continue;
            }
            let term = self.squared_error(k, f.information());
            if !term.is_finite() {
                return Err(k);
            }
            chi2 += term;
            cost += self.kernels[k].map_or(term, |kernel| kernel.evaluate(term).0);
        }
        Ok((cost, chi2))
    }

    /// [`Workspace::cost`] of the buffered residuals at the current point; a non-finite term
    /// is an error, or with `drop` its factor is left out (and recorded) and the sum retried.
    fn finite_cost(
        &mut self,
        graph: &FactorGraph,
        drop: bool,
        iteration: usize,
        dropped: &mut Vec<DroppedFactor>,
    ) -> Result<(f64, f64), SolveError> {
        loop {
            match self.cost(graph) {
                Ok(costs) => return Ok(costs),
                Err(k) if drop => {
                    self.dropped[k] = true;
                    dropped.push(self.dropped_factor(graph, k, iteration));
                }
                Err(k) => {
                    return Err(SolveError::NonFiniteInitialCost {
                        factor: k,
                        kind: self.kinds[k],
                        keys: self.keys_of(graph, k),
                    });
                }
            }
        }
    }

    pub(super) fn linearize(
        &mut self,
        graph: &FactorGraph,
        vars: &[Variable],
    ) -> Result<(), SolveError> {
        self.evaluate(graph, vars, Evaluation::Linearization)
    }

    /// The buffered Jacobian as `(row, column, value)` entries: rows are the factors' residual
    /// rows back to back (factor order), columns the free scalar unknowns.
    pub(super) fn jacobian_entries(&self, dims: &[usize]) -> Vec<(usize, usize, f64)> {
        let mut out = Vec::new();
        let mut vi = 0;
        for (k, s) in self.slots.iter().enumerate() {
            let arity = self.arities[k];
            let mut col = 0;
            for &v in &self.var_indices[vi..vi + arity] {
                let offset = self.normal.offset(v);
                for c in 0..dims[v] {
                    if let Some(o) = offset {
                        let jac = &self.jacobians[s.jacobian + (col + c) * s.dim..];
                        for (r, &value) in jac[..s.dim].iter().enumerate() {
                            if value != 0.0 {
                                out.push((s.residual + r, o + c, value));
                            }
                        }
                    }
                }
                col += dims[v];
            }
            vi += arity;
        }
        out
    }

    /// `ρ′(sₖ)` of factor `k`'s buffered residual (1 without a kernel): the weight IRLS gives
    /// its information `omega`.
    pub(super) fn robust_weight(&self, k: usize, omega: &[f64]) -> f64 {
        self.kernels[k].map_or(1.0, |kernel| {
            kernel.evaluate(self.squared_error(k, omega)).1
        })
    }

    /// The buffered residuals, factor after factor.
    pub(super) fn residuals(&self) -> &[f64] {
        &self.residuals
    }

    /// Assembles `H` and `g` from the buffered linearisation. A factor with a non-finite
    /// Jacobian is an error, or with `drop` is left out from now on and returned.
    pub(super) fn assemble(
        &mut self,
        graph: &FactorGraph,
        drop: bool,
    ) -> Result<Vec<usize>, SolveError> {
        self.normal.clear();
        let n = self.slots.len();
        let mut newly_dropped = Vec::new();
        for (k, f) in graph.factors().enumerate() {
            if self.dropped[k] {
                continue;
            }
            let s = self.slots[k];
            let jend = if k + 1 < n {
                self.slots[k + 1].jacobian
            } else {
                self.jacobians.len()
            };
            let linearization = WeightedLinearization::new(
                &self.residuals[s.residual..s.residual + s.dim],
                &self.jacobians[s.jacobian..jend],
                f.information(),
                self.kernels[k],
                &mut self.scaled_information,
            );
            let linearization = match linearization {
                Ok(l) => l,
                Err(_) if drop => {
                    self.dropped[k] = true;
                    newly_dropped.push(k);
                    continue;
                }
                Err(source) => {
                    return Err(SolveError::Factor {
                        factor: k,
                        kind: self.kinds[k],
                        keys: f.keys().to_vec(),
                        source,
                    });
                }
            };
            self.normal.accumulate(
                &self.plan,
                k,
                linearization.residual,
                linearization.jacobian,
                linearization.information,
                &mut self.assembly_scratch,
            );
        }
        self.normal.apply_pins();
        Ok(newly_dropped)
    }
}

/// Iterates the dense variable indices of each factor (block order), for the pattern.
struct FactorVars<'a> {
    indices: &'a [usize],
    /// Where each factor's variables start in `indices` (and one past the last factor's).
    starts: &'a [usize],
}

impl<'a> FactorVars<'a> {
    fn iter(&self) -> impl Iterator<Item = &'a [usize]> + Clone + 'a {
        let indices = self.indices;
        self.starts.windows(2).map(move |w| &indices[w[0]..w[1]])
    }
}

/// Closes an iteration: adds its time to the total, stamps it, reports it and keeps it;
/// returns what the callback said.
fn finish_iteration(
    mut record: IterationRecord,
    start: Instant,
    total: &mut Timings,
    records: &mut Vec<IterationRecord>,
    on_iteration: &mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
) -> ControlFlow<()> {
    total.add(&record.time);
    record.cumulative_time_s = start.elapsed().as_secs_f64();
    let flow = on_iteration(&record);
    records.push(record);
    flow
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

/// Minimises `Σ rᵀΩr` over `values` (updated in place), holding `fixed` and a gauge fixed.
///
/// ```
/// use nalgebra::Matrix3;
/// use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention::Lie};
/// use tether::geometry::SE2;
/// use tether::graph::{FactorGraph, Key, Values, Variable};
///
/// let mut graph = FactorGraph::new();
/// graph.add(PriorSE2::new(Key(0), SE2::new(0.0, 0.0, 0.0), Matrix3::identity(), Lie)).unwrap();
/// graph.add(BetweenSE2::new(Key(0), Key(1), SE2::new(1.0, 0.0, 0.5), Matrix3::identity(), Lie)).unwrap();
/// let mut values = Values::new();
/// values.insert(Key(0), Variable::Pose2(SE2::new(0.2, -0.1, 0.1)));
/// values.insert(Key(1), Variable::Pose2(SE2::new(0.0, 1.0, 0.0)));
/// let summary = tether::solve::optimize(&graph, &mut values, &[], &Default::default()).unwrap();
/// assert!(summary.converged && summary.final_chi2 < 1e-12);
/// let x1 = values.get(Key(1)).unwrap().as_pose2().unwrap();
/// assert!((x1.t.x - 1.0).abs() < 1e-6 && (x1.theta - 0.5).abs() < 1e-6);
/// ```
pub fn optimize(
    graph: &FactorGraph,
    values: &mut Values,
    fixed: &[Key],
    options: &Options,
) -> Result<Summary, SolveError> {
    optimize_with(graph, values, fixed, options, &mut |_| {
        ControlFlow::Continue(())
    })
}

/// As [`optimize`], calling `on_iteration` after every linear solve (for progress logs).
pub fn optimize_with(
    graph: &FactorGraph,
    values: &mut Values,
    fixed: &[Key],
    options: &Options,
    on_iteration: &mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
) -> Result<Summary, SolveError> {
    Solver::new(graph, values, fixed, options)?.solve(graph, values, options, on_iteration)
}

/// A solver bound to one graph's structure — its factors, the variables each one names, the
/// fixed set and the gauge. [`Solver::new`] builds the pattern of `H`, the ordering and the
/// symbolic factorisation once; every [`Solver::solve`] on a graph of that structure (new
/// values, new measurements or information, other robust kernels) reuses them and does only
/// numeric work.
///
/// The callback sees every iteration and can stop the solve (Ceres' `CallbackReturnType`):
///
/// ```
/// use std::ops::ControlFlow;
/// use tether::solve::{Options, Solver, StopReason};
///
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
/// let (dataset, _) = tether::io::load(&path, &Default::default()).unwrap();
/// let mut p = tether::pipeline::build_problem(&dataset, Default::default()).unwrap();
/// let options = Options::default();
/// let mut solver = Solver::new(&p.graph, &p.values, &p.fixed, &options).unwrap();
/// // Stop after the first iteration, then go on from there with the same symbolic analysis.
/// let first = solver
///     .solve(&p.graph, &mut p.values, &options, &mut |_| ControlFlow::Break(()))
///     .unwrap();
/// assert_eq!((first.iterations, first.stop_reason), (1, StopReason::UserRequested));
/// let rest = solver
///     .solve(&p.graph, &mut p.values, &options, &mut |_| ControlFlow::Continue(()))
///     .unwrap();
/// assert!(rest.converged && rest.final_chi2 <= first.final_chi2);
/// ```
pub struct Solver {
    ws: Workspace,
    chol: LinearSolver,
    gauge: GaugeChoice,
    /// The analysis time, reported by the first solve.
    symbolic_s: Option<f64>,
}

impl Solver {
    /// Chooses the gauge and builds the pattern, ordering and symbolic factorisation of `graph` at `values` with `fixed` held.
    pub fn new(
        graph: &FactorGraph,
        values: &Values,
        fixed: &[Key],
        options: &Options,
    ) -> Result<Self, SolveError> {
        options.validate()?;
        let start = Instant::now();
        let gauge = choose_gauge(graph, values, fixed, &options.gauge);
        let eliminable: Vec<bool> = values
            .variables()
            .iter()
            .map(|v| matches!(v, Variable::Point2(_) | Variable::Point3(_)))
            .collect();
        let analyse = |eliminable: &[bool]| -> Result<(Workspace, LinearSolver), SolveError> {
            let ws = Workspace::new(graph, values, &gauge, eliminable)?;
            let chol = LinearSolver::analyse(&ws.normal, options.ordering, options.factorisation)?;
            Ok((ws, chol))
        };
        let (ws, mut chol) = match options.elimination {
            Elimination::Off => analyse(&[])?,
            Elimination::On => analyse(&eliminable)?,
            // Both analysed when the bound leaves elimination a chance; the cheaper is kept.
            Elimination::Auto => {
                let full = analyse(&[])?;
                if full.1.elimination_may_pay(&full.0.normal, &eliminable) {
                    let reduced = analyse(&eliminable)?;
                    match reduced.1 {
                        LinearSolver::Schur(_)
                            if reduced.1.cost_estimate() < full.1.cost_estimate() =>
                        {
                            reduced
                        }
                        _ => full,
                    }
                } else {
                    full
                }
            }
        };
        chol.set_threads(options.threads);
        chol.set_memory_limit(options.memory_limit_bytes);
        Ok(Self {
            ws,
            chol,
            gauge,
            symbolic_s: Some(start.elapsed().as_secs_f64()),
        })
    }

    /// Minimises over `values` (updated in place) on a graph of the structure the solver was
    /// built for; [`SolveError::StructureChanged`] otherwise.
    pub fn solve(
        &mut self,
        graph: &FactorGraph,
        values: &mut Values,
        options: &Options,
        on_iteration: &mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
    ) -> Result<Summary, SolveError> {
        options.validate()?;
        if !self.ws.matches(graph, values) {
            return Err(SolveError::StructureChanged);
        }
        let symbolic_s = self.symbolic_s.take().unwrap_or(0.0);
        let (ws, chol) = (&mut self.ws, &mut self.chol);
        ws.threads = options.threads;
        ws.dropped.fill(false);
        iterate(
            graph,
            values,
            options,
            on_iteration,
            ws,
            chol,
            Analysis {
                gauge: self.gauge.clone(),
                symbolic_s,
            },
        )
    }
}

/// What the analysis decided, for the summary.
struct Analysis {
    gauge: GaugeChoice,
    symbolic_s: f64,
}

/// The iterations of the step strategy (see [`super::step`]) on an analysed workspace.
fn iterate(
    graph: &FactorGraph,
    values: &mut Values,
    options: &Options,
    on_iteration: &mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
    ws: &mut Workspace,
    chol: &mut LinearSolver,
    analysis: Analysis,
) -> Result<Summary, SolveError> {
    let start = Instant::now();
    let Analysis { gauge, symbolic_s } = analysis;

    let mut current: Vec<Variable> = values.variables().to_vec();
    let mut candidate = current.clone();
    let n = ws.normal.dim();
    // diag(H) at the last linearisation, the LM scaling D = clamp(diag(H)), and H + λD's diagonal;
    // the solution of the factored system and the step taken from it.
    let (mut newton, mut step, mut diag0, mut scaling, mut damped) = (
        vec![0.0; n],
        vec![0.0; n],
        vec![0.0; n],
        vec![0.0; n],
        vec![0.0; n],
    );

    let drop = options.non_finite == NonFinitePolicy::Drop;
    let mut dropped: Vec<DroppedFactor> = Vec::new();
    ws.evaluate_residuals(graph, &current)?;
    let (mut chi2, mut plain_chi2) = ws.finite_cost(graph, drop, 0, &mut dropped)?;
    let (initial_chi2, initial_plain_chi2) = (chi2, plain_chi2);
    let mut strategy = StepStrategy::new(options);
    let mut records: Vec<IterationRecord> = Vec::new();
    let mut total = Timings::default();
    let mut stale = true; // H and g need a new linearisation
    let mut factored = false; // `newton` solves the current system
    let mut accepted_iterations = 0;
    let mut indefinite_at: Option<Key> = None;
    let mut stop = StopReason::MaxIterations;

    for iteration in 1..=options.max_iterations {
        if let Some(limit) = options.time_limit_s
            && start.elapsed().as_secs_f64() > limit
        {
            stop = StopReason::TimeLimit;
            break;
        }
        if chi2 == 0.0 {
            stop = StopReason::ZeroCost;
            break;
        }
        let mut t = Timings::default();
        if stale {
            let t0 = Instant::now();
            ws.linearize(graph, &current)?;
            let t1 = Instant::now();
            let newly_dropped = ws.assemble(graph, drop)?;
            if !newly_dropped.is_empty() {
                // The objective lost terms: its value at the current point changes.
                for &k in &newly_dropped {
                    dropped.push(ws.dropped_factor(graph, k, iteration));
                }
                (chi2, plain_chi2) = ws.finite_cost(graph, drop, iteration, &mut dropped)?;
            }
            t.linearize = (t1 - t0).as_secs_f64();
            t.assemble = t1.elapsed().as_secs_f64();
            ws.normal.diagonal(&mut diag0);
            for (d, &h) in scaling.iter_mut().zip(&diag0) {
                *d = h.clamp(1e-6, 1e32);
            }
            stale = false;
            factored = false;
            if ws
                .normal
                .gradient()
                .iter()
                .fold(0.0f64, |m, g| m.max(g.abs()))
                < options.gradient_tolerance
            {
                stop = StopReason::GradientTolerance;
                break;
            }
        }
        let mut record = IterationRecord {
            iteration,
            chi2,
            lambda: strategy.lambda(),
            trust_radius: strategy.trust_radius(),
            step_norm: 0.0,
            accepted: false,
            gain_ratio: None,
            schur: matches!(chol, LinearSolver::Schur(_)),
            time: t,
            cumulative_time_s: 0.0,
        };
        if !factored || strategy.refactors_on_retry() {
            // Damping on the diagonal only: the pattern, and so the symbolic analysis, stays.
            let t0 = Instant::now();
            let lambda = strategy.damping();
            for ((d, &h), &sc) in damped.iter_mut().zip(&diag0).zip(&scaling) {
                *d = h + lambda * sc;
            }
            ws.normal.set_diagonal(&damped);
            let result = chol.factorize(&ws.normal);
            record.time.factor = t0.elapsed().as_secs_f64();
            if let Err(e) = result {
                if let LinearError::FactorTooLarge { .. } = e {
                    // Not a numerical failure: no damping can help, and nothing was allocated.
                    return Err(e.into());
                }
                if !strategy.recover_from_indefinite(options) {
                    if let LinearError::NotPositiveDefinite { column } = e {
                        indefinite_at = ws.normal.variable_of(column).map(|v| values.keys()[v]);
                    }
                    stop = StopReason::IndefiniteSystem;
                    break;
                }
                let flow = finish_iteration(record, start, &mut total, &mut records, on_iteration);
                if flow.is_break() {
                    stop = StopReason::UserRequested;
                    break;
                }
                if let Some(reason) = strategy.exhausted(options) {
                    stop = reason;
                    break;
                }
                continue;
            }
            let t0 = Instant::now();
            for (s, g) in newton.iter_mut().zip(ws.normal.gradient()) {
                *s = -g;
            }
            chol.solve_in_place(&ws.normal, &mut newton);
            factored = true;
            record.time.solve = t0.elapsed().as_secs_f64();
        }
        strategy.shape(&newton, &ws.normal, &mut step);
        let t0 = Instant::now();
        retract(&ws.normal, &current, &step, &mut candidate);
        // A factor that cannot be evaluated at the trial point makes its cost infinite: LM and
        // the dogleg reject the step, Gauss-Newton stops with NonFiniteCost.
        let evaluated = ws.evaluate_residuals(graph, &candidate).is_ok();
        let (new_chi2, new_plain_chi2) = match evaluated {
            true => ws.cost(graph).unwrap_or((f64::INFINITY, f64::INFINITY)),
            false => (f64::INFINITY, f64::INFINITY),
        };
        record.time.retract = t0.elapsed().as_secs_f64();
        let step_norm = step.iter().map(|s| s * s).sum::<f64>().sqrt();
        let predicted = strategy.predicted_decrease(&step, &ws.normal, &scaling);
        let gain = (chi2 - new_chi2) / predicted;
        record.step_norm = step_norm;
        record.gain_ratio = strategy.adaptive().then_some(gain);
        let accept = strategy.accepts(chi2, new_chi2);
        if !new_chi2.is_finite() && !strategy.adaptive() {
            stop = StopReason::NonFiniteCost;
            // The solve ends here whatever the callback says.
            let _ = finish_iteration(record, start, &mut total, &mut records, on_iteration);
            break;
        }
        let old_chi2 = chi2;
        if accept {
            std::mem::swap(&mut current, &mut candidate);
            chi2 = new_chi2;
            plain_chi2 = new_plain_chi2;
            stale = true;
            accepted_iterations += 1;
        }
        strategy.update(accept, gain, step_norm, options);
        record.accepted = accept;
        record.chi2 = chi2;
        let flow = finish_iteration(record, start, &mut total, &mut records, on_iteration);
        if flow.is_break() {
            stop = StopReason::UserRequested;
            break;
        }
        let decrease = old_chi2 - new_chi2;
        if step_norm < options.step_tolerance {
            stop = StopReason::StepTolerance;
            break;
        }
        if (accept && decrease >= 0.0 && decrease <= options.function_tolerance * old_chi2)
            || predicted <= options.function_tolerance * old_chi2 * 1e-3
        {
            stop = StopReason::FunctionTolerance;
            break;
        }
        if let Some(reason) = strategy.exhausted(options) {
            stop = reason;
            break;
        }
    }
    values.variables_mut().copy_from_slice(&current);
    Ok(Summary {
        algorithm: options.algorithm,
        variables: values.len(),
        factors: graph.len(),
        unknowns: n,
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
        initial_chi2: initial_plain_chi2,
        final_chi2: plain_chi2,
        initial_cost: initial_chi2,
        final_cost: chi2,
        indefinite_at,
        dropped,
        iterations: records.len(),
        accepted_iterations,
        converged: stop.converged(),
        stop_reason: stop,
        records,
        symbolic_s,
        time: total,
        total_s: symbolic_s + start.elapsed().as_secs_f64(),
    })
}
