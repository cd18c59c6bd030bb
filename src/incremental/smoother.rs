//! [`Smoother`]: a factor graph that grows (and shrinks) update by update, with its estimate
//! kept current by partial refactorisation of a Bayes tree (the iSAM2 algorithm).

use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use std::time::Instant;

use nalgebra::DMatrix;
use thiserror::Error;

use super::bayes_tree::{BayesTree, LinearFactor, NONE, Top};
use super::options::{SmootherOptions, UpdateReport, UpdateTiming};
use super::ordering::constrained_order;
use crate::graph::{FactorError, FactorGraph, FactorId, Key, Values, Variable};
use crate::linear::NormalEquations;
use crate::solve::WeightedLinearization;

/// Why an update or a query was refused. A refused update leaves the smoother unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SmootherError {
    /// A new factor names a variable that has no value and gets none in the update.
    #[error(
        "variable {key}: a new factor refers to it, but it has no value and the update gives none"
    )]
    MissingValue {
        /// The variable.
        key: Key,
    },
    /// A new value for a variable the smoother already has.
    #[error("variable {key} already has a value: new values are for new variables only")]
    DuplicateValue {
        /// The variable.
        key: Key,
    },
    /// A factor to remove is not in the smoother (or is listed twice).
    #[error("factor {0} is not in the smoother (never added, removed already, or listed twice)")]
    UnknownFactor(FactorId),
    /// A factor could not be linearised (wrong variable kind, non-finite residual …).
    #[error("factor {id} ({kind}): {source}")]
    Factor {
        /// The factor's id in the smoother.
        id: FactorId,
        /// Its type's name.
        kind: &'static str,
        /// What went wrong.
        source: FactorError,
    },
    /// Elimination met a pivot that is not positive: the factors leave this variable (or a
    /// direction of it) unconstrained, e.g. no prior anchors the graph.
    #[error(
        "the linear system is not positive definite at variable {key}: the factors leave it unconstrained (anchor the graph with a prior)"
    )]
    NotPositiveDefinite {
        /// The variable whose pivot failed.
        key: Key,
    },
    /// A query for a variable the smoother does not have.
    #[error("variable {key} is not in the smoother")]
    UnknownVariable {
        /// The variable.
        key: Key,
    },
}

/// Memory and shape of the smoother's Bayes tree.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TreeStats {
    /// Live cliques.
    pub cliques: usize,
    /// Scalar entries of the factor `L`.
    pub factor_entries: usize,
    /// Bytes of dense clique storage (conditionals and cached marginal factors).
    pub bytes: usize,
}

/// An incremental smoother in the iSAM2 family: it owns a factor graph, a linearisation point
/// `θ` and the Bayes tree of the linearised problem, and keeps the estimate `θ ⊞ δ` current.
///
/// An [`update`](Smoother::update) adds factors and variables and removes factors; only the
/// cliques of the variables they touch (and their ancestors) are reordered and refactored,
/// the new variables eliminated last; variables whose `δ` has grown past the relinearisation
/// threshold are relinearised (fluid relinearisation) and back-substitution stops where the
/// change falls below the wildfire threshold.
///
/// ```
/// use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention::Lie};
/// use tether::geometry::SE2;
/// use tether::graph::{FactorGraph, Key, Values, Variable};
/// use tether::incremental::{Smoother, SmootherOptions};
/// use nalgebra::Matrix3;
///
/// let info = Matrix3::identity() * 100.0;
/// let step = SE2::new(1.0, 0.0, 0.1);
/// let mut smoother = Smoother::new(SmootherOptions::default());
/// let mut factors = FactorGraph::new();
/// factors.add(PriorSE2::new(Key(0), SE2::identity(), info, Lie)).unwrap();
/// let mut values = Values::new();
/// values.insert(Key(0), Variable::Pose2(SE2::identity()));
/// smoother.update(factors, values, &[]).unwrap();
/// for i in 1..20u64 {
///     let mut factors = FactorGraph::new();
///     factors.add(BetweenSE2::new(Key(i - 1), Key(i), step, info, Lie)).unwrap();
///     let guess = smoother.value(Key(i - 1)).unwrap().as_pose2().unwrap().compose(&step);
///     let mut values = Values::new();
///     values.insert(Key(i), Variable::Pose2(guess));
///     smoother.update(factors, values, &[]).unwrap();
/// }
/// let last = smoother.value(Key(19)).unwrap();
/// let expected = (0..19).fold(SE2::identity(), |x, _| x.compose(&step));
/// assert!((last.as_pose2().unwrap().t - expected.t).norm() < 1e-9);
/// let covariance = smoother.marginal_covariance(Key(19)).unwrap();
/// assert!(covariance[(0, 0)] > 0.0);
/// ```
pub struct Smoother {
    options: SmootherOptions,
    graph: FactorGraph,
    /// The linearisation point; a variable's dense index is its position here.
    theta: Values,
    dims: Vec<usize>,
    offsets: Vec<usize>,
    /// The current solution of the linearised problem, stacked.
    delta: Vec<f64>,
    /// Every factor, linearised at `theta`.
    linear: HashMap<FactorId, LinearFactor>,
    /// The factors on each variable.
    var_factors: Vec<Vec<FactorId>>,
    tree: BayesTree,
    updates: usize,
    /// Factor entries per variable after the last full reorder.
    fill_baseline: f64,
}

