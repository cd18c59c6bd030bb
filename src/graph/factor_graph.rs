//! [`FactorGraph`]: factors stored in homogeneous blocks, one block per factor type.
//!
//! Each block is a `Vec<F>` behind one trait object, so evaluating a block is a tight,
//! monomorphised loop over `F::linearize` rather than a virtual call per factor.

use rustc_hash::FxHashMap as HashMap;
use std::any::{Any, TypeId};
use std::fmt;
use std::ops::Range;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::factor::{Factor, FactorError, squared_error};
use super::information::{InformationProblem, check_information};
use super::robust::RobustKernel;
use super::values::{Key, Values, Variable};

/// The identifier of a factor in a [`FactorGraph`], returned by [`FactorGraph::add`]; stable
/// while the factor is in the graph, never reused after [`FactorGraph::remove`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct FactorId(pub u64);

impl fmt::Display for FactorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// Why an edit of the graph was refused (the graph is then unchanged).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GraphError {
    /// No factor has this id (never added, or removed already).
    #[error("factor {0} is not in the graph (never added, or removed already)")]
    UnknownFactor(FactorId),
    /// No variable has this key.
    #[error("variable {0} has no value")]
    UnknownVariable(Key),
    /// A factor's information matrix is not finite, symmetric and positive definite.
    #[error(
        "the information matrix of a {factor_type} on {} is refused: {problem}",
        key_list(keys)
    )]
    InvalidInformation {
        /// The factor's type name.
        factor_type: &'static str,
        /// The factor's keys.
        keys: Vec<Key>,
        /// What is wrong.
        problem: InformationProblem,
    },
}

fn key_list(keys: &[Key]) -> String {
    let names: Vec<String> = keys.iter().map(Key::to_string).collect();
    names.join(", ")
}

/// A factor's own kernel setting, which wins over its type's and the graph's.
#[derive(Clone, Copy, Debug, PartialEq)]
enum KernelChoice {
    /// The type's kernel, or else the graph's default.
    Inherit,
    /// This kernel (`None`: plain least squares whatever the type says).
    Set(Option<RobustKernel>),
}

/// A homogeneous block of factors, evaluated as a whole.
pub trait FactorBlock: Send + Sync {
    /// Short name of the factor type, for reports.
    fn type_name(&self) -> &'static str;
    /// Number of factors in the block.
    fn len(&self) -> usize;
    /// Whether the block has no factor.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The `i`-th factor.
    fn factor(&self, i: usize) -> &dyn Factor;
    /// The ids of the factors, in block order (increasing).
    fn ids(&self) -> &[FactorId];
    /// The robust kernel of the `i`-th factor, with `type_kernel` the setting of its type
    /// (or the graph's default) for factors that have none of their own.
    fn robust_kernel(&self, i: usize, type_kernel: Option<RobustKernel>) -> Option<RobustKernel>;

    /// Linearises the factors `factors` (indices in the block) in order. `var_indices` holds,
    /// factor after factor from `factors.start`, the dense indices into `variables` of each
    /// factor's keys; `residuals` and `jacobians` receive the factors' outputs back to back.
    /// On failure, returns the index of the factor in the block.
    fn linearize_all(
        &self,
        factors: Range<usize>,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)>;

    /// Evaluates only the residuals, with the same layout as [`FactorBlock::linearize_all`].
    fn residual_all(
        &self,
        factors: Range<usize>,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)>;
}

/// The edits [`FactorGraph`] makes to a block, kept off the public trait.
trait EditableBlock: FactorBlock {
    fn as_block(&self) -> &dyn FactorBlock;
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
    fn remove(&mut self, i: usize);
    fn set_factor_kernel(&mut self, i: usize, kernel: KernelChoice);
    /// Moves every factor into `target` (own kernel settings kept); returns `(old, new)` ids.
    fn move_into(self: Box<Self>, target: &mut FactorGraph) -> Vec<(FactorId, FactorId)>;
}

