//! Why a solve (or a marginal) could not be computed.

use thiserror::Error;

use crate::graph::{FactorError, Key};
use crate::linear::LinearError;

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
    /// [`Solver::solve`](super::Solver::solve) on a graph of another structure.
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