impl Smoother {
    /// An empty smoother.
    pub fn new(options: SmootherOptions) -> Self {
        Self {
            options,
            graph: FactorGraph::new(),
            theta: Values::new(),
            dims: Vec::new(),
            offsets: Vec::new(),
            delta: Vec::new(),
            linear: HashMap::default(),
            var_factors: Vec::new(),
            tree: BayesTree::default(),
            updates: 0,
            fill_baseline: 0.0,
        }
    }

    /// Its options.
    pub fn options(&self) -> &SmootherOptions {
        &self.options
    }

    /// Its options, to change between updates (e.g. [`SmootherOptions::exact`] for a final
    /// pass to convergence).
    pub fn options_mut(&mut self) -> &mut SmootherOptions {
        &mut self.options
    }

    /// The factors (ids as the updates reported them).
    pub fn graph(&self) -> &FactorGraph {
        &self.graph
    }

    /// The linearisation point `θ`.
    pub fn linearization_point(&self) -> &Values {
        &self.theta
    }

    /// Adds `new_factors` (with their own kernel settings) and the values of the new
    /// variables, removes the factors `remove`, and brings the estimate up to date.
    ///
    /// The update is checked before anything changes: a value for a known variable, a factor
    /// naming a variable without a value, an unknown factor id, a factor that cannot be
    /// linearised or a system that is not positive definite refuses the whole update and
    /// leaves the smoother as it was.
    pub fn update(
        &mut self,
        new_factors: FactorGraph,
        new_values: Values,
        remove: &[FactorId],
    ) -> Result<UpdateReport, SmootherError> {
        self.validate(&new_factors, &new_values, remove)?;
        let n_before = self.theta.len();
        for (key, value) in new_values.iter() {
            self.push_variable(key, *value);
        }
        let ids = self.graph.append(new_factors);
        self.updates += 1;
        let skip = self.options.relinearize_skip.max(1);
        let check = self.updates.is_multiple_of(skip);
        let mut report = UpdateReport {
            factor_ids: ids.clone(),
            ..UpdateReport::default()
        };
        if let Err(e) = self.pass(&ids, remove, check, &mut report) {
            for &id in &ids {
                self.graph.remove(id).expect("added by this update");
            }
            self.truncate_variables(n_before);
            return Err(e);
        }
        for _ in 0..self.options.extra_iterations {
            if self.max_delta() <= self.options.convergence_tolerance {
                break;
            }
            // Each pass is all or nothing: on failure the previous pass's state stands.
            if self.pass(&[], &[], true, &mut report).is_err() {
                break;
            }
        }
        Ok(report)
    }