struct Block<F: Factor> {
    /// The type's name, from its first factor.
    name: &'static str,
    factors: Vec<F>,
    ids: Vec<FactorId>,
    kernels: Vec<KernelChoice>,
}

impl<F: Factor> FactorBlock for Block<F> {
    fn type_name(&self) -> &'static str {
        self.name
    }

    fn len(&self) -> usize {
        self.factors.len()
    }

    fn factor(&self, i: usize) -> &dyn Factor {
        &self.factors[i]
    }

    fn ids(&self) -> &[FactorId] {
        &self.ids
    }

    fn robust_kernel(&self, i: usize, type_kernel: Option<RobustKernel>) -> Option<RobustKernel> {
        match self.kernels[i] {
            KernelChoice::Inherit => type_kernel,
            KernelChoice::Set(k) => k,
        }
    }

    fn linearize_all(
        &self,
        factors: Range<usize>,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)> {
        let first = factors.start;
        F::linearize_many(
            &self.factors[factors],
            variables,
            var_indices,
            residuals,
            jacobians,
            scratch,
        )
        .map_err(|(i, e)| (first + i, e))
    }

    fn residual_all(
        &self,
        factors: Range<usize>,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)> {
        let first = factors.start;
        F::residual_many(
            &self.factors[factors],
            variables,
            var_indices,
            residuals,
            scratch,
        )
        .map_err(|(i, e)| (first + i, e))
    }
}

impl<F: Factor> EditableBlock for Block<F> {
    fn as_block(&self) -> &dyn FactorBlock {
        self
    }

    fn as_any(&self) -> &dyn Any {
        &self.factors
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }

    fn remove(&mut self, i: usize) {
        // Order-preserving, so the graph equals one built without the factor.
        self.factors.remove(i);
        self.ids.remove(i);
        self.kernels.remove(i);
    }

    fn set_factor_kernel(&mut self, i: usize, kernel: KernelChoice) {
        self.kernels[i] = kernel;
    }

    fn move_into(self: Box<Self>, target: &mut FactorGraph) -> Vec<(FactorId, FactorId)> {
        let Block {
            factors,
            ids,
            kernels,
            ..
        } = *self;
        factors
            .into_iter()
            .zip(ids)
            .zip(kernels)
            .map(|((factor, old), kernel)| (old, target.add_with_choice(factor, kernel)))
            .collect()
    }
}

/// One factor type's block and its type-level kernel.
struct TypedBlock {
    type_id: TypeId,
    block: Box<dyn EditableBlock>,
}

/// A kernel setting for a factor type, kept for blocks created later.
#[derive(Clone)]
enum TypeSelector {
    Id(TypeId),
    Name(String),
}

/// One factor's squared error and robust weight, from [`FactorGraph::factor_errors`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FactorResidual {
    /// The factor.
    pub id: FactorId,
    /// Its type's short name.
    pub kind: &'static str,
    /// `s = rᵀ Ω r`.
    pub squared_error: f64,
    /// `ρ′(s)` of its robust kernel (1 without one): the weight IRLS gives it.
    pub weight: f64,
}

