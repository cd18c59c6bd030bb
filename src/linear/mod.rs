//! The linear algebra of one Gauss-Newton step: the block-sparse normal equations
//! `H δ = −g` with a pattern fixed once per problem, faer's sparse Cholesky with the
//! symbolic analysis (block AMD or nested dissection ordering) done once and a numeric
//! refactorisation per step, and the Schur elimination of landmarks in front of it.

mod assembly;
mod block_cholesky;
mod cholesky;
mod compressed_lists;
mod dense_normal;
mod error;
mod marginals;
mod normal_equations;
mod ordering;
mod schur;
mod small_inverse;
mod solver;
mod supernodal;
mod threads;
mod vectorize;

pub use assembly::AssemblyPlan;
pub use cholesky::{BLOCK_MAX_FLOPS_PER_ENTRY_PER_DIM, Factorisation, SparseCholesky};
pub use dense_normal::factor_normal;
pub use error::LinearError;
pub use marginals::{SelectedInverse, marginal_blocks};
pub use normal_equations::{EliminatedBlock, NormalEquations};
pub(crate) use ordering::amd_order;
pub use ordering::{ND_FLOP_RATIO, ND_MIN_BLOCKS, Ordering, OrderingCandidate, OrderingMemory};
pub(crate) use schur::choose_eliminated;
pub use schur::{SchurComplement, SchurReport};
pub use solver::{Elimination, LinearSolver};
pub(crate) use threads::join;
pub use threads::{available_cores, limit_threads};
