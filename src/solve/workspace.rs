//! The evaluation workspace of one problem, allocated once: the factors' variable indices,
//! the residual and Jacobian buffers (filled on up to `threads` threads), the costs, and the
//! normal equations assembled from the one linearisation ([`super::WeightedLinearization`]).

use std::ops::Range;

use super::error::SolveError;
use super::gauge::GaugeChoice;
use super::linearization::WeightedLinearization;
use super::summary::DroppedFactor;
use crate::graph::{FactorError, FactorGraph, Key, RobustKernel, Values, Variable, squared_error};
use crate::linear::{AssemblyPlan, NormalEquations, choose_eliminated};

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
    pub(super) threads: usize,
    pub(super) normal: NormalEquations,
    plan: AssemblyPlan,
    /// Factors left out (non-finite under the drop policy).
    pub(super) dropped: Vec<bool>,
    /// Factors switched off by their kernel ([`RobustKernel::switches_off`]): outside the
    /// pattern of `H`, never assembled.
    off: Vec<bool>,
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
        let off: Vec<bool> = kernels
            .iter()
            .map(|k| k.is_some_and(|k| k.switches_off()))
            .collect();
        let factor_vars = FactorVars {
            indices: &var_indices,
            starts: &var_starts,
            off: &off,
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
            off,
        })
    }

    /// Takes the factors' current robust kernels from `graph` (a graph that
    /// [`matches`](Self::matches) this workspace).
    pub(super) fn refresh_kernels(&mut self, graph: &FactorGraph) {
        for (mine, theirs) in self.kernels.iter_mut().zip(graph.robust_kernels()) {
            *mine = theirs;
        }
    }

    /// Whether `graph` and `values` have the structure this workspace was built for: the same
    /// variables (count and kinds), factors naming the same variables in the same order, and
    /// the same factors switched off by their kernels.
    pub(super) fn matches(&self, graph: &FactorGraph, values: &Values) -> bool {
        if graph.len() != self.slots.len()
            || graph
                .robust_kernels()
                .zip(&self.off)
                .any(|(k, &off)| k.is_some_and(|k| k.switches_off()) != off)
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

    pub(super) fn dropped_factor(
        &self,
        graph: &FactorGraph,
        k: usize,
        iteration: usize,
    ) -> DroppedFactor {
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
    pub(super) fn evaluate_residuals(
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
    pub(super) fn cost(&self, graph: &FactorGraph) -> Result<(f64, f64), usize> {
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
    pub(super) fn finite_cost(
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
            if self.dropped[k] || self.off[k] {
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

/// Iterates the dense variable indices of each factor (block order), for the pattern; a
/// factor switched off names none.
struct FactorVars<'a> {
    indices: &'a [usize],
    /// Where each factor's variables start in `indices` (and one past the last factor's).
    starts: &'a [usize],
    off: &'a [bool],
}

impl<'a> FactorVars<'a> {
    fn iter(&self) -> impl Iterator<Item = &'a [usize]> + Clone + 'a {
        let indices = self.indices;
        self.starts
            .windows(2)
            .zip(self.off)
            .map(move |(w, &off)| if off { &[][..] } else { &indices[w[0]..w[1]] })
    }
}