/// A nonlinear factor graph: the sum of its factors' costs is the objective.
///
/// ```
/// use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention};
/// use tether::geometry::SE2;
/// use tether::graph::{FactorGraph, Key, RobustKernel};
/// use nalgebra::Matrix3;
///
/// let mut graph = FactorGraph::new();
/// let info = Matrix3::identity();
/// graph.add(PriorSE2::new(Key(0), SE2::identity(), info, ResidualConvention::G2o)).unwrap();
/// graph.add(BetweenSE2::new(Key(0), Key(1), SE2::new(1.0, 0.0, 0.0), info, ResidualConvention::G2o)).unwrap();
/// let closure = graph.add(BetweenSE2::new(Key(1), Key(0), SE2::new(-1.0, 0.0, 0.0), info, ResidualConvention::G2o)).unwrap();
/// graph.set_factor_kernel(closure, Some(RobustKernel::Dcs(1.0))).unwrap();
/// assert_eq!(graph.robust_kernel_of(closure), Ok(Some(RobustKernel::Dcs(1.0))));
/// graph.remove(closure).unwrap();
/// assert_eq!(graph.len(), 2);
/// assert!(graph.remove(closure).is_err());
/// ```
#[derive(Default)]
pub struct FactorGraph {
    blocks: Vec<TypedBlock>,
    /// The block of every factor id.
    locations: HashMap<FactorId, usize>,
    next_id: u64,
    /// The kernel of every factor that has no setting of its own or of its type.
    default_kernel: Option<RobustKernel>,
    /// Per-type settings in the order they were made (a later one wins).
    type_kernels: Vec<(TypeSelector, Option<RobustKernel>)>,
}