    fn validate(
        &self,
        new_factors: &FactorGraph,
        new_values: &Values,
        remove: &[FactorId],
    ) -> Result<(), SmootherError> {
        if let Some((key, _)) = new_values.iter().find(|(k, _)| self.theta.contains(*k)) {
            return Err(SmootherError::DuplicateValue { key });
        }
        let mut seen = HashSet::default();
        for &id in remove {
            if !self.graph.contains(id) || !seen.insert(id) {
                return Err(SmootherError::UnknownFactor(id));
            }
        }
        for (_, f) in new_factors.iter() {
            if let Some(&key) = f
                .keys()
                .iter()
                .find(|k| !self.theta.contains(**k) && !new_values.contains(**k))
            {
                return Err(SmootherError::MissingValue { key });
            }
        }
        Ok(())
    }

    fn push_variable(&mut self, key: Key, value: Variable) {
        let offset = self.delta.len();
        self.theta.insert(key, value);
        self.dims.push(value.dim());
        self.offsets.push(offset);
        self.delta.resize(offset + value.dim(), 0.0);
        self.var_factors.push(Vec::new());
        self.tree.clique_of.push(NONE);
    }

    fn truncate_variables(&mut self, n: usize) {
        while self.theta.len() > n {
            let key = *self.theta.keys().last().expect("non-empty");
            self.theta.remove(key);
            self.dims.pop();
            self.offsets.pop();
            self.var_factors.pop();
            self.tree.clique_of.pop();
        }
        self.delta.truncate(self.dims.iter().sum());
    }

    fn variable_delta(&self, v: usize) -> &[f64] {
        &self.delta[self.offsets[v]..self.offsets[v] + self.dims[v]]
    }

    fn max_delta(&self) -> f64 {
        self.delta.iter().fold(0.0, |m, d| m.max(d.abs()))
    }

    /// One relinearise-eliminate-solve pass, all or nothing.
    fn pass(
        &mut self,
        new_ids: &[FactorId],
        remove: &[FactorId],
        check_relinearization: bool,
        report: &mut UpdateReport,
    ) -> Result<(), SmootherError> {
        let mut timing = UpdateTiming::default();
        let clock = Instant::now();
        let (relinearized, moved) = self.to_relinearize(check_relinearization);
        let removed: HashSet<FactorId> = remove.iter().copied().collect();
        let fresh = self.linearize_affected(new_ids, &removed, &relinearized, &moved)?;
        timing.relinearize = clock.elapsed();

        // The top: cliques of the affected variables and their ancestors.
        let clock = Instant::now();
        let mut affected: Vec<usize> = relinearized.clone();
        for id in new_ids {
            affected.extend(fresh[id].vars.iter().copied());
        }
        let constrained: HashSet<usize> = affected[relinearized.len()..].iter().copied().collect();
        for id in remove {
            affected.extend(self.linear[id].vars.iter().copied());
        }
        let entries = self.tree.entries as f64;
        let n = self.theta.len() as f64;
        let full = self.fill_baseline > 0.0
            && entries / n > self.options.reorder_fill_ratio * self.fill_baseline;
        let mut top: Top = if full {
            self.tree.whole()
        } else {
            self.tree.mark_top(&affected, &relinearized)
        };
        let mut variables = std::mem::take(&mut top.variables);
        variables.extend(
            (0..self.theta.len())
                .rev()
                .take_while(|&v| self.tree.clique_of[v] == NONE),
        );
        let mut factors: Vec<(FactorId, &LinearFactor)> = Vec::new();
        for &id in top.factors.iter().chain(new_ids) {
            if !removed.contains(&id) {
                factors.push((id, fresh.get(&id).unwrap_or_else(|| &self.linear[&id])));
            }
        }
        let order = constrained_order(
            &variables,
            factors
                .iter()
                .map(|(_, f)| f.vars.as_slice())
                .chain(top.orphans.iter().map(|&o| self.tree.separator(o))),
            &constrained,
        );
        timing.symbolic = clock.elapsed();

        let clock = Instant::now();
        let layout = super::bayes_tree::Layout {
            dims: &self.dims,
            offsets: &self.offsets,
        };
        let eliminated = self
            .tree
            .eliminate(&order, &factors, &top.orphans, &layout)
            .map_err(|v| SmootherError::NotPositiveDefinite {
                key: self.theta.keys()[v],
            })?;
        timing.factor = clock.elapsed();
        report.cliques_refactored += eliminated.len();
        report.columns_refactored += eliminated.columns();
        report.variables_reeliminated += order.len();
        report.variables_relinearized += relinearized.len();
        report.full_reorder |= full;
        report.iterations += 1;
        drop(factors);

        let clock = Instant::now();
        report.cliques_solved += self.commit(moved, remove, new_ids, fresh, &top, eliminated, full);
        timing.solve = clock.elapsed();
        report.timing += &timing;
        Ok(())
    }

