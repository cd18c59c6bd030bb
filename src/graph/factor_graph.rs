//! [`FactorGraph`]: factors stored in homogeneous blocks, one block per factor type.
//!
//! Each block is a `Vec<F>` behind one trait object, so evaluating a block is a tight,
//! monomorphised loop over `F::linearize` rather than a virtual call per factor.

use std::any::{Any, TypeId};

use super::factor::{Factor, FactorError, squared_error};
use super::robust::RobustKernel;
use super::values::{Values, Variable};

/// A homogeneous block of factors, evaluated as a whole.
pub trait FactorBlock: Send + Sync {
    /// Short name of the factor type, for reports.
    fn type_name(&self) -> &'static str;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn factor(&self, i: usize) -> &dyn Factor;
    fn as_any_mut(&mut self) -> &mut dyn Any;
    /// The robust kernel applied to every factor of the block (none: plain least squares).
    fn robust_kernel(&self) -> Option<RobustKernel>;
    fn set_robust_kernel(&mut self, kernel: Option<RobustKernel>);

    /// Linearises every factor in order. `var_indices` holds, factor after factor, the dense
    /// indices into `variables` of each factor's keys; `residuals` and `jacobians` receive
    /// the factors' outputs back to back. On failure, returns the index of the factor.
    fn linearize_all(
        &self,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)>;

    /// Evaluates only the residuals, with the same layout as [`FactorBlock::linearize_all`].
    fn residual_all(
        &self,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)>;
}

struct Block<F: Factor> {
    factors: Vec<F>,
    kernel: Option<RobustKernel>,
}

fn gather<'a>(
    variables: &[Variable],
    indices: &[usize],
    scratch: &'a mut Vec<Variable>,
) -> &'a [Variable] {
    scratch.clear();
    scratch.extend(indices.iter().map(|&i| variables[i]));
    scratch
}

impl<F: Factor> FactorBlock for Block<F> {
    fn type_name(&self) -> &'static str {
        let full = std::any::type_name::<F>();
        full.rsplit("::").next().unwrap_or(full)
    }

    fn len(&self) -> usize {
        self.factors.len()
    }

    fn factor(&self, i: usize) -> &dyn Factor {
        &self.factors[i]
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        &mut self.factors
    }

    fn robust_kernel(&self) -> Option<RobustKernel> {
        self.kernel
    }

    fn set_robust_kernel(&mut self, kernel: Option<RobustKernel>) {
        self.kernel = kernel;
    }

    fn linearize_all(
        &self,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)> {
        let (mut vi, mut ri, mut ji) = (0, 0, 0);
        for (i, f) in self.factors.iter().enumerate() {
            let arity = f.keys().len();
            let vars = gather(variables, &var_indices[vi..vi + arity], scratch);
            let d = f.residual_dim();
            let cols: usize = vars.iter().map(Variable::dim).sum();
            f.linearize(
                vars,
                &mut residuals[ri..ri + d],
                &mut jacobians[ji..ji + d * cols],
            )
            .map_err(|e| (i, e))?;
            vi += arity;
            ri += d;
            ji += d * cols;
        }
        Ok(())
    }

    fn residual_all(
        &self,
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)> {
        let (mut vi, mut ri) = (0, 0);
        for (i, f) in self.factors.iter().enumerate() {
            let arity = f.keys().len();
            let vars = gather(variables, &var_indices[vi..vi + arity], scratch);
            let d = f.residual_dim();
            f.residual(vars, &mut residuals[ri..ri + d])
                .map_err(|e| (i, e))?;
            vi += arity;
            ri += d;
        }
        Ok(())
    }
}

/// A nonlinear factor graph: the sum of its factors' costs is the objective.
#[derive(Default)]
pub struct FactorGraph {
    blocks: Vec<(TypeId, Box<dyn FactorBlock>)>,
}

impl FactorGraph {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a factor to the block of its type (creating the block on first use).
    pub fn add<F: Factor>(&mut self, factor: F) {
        let id = TypeId::of::<F>();
        let pos = match self.blocks.iter().position(|(t, _)| *t == id) {
            Some(p) => p,
            None => {
                self.blocks.push((
                    id,
                    Box::new(Block::<F> {
                        factors: Vec::new(),
                        kernel: None,
                    }),
                ));
                self.blocks.len() - 1
            }
        };
        let vec = self.blocks[pos]
            .1
            .as_any_mut()
            .downcast_mut::<Vec<F>>()
            .expect("block type matches its TypeId");
        vec.push(factor);
    }

    /// Applies `kernel` to every factor of type `F`; returns false if the graph has none.
    pub fn set_robust_kernel<F: Factor>(&mut self, kernel: Option<RobustKernel>) -> bool {
        let id = TypeId::of::<F>();
        match self.blocks.iter_mut().find(|(t, _)| *t == id) {
            Some((_, block)) => {
                block.set_robust_kernel(kernel);
                true
            }
            None => false,
        }
    }

    /// Applies `kernel` to every factor whose type is named `type_name` (as
    /// [`FactorBlock::type_name`] and the summary's kinds name it); false if there is none.
    pub fn set_robust_kernel_by_name(
        &mut self,
        type_name: &str,
        kernel: Option<RobustKernel>,
    ) -> bool {
        let mut found = false;
        for (_, block) in &mut self.blocks {
            if block.type_name() == type_name {
                block.set_robust_kernel(kernel);
                found = true;
            }
        }
        found
    }

    /// The names of the factor types in the graph, in block order.
    pub fn type_names(&self) -> Vec<&'static str> {
        self.blocks.iter().map(|(_, b)| b.type_name()).collect()
    }

    /// Applies `kernel` to every factor of the graph.
    pub fn set_robust_kernel_all(&mut self, kernel: Option<RobustKernel>) {
        for (_, block) in &mut self.blocks {
            block.set_robust_kernel(kernel);
        }
    }

    pub fn blocks(&self) -> impl Iterator<Item = &dyn FactorBlock> {
        self.blocks.iter().map(|(_, b)| b.as_ref())
    }

    /// Total number of factors.
    pub fn len(&self) -> usize {
        self.blocks().map(|b| b.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every factor, block after block (the order the solver uses).
    pub fn factors(&self) -> impl Iterator<Item = &dyn Factor> {
        self.blocks()
            .flat_map(|b| (0..b.len()).map(move |i| b.factor(i)))
    }
}

impl FactorGraph {
    /// `Σ rᵀ Ω r` at `values` (keys looked up by hash: for reports, not the hot path).
    pub fn chi2(&self, values: &Values) -> Result<f64, FactorError> {
        let mut total = 0.0;
        let mut vars = Vec::new();
        let mut r = Vec::new();
        for f in self.factors() {
            vars.clear();
            for k in f.keys() {
                vars.push(
                    *values
                        .get(*k)
                        .ok_or(FactorError::MissingVariable { key: *k })?,
                );
            }
            let d = f.residual_dim();
            r.resize(d, 0.0);
            f.residual(&vars, &mut r)?;
            total += squared_error(&r, f.information());
        }
        Ok(total)
    }
}