impl FactorGraph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a factor to the block of its type (creating the block on first use); returns its id.
    ///
    /// The factor's information must be finite, symmetric and positive definite
    /// ([`check_information`]); otherwise [`GraphError::InvalidInformation`] names the factor
    /// and the graph is unchanged.
    ///
    /// ```
    /// use tether::factors::{PriorSE2, ResidualConvention};
    /// use tether::geometry::SE2;
    /// use tether::graph::{FactorGraph, GraphError, InformationProblem, Key};
    /// use nalgebra::Matrix3;
    ///
    /// let mut graph = FactorGraph::new();
    /// let indefinite = Matrix3::from_diagonal(&[100.0, 100.0, -1.0].into());
    /// let prior = PriorSE2::new(Key(0), SE2::identity(), indefinite, ResidualConvention::G2o);
    /// let err = graph.add(prior).unwrap_err();
    /// assert!(matches!(
    ///     err,
    ///     GraphError::InvalidInformation { problem: InformationProblem::NotPositiveDefinite { pivot: 2 }, .. }
    /// ));
    /// assert!(graph.is_empty());
    /// ```
    pub fn add<F: Factor>(&mut self, factor: F) -> Result<FactorId, GraphError> {
        check_information(factor.information(), factor.residual_dim()).map_err(|problem| {
            GraphError::InvalidInformation {
                factor_type: factor.type_name(),
                keys: factor.keys().to_vec(),
                problem,
            }
        })?;
        let choice = match factor.robust_kernel() {
            Some(kernel) => KernelChoice::Set(Some(kernel)),
            None => KernelChoice::Inherit,
        };
        Ok(self.add_with_choice(factor, choice))
    }

    /// Moves every factor of `other` into this graph, each with a new id and its own kernel
    /// setting (type-level settings of `other` are not carried over: this graph's apply).
    /// Returns the new ids in the order of `other`'s ids (the order its factors were added).
    ///
    /// ```
    /// use tether::factors::{BetweenSE2, ResidualConvention};
    /// use tether::geometry::SE2;
    /// use tether::graph::{FactorGraph, Key};
    /// use nalgebra::Matrix3;
    ///
    /// let odometry = |i: u64| {
    ///     let z = SE2::new(1.0, 0.0, 0.0);
    ///     BetweenSE2::new(Key(i), Key(i + 1), z, Matrix3::identity(), ResidualConvention::G2o)
    /// };
    /// let mut graph = FactorGraph::new();
    /// graph.add(odometry(0)).unwrap();
    /// let mut more = FactorGraph::new();
    /// more.add(odometry(1)).unwrap();
    /// more.add(odometry(2)).unwrap();
    /// let ids = graph.append(more);
    /// assert_eq!(graph.len(), 3);
    /// assert_eq!(graph.get(ids[1]).unwrap().keys(), &[Key(2), Key(3)]);
    /// ```
    pub fn append(&mut self, other: FactorGraph) -> Vec<FactorId> {
        let mut pairs: Vec<(FactorId, FactorId)> = other
            .blocks
            .into_iter()
            .flat_map(|b| b.block.move_into(self))
            .collect();
        pairs.sort_unstable_by_key(|&(old, _)| old);
        pairs.into_iter().map(|(_, new)| new).collect()
    }

    fn add_with_choice<F: Factor>(&mut self, factor: F, choice: KernelChoice) -> FactorId {
        let type_id = TypeId::of::<F>();
        let pos = match self.blocks.iter().position(|b| b.type_id == type_id) {
            Some(p) => p,
            None => {
                self.blocks.push(TypedBlock {
                    type_id,
                    block: Box::new(Block::<F> {
                        name: factor.type_name(),
                        factors: Vec::new(),
                        ids: Vec::new(),
                        kernels: Vec::new(),
                    }),
                });
                self.blocks.len() - 1
            }
        };
        let id = FactorId(self.next_id);
        self.next_id += 1;
        let block = self.blocks[pos]
            .block
            .as_any_mut()
            .downcast_mut::<Block<F>>()
            .expect("block type matches its TypeId");
        block.kernels.push(choice);
        block.factors.push(factor);
        block.ids.push(id);
        self.locations.insert(id, pos);
        id
    }

    /// Where factor `id` is: (block, index in the block).
    fn locate(&self, id: FactorId) -> Result<(usize, usize), GraphError> {
        let &b = self
            .locations
            .get(&id)
            .ok_or(GraphError::UnknownFactor(id))?;
        let i = self.blocks[b]
            .block
            .ids()
            .binary_search(&id)
            .map_err(|_| GraphError::UnknownFactor(id))?;
        Ok((b, i))
    }

    /// Takes factor `id` out of the graph. The factors keep their order, so the graph is the
    /// one built without it. An unknown id is an error and leaves the graph unchanged.
    pub fn remove(&mut self, id: FactorId) -> Result<(), GraphError> {
        let (b, i) = self.locate(id)?;
        self.blocks[b].block.remove(i);
        self.locations.remove(&id);
        Ok(())
    }

    /// Removes variable `key` from `values` together with every factor that names it; returns
    /// the removed factors' ids. An unknown key is an error and changes nothing.
    pub fn remove_variable(
        &mut self,
        values: &mut Values,
        key: Key,
    ) -> Result<Vec<FactorId>, GraphError> {
        if !values.contains(key) {
            return Err(GraphError::UnknownVariable(key));
        }
        let ids: Vec<FactorId> = self
            .iter()
            .filter(|(_, f)| f.keys().contains(&key))
            .map(|(id, _)| id)
            .collect();
        for &id in &ids {
            self.remove(id).expect("the id was just listed");
        }
        values.remove(key);
        Ok(ids)
    }

    /// The factor with this id.
    pub fn get(&self, id: FactorId) -> Option<&dyn Factor> {
        let (b, i) = self.locate(id).ok()?;
        Some(self.blocks[b].block.factor(i))
    }

    /// Whether factor `id` is in the graph.
    pub fn contains(&self, id: FactorId) -> bool {
        self.locations.contains_key(&id)
    }

    /// The ids and factors of type `F`, in the order the solver sees them.
    pub fn of_type<F: Factor>(&self) -> impl Iterator<Item = (FactorId, &F)> {
        let type_id = TypeId::of::<F>();
        self.blocks
            .iter()
            .filter(move |b| b.type_id == type_id)
            .flat_map(|b| {
                let factors = b
                    .block
                    .as_any()
                    .downcast_ref::<Vec<F>>()
                    .expect("block type matches its TypeId");
                b.block.ids().iter().copied().zip(factors.iter())
            })
    }

    /// Gives factor `id` its own kernel (`None`: none, whatever its type's setting), which
    /// wins over the type's and the graph's settings.
    pub fn set_factor_kernel(
        &mut self,
        id: FactorId,
        kernel: Option<RobustKernel>,
    ) -> Result<(), GraphError> {
        let (b, i) = self.locate(id)?;
        self.blocks[b]
            .block
            .set_factor_kernel(i, KernelChoice::Set(kernel));
        Ok(())
    }

    /// Applies `kernel` to the factors of type `F` that have no kernel of their own, now and
    /// added later; returns whether the graph has such a factor now.
    pub fn set_robust_kernel<F: Factor>(&mut self, kernel: Option<RobustKernel>) -> bool {
        let type_id = TypeId::of::<F>();
        self.type_kernels.push((TypeSelector::Id(type_id), kernel));
        self.blocks.iter().any(|b| b.type_id == type_id)
    }

    /// [`FactorGraph::set_robust_kernel`] for the type named `type_name` (as
    /// [`FactorBlock::type_name`] and the summary's kinds name it); returns whether the graph
    /// has such a factor now.
    pub fn set_robust_kernel_by_name(
        &mut self,
        type_name: &str,
        kernel: Option<RobustKernel>,
    ) -> bool {
        self.type_kernels
            .push((TypeSelector::Name(type_name.to_owned()), kernel));
        self.blocks.iter().any(|b| b.block.type_name() == type_name)
    }

    /// Applies `kernel` to every factor, now and added later, dropping the per-type settings;
    /// a factor's own kernel ([`FactorGraph::set_factor_kernel`]) still wins.
    pub fn set_robust_kernel_all(&mut self, kernel: Option<RobustKernel>) {
        self.type_kernels.clear();
        self.default_kernel = kernel;
    }

    /// The kernel of block `b`'s type: the last per-type setting that names it, else the
    /// graph's default.
    fn type_kernel(&self, b: &TypedBlock) -> Option<RobustKernel> {
        self.type_kernels
            .iter()
            .rev()
            .find(|(selector, _)| match selector {
                TypeSelector::Id(t) => *t == b.type_id,
                TypeSelector::Name(n) => n == b.block.type_name(),
            })
            .map_or(self.default_kernel, |(_, k)| *k)
    }

    /// The kernel factor `id` is solved with.
    pub fn robust_kernel_of(&self, id: FactorId) -> Result<Option<RobustKernel>, GraphError> {
        let (b, i) = self.locate(id)?;
        let block = &self.blocks[b];
        Ok(block.block.robust_kernel(i, self.type_kernel(block)))
    }

    /// The kernel of every factor, in the order of [`FactorGraph::factors`].
    pub fn robust_kernels(&self) -> impl Iterator<Item = Option<RobustKernel>> + '_ {
        self.blocks.iter().flat_map(move |b| {
            let type_kernel = self.type_kernel(b);
            (0..b.block.len()).map(move |i| b.block.robust_kernel(i, type_kernel))
        })
    }

    /// The names of the factor types in the graph, in block order.
    pub fn type_names(&self) -> Vec<&'static str> {
        self.blocks.iter().map(|b| b.block.type_name()).collect()
    }

    /// The blocks, one per factor type, in the order the solver evaluates them.
    pub fn blocks(&self) -> impl Iterator<Item = &dyn FactorBlock> {
        self.blocks.iter().map(|b| b.block.as_block())
    }

    /// Total number of factors.
    pub fn len(&self) -> usize {
        self.blocks().map(|b| b.len()).sum()
    }

    /// Whether the graph has no factor.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every factor, block after block (the order the solver uses).
    pub fn factors(&self) -> impl Iterator<Item = &dyn Factor> {
        self.blocks()
            .flat_map(|b| (0..b.len()).map(move |i| b.factor(i)))
    }

    /// Every factor with its id, in the order of [`FactorGraph::factors`].
    pub fn iter(&self) -> impl Iterator<Item = (FactorId, &dyn Factor)> {
        self.blocks()
            .flat_map(|b| (0..b.len()).map(move |i| (b.ids()[i], b.factor(i))))
    }

    /// The id of every factor, in the order of [`FactorGraph::factors`].
    pub fn ids(&self) -> impl Iterator<Item = FactorId> + '_ {
        self.blocks().flat_map(|b| b.ids().iter().copied())
    }
}