    /// Fluid relinearisation: the variables whose `δ` has grown past the threshold (none
    /// unless `check`), and their new linearisation points `θ ⊞ δ`.
    fn to_relinearize(&self, check: bool) -> (Vec<usize>, HashMap<usize, Variable>) {
        let threshold = self.options.relinearize_threshold;
        let relinearized: Vec<usize> = if check {
            (0..self.theta.len())
                .filter(|&v| {
                    self.tree.clique_of[v] != NONE
                        && (threshold == 0.0
                            || self.variable_delta(v).iter().any(|d| d.abs() > threshold))
                })
                .collect()
        } else {
            Vec::new()
        };
        let moved = relinearized
            .iter()
            .map(|&v| (v, self.theta.variables()[v].retract(self.variable_delta(v))))
            .collect();
        (relinearized, moved)
    }

    /// The new factors and every kept factor of a relinearised variable, linearised (the
    /// variables in `moved` at their new values).
    fn linearize_affected(
        &self,
        new_ids: &[FactorId],
        removed: &HashSet<FactorId>,
        relinearized: &[usize],
        moved: &HashMap<usize, Variable>,
    ) -> Result<HashMap<FactorId, LinearFactor>, SmootherError> {
        let mut to_linearize: Vec<FactorId> = new_ids.to_vec();
        let mut seen: HashSet<FactorId> = new_ids.iter().copied().collect();
        for &v in relinearized {
            for &id in &self.var_factors[v] {
                if !removed.contains(&id) && seen.insert(id) {
                    to_linearize.push(id);
                }
            }
        }
        let mut fresh: HashMap<FactorId, LinearFactor> =
            HashMap::with_capacity_and_hasher(to_linearize.len(), Default::default());
        for &id in &to_linearize {
            fresh.insert(id, self.linearize(id, moved)?);
        }
        Ok(fresh)
    }

    /// Commits a pass: the new linearisation points, the removed and new factors, the new
    /// top of the tree, and the back-substitution from it; returns the cliques solved.
    #[allow(clippy::too_many_arguments)] // the pass's parts, handed over once
    fn commit(
        &mut self,
        moved: HashMap<usize, Variable>,
        remove: &[FactorId],
        new_ids: &[FactorId],
        fresh: HashMap<FactorId, LinearFactor>,
        top: &Top,
        eliminated: super::bayes_tree::Eliminated,
        full: bool,
    ) -> usize {
        let n = self.theta.len() as f64;
        for (v, value) in moved {
            self.theta.variables_mut()[v] = value;
            let o = self.offsets[v];
            self.delta[o..o + self.dims[v]].fill(0.0);
        }
        for id in remove {
            let lf = self.linear.remove(id).expect("validated");
            for v in lf.vars {
                self.var_factors[v].retain(|f| f != id);
            }
            self.graph.remove(*id).expect("validated");
        }
        for id in new_ids {
            for &v in &fresh[id].vars {
                self.var_factors[v].push(*id);
            }
        }
        self.linear.extend(fresh);
        let new_cliques = self.tree.replace_top(top, eliminated);
        if full || self.fill_baseline == 0.0 {
            self.fill_baseline = self.tree.entries as f64 / n;
        }
        let layout = super::bayes_tree::Layout {
            dims: &self.dims,
            offsets: &self.offsets,
        };
        self.tree.back_substitute(
            &mut self.delta,
            &new_cliques,
            self.options.wildfire_threshold,
            &layout,
        )
    }

