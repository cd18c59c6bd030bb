//! The factor-graph vocabulary: [`Key`], [`Values`], the [`Factor`] trait and [`FactorGraph`].

mod factor;
mod factor_graph;
mod values;

pub use factor::{Factor, FactorError, JacobianCheck, check_jacobians, numeric_jacobian};
pub use factor_graph::{FactorBlock, FactorGraph};
pub use values::{Key, Values, Variable, VariableKind};