impl FactorGraph {
    /// `Σ rᵀ Ω r` at `values` (keys looked up by hash: for reports, not the hot path).
    pub fn chi2(&self, values: &Values) -> Result<f64, FactorError> {
        let mut total = 0.0;
        let (mut vars, mut r) = (Vec::new(), Vec::new());
        for f in self.factors() {
            total += squared_error_at(f, values, &mut vars, &mut r)?;
        }
        Ok(total)
    }

    /// `Σ ρ(rᵀ Ω r)` at `values`, each factor under its robust kernel (its plain squared error
    /// without one): the objective a robust solve minimises, for reports beside [`chi2`](Self::chi2).
    ///
    /// ```
    /// use nalgebra::Matrix3;
    /// use tether::factors::{PriorSE2, ResidualConvention::Lie};
    /// use tether::geometry::SE2;
    /// use tether::graph::{FactorGraph, Key, RobustKernel, Values, Variable};
    ///
    /// let mut graph = FactorGraph::new();
    /// let prior = PriorSE2::new(Key(0), SE2::identity(), Matrix3::identity(), Lie);
    /// let id = graph.add(prior).unwrap();
    /// let mut values = Values::new();
    /// values.insert(Key(0), Variable::Pose2(SE2::new(0.0, 0.0, 0.5)));
    /// assert!((graph.chi2(&values).unwrap() - 0.25).abs() < 1e-12);
    /// graph.set_factor_kernel(id, Some(RobustKernel::Weighted(0.5))).unwrap();
    /// assert!((graph.robust_cost(&values).unwrap() - 0.125).abs() < 1e-12);
    /// ```
    pub fn robust_cost(&self, values: &Values) -> Result<f64, FactorError> {
        let mut total = 0.0;
        let (mut vars, mut r) = (Vec::new(), Vec::new());
        for (f, kernel) in self.factors().zip(self.robust_kernels()) {
            let s = squared_error_at(f, values, &mut vars, &mut r)?;
            total += kernel.map_or(s, |k| k.evaluate(s).0);
        }
        Ok(total)
    }