    /// Linearises factor `id` at `θ`, with the variables in `moved` at their new values.
    fn linearize(
        &self,
        id: FactorId,
        moved: &HashMap<usize, Variable>,
    ) -> Result<LinearFactor, SmootherError> {
        let factor = self.graph.get(id).expect("factor in the graph");
        let fail = |source| SmootherError::Factor {
            id,
            kind: factor.type_name(),
            source,
        };
        let mut vars = Vec::with_capacity(factor.keys().len());
        let mut values = Vec::with_capacity(factor.keys().len());
        for key in factor.keys() {
            let v = self.theta.index_of(*key).expect("validated");
            vars.push(v);
            values.push(moved.get(&v).copied().unwrap_or(self.theta.variables()[v]));
        }
        let d = factor.residual_dim();
        let n: usize = vars.iter().map(|&v| self.dims[v]).sum();
        let mut r = vec![0.0; d];
        let mut jacobian = vec![0.0; d * n];
        factor
            .linearize(&values, &mut r, &mut jacobian)
            .map_err(fail)?;
        let kernel = self
            .graph
            .robust_kernel_of(id)
            .expect("factor in the graph");
        let mut weighted = vec![0.0; d * d];
        let linearization =
            WeightedLinearization::new(&r, &jacobian, factor.information(), kernel, &mut weighted)
                .map_err(fail)?;
        let mut scratch = vec![0.0; NormalEquations::scratch_len(d, n)];
        let (hessian, gradient) =
            linearization.normal_equations(&mut scratch, |h, g| (h.to_vec(), g.to_vec()));
        Ok(LinearFactor {
            vars,
            hessian,
            gradient,
        })
    }

    /// The estimate `θ ⊞ δ` of every variable.
    pub fn estimate(&self) -> Values {
        let mut values = Values::new();
        for (v, (key, x)) in self.theta.iter().enumerate() {
            values.insert(key, x.retract(self.variable_delta(v)));
        }
        values
    }

    /// The estimate of one variable.
    pub fn value(&self, key: Key) -> Option<Variable> {
        let v = self.theta.index_of(key)?;
        Some(self.theta.variables()[v].retract(self.variable_delta(v)))
    }

    /// `Σ rᵀ Ω r` of all factors at the estimate.
    pub fn chi2(&self) -> Result<f64, FactorError> {
        self.graph.chi2(&self.estimate())
    }

    /// The marginal covariance of `key` (in its tangent at the linearisation point).
    pub fn marginal_covariance(&self, key: Key) -> Result<DMatrix<f64>, SmootherError> {
        self.joint_marginal(&[key])
    }

    /// The joint marginal covariance of `keys`, stacked in that order (tangents at the
    /// linearisation point) — e.g. to gate a loop closure by its Mahalanobis distance. Costs
    /// one forward and one backward substitution along the tree paths of the keys only.
    pub fn joint_marginal(&self, keys: &[Key]) -> Result<DMatrix<f64>, SmootherError> {
        let mut vars = Vec::with_capacity(keys.len());
        for &key in keys {
            match self.theta.index_of(key) {
                Some(v) if self.tree.clique_of[v] != NONE => vars.push(v),
                _ => return Err(SmootherError::UnknownVariable { key }),
            }
        }
        let layout = super::bayes_tree::Layout {
            dims: &self.dims,
            offsets: &self.offsets,
        };
        let m = self.tree.covariance_block(&vars, &vars, &layout);
        Ok(DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| {
            0.5 * (m[(i, j)] + m[(j, i)])
        }))
    }

    /// Size and memory of the Bayes tree.
    pub fn tree_stats(&self) -> TreeStats {
        TreeStats {
            cliques: self.tree.len(),
            factor_entries: self.tree.entries,
            bytes: self.tree.iter().map(|c| c.bytes()).sum(),
        }
    }
}
