//! Why the linear algebra failed: one error type every room of `linear/` reports with.

use thiserror::Error;

/// Why a factorisation failed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinearError {
    /// `column` is the scalar unknown (in the normal equations' order) whose pivot failed.
    /// A pivot was not positive: `H` is not positive definite there (column in the original order).
    #[error("the system matrix is not positive definite (pivot at scalar column {column})")]
    NotPositiveDefinite {
        /// The scalar unknown, in the original order.
        column: usize,
    },
    /// faer's ordering or symbolic factorisation failed (an index overflow or an allocation).
    #[error("symbolic analysis failed: {0}")]
    Symbolic(faer::sparse::FaerError),
    /// METIS indexes with 32 bits: a graph beyond that cannot be ordered by it.
    #[error("a graph of {nodes} nodes is too large for METIS's 32-bit indices")]
    TooLargeForMetis {
        /// The block graph's node count.
        nodes: usize,
    },
    /// `METIS_NodeND` returned an error status.
    #[error("METIS_NodeND failed with status {status}")]
    Metis {
        /// METIS's `rstatus_et` code.
        status: i32,
    },
    /// A marginal was asked of a variable held fixed (it has none).
    #[error("variable {variable} is fixed: it has no marginal")]
    FixedVariable {
        /// The variable's index in the normal equations.
        variable: usize,
    },
    /// The factor's values would not fit in the memory available: found after the symbolic
    /// analysis, before they are allocated.
    #[error(
        "the Cholesky factor needs {factor_bytes} bytes ({:.2} GiB; {entries} entries), more than the {available_bytes} bytes ({:.2} GiB) available",
        *factor_bytes as f64 / GIB,
        *available_bytes as f64 / GIB
    )]
    FactorTooLarge {
        /// Entries of the factor.
        entries: usize,
        /// Its values' size.
        factor_bytes: u64,
        /// The limit set ([`SparseCholesky::set_memory_limit`](super::SparseCholesky::set_memory_limit)), or the machine's available
        /// memory.
        available_bytes: u64,
    },
}

/// Bytes in a GiB.
const GIB: f64 = (1u64 << 30) as f64;