    /// Every factor's squared error `rᵀ Ω r` and robust weight `ρ′` at `values`, in the order
    /// of [`FactorGraph::factors`] (to find the factors a solve down-weighted).
    pub fn factor_errors(&self, values: &Values) -> Result<Vec<FactorResidual>, FactorError> {
        let mut out = Vec::with_capacity(self.len());
        let mut vars = Vec::new();
        let mut r = Vec::new();
        for ((id, f), kernel) in self.iter().zip(self.robust_kernels()) {
            let s = squared_error_at(f, values, &mut vars, &mut r)?;
            let kind = self.blocks[self.locations[&id]].block.type_name();
            out.push(FactorResidual {
                id,
                kind,
                squared_error: s,
                weight: kernel.map_or(1.0, |k| k.evaluate(s).1),
            });
        }
        Ok(out)
    }
}

/// `rᵀ Ω r` of `factor` at `values` (`vars` and `r` are scratch, reused between calls).
pub fn squared_error_at<F: Factor + ?Sized>(
    factor: &F,
    values: &Values,
    vars: &mut Vec<Variable>,
    r: &mut Vec<f64>,
) -> Result<f64, FactorError> {
    vars.clear();
    for k in factor.keys() {
        vars.push(
            *values
                .get(*k)
                .ok_or(FactorError::MissingVariable { key: *k })?,
        );
    }
    r.resize(factor.residual_dim(), 0.0);
    factor.residual(vars, r)?;
    Ok(squared_error(r, factor.information()))
}
