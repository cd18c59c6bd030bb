//! The factor-graph vocabulary: [`Key`], [`Values`], the [`Factor`] trait and [`FactorGraph`].

mod autodiff;
mod factor;
mod factor_graph;
mod information;
mod key;
mod robust;
mod typed;
mod values;

pub use autodiff::{AutoDiffResidual, Dual, MAX_DERIVATIVES, Measured, Real, rotate};
pub use factor::{
    Factor, FactorError, JacobianCheck, check_jacobians, numeric_jacobian, squared_error,
};
pub use factor_graph::{
    FactorBlock, FactorGraph, FactorId, FactorResidual, GraphError, squared_error_at,
};
pub use information::{InformationProblem, check_information, diagonal_information};
pub use key::{Key, KeyError, MAX_SYMBOL_INDEX};
pub use robust::{ParseKernelError, RobustKernel};
pub use typed::{Kind, Kinds, Pose2Of, Pose3Of, Typed, TypedResidual, VectorOf};
pub use values::{MAX_VECTOR_DIM, ValueError, Values, Variable, VariableKind, VectorValue};
