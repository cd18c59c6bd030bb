//! The linear solver of a Gauss-Newton step: a sparse Cholesky of the whole system, or of the
//! pose system left after eliminating the landmarks ([`SchurComplement`]), chosen once per
//! problem.

use serde::{Deserialize, Serialize};

use super::cholesky::{Factorisation, SparseCholesky};
use super::error::LinearError;
use super::normal_equations::NormalEquations;
use super::ordering::{Ordering, OrderingCandidate, OrderingMemory};
use super::schur::{SchurComplement, SchurReport};

/// Whether to eliminate landmarks (point variables) before factoring.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Elimination {
    /// Eliminate when the symbolic analysis says it is cheaper than the full factorisation.
    #[default]
    Auto,
    /// Always factor the full system.
    Off,
    /// Eliminate whenever there are landmarks to eliminate.
    On,
}

// One per solve, never in a collection: the size difference of the variants costs nothing.
/// The linear solver of one problem: the full system, or the Schur complement.
#[allow(clippy::large_enum_variant)]
pub enum LinearSolver {
    /// Sparse Cholesky of the full system.
    Cholesky(SparseCholesky),
    /// Landmarks eliminated first.
    Schur(SchurComplement),
}

impl LinearSolver {
    /// Symbolic analysis of `ne`'s pattern: the Schur complement when `ne` stores eliminated
    /// variables ([`NormalEquations::with_eliminated`]), the full factorisation otherwise
    /// (its order remembered in, or taken from, `memory`).
    pub fn analyse(
        ne: &NormalEquations,
        ordering: Ordering,
        factorisation: Factorisation,
        memory: Option<&OrderingMemory>,
    ) -> Result<Self, LinearError> {
        match SchurComplement::analyse(ne)? {
            Some(schur) => Ok(Self::Schur(schur)),
            None => SparseCholesky::analyse_ordered(ne, ordering, factorisation, memory)
                .map(Self::Cholesky),
        }
    }

    /// With [`Elimination::Auto`], whether eliminating the `eliminable` variables of the full
    /// system `ne` may beat this full factorisation: false when the reduction's products alone
    /// ([`SchurComplement::reduction_flops_bound`]) cost more than it, so that the reduction
    /// is not even planned.
    pub fn elimination_may_pay(&self, ne: &NormalEquations, eliminable: &[bool]) -> bool {
        let any = (0..eliminable.len()).any(|v| eliminable[v] && ne.offset(v).is_some());
        any && SchurComplement::reduction_flops_bound(ne, eliminable) < self.cost_estimate()
    }

    /// A flop estimate of one factorisation ([`SparseCholesky::flop_estimate`],
    /// [`SchurComplement::cost_estimate`]), to choose between the two.
    pub fn cost_estimate(&self) -> f64 {
        match self {
            Self::Cholesky(c) => c.flop_estimate(),
            Self::Schur(s) => s.cost_estimate(),
        }
    }

    /// Factorises on `threads` threads ([`SparseCholesky::set_threads`]).
    pub fn set_threads(&mut self, threads: usize) {
        match self {
            Self::Cholesky(c) => c.set_threads(threads),
            Self::Schur(s) => s.set_threads(threads),
        }
    }

    /// Refuses factors larger than `bytes` ([`SparseCholesky::set_memory_limit`]).
    pub fn set_memory_limit(&mut self, bytes: Option<u64>) {
        match self {
            Self::Cholesky(c) => c.set_memory_limit(bytes),
            Self::Schur(s) => s.set_memory_limit(bytes),
        }
    }

    /// Numeric factorisation of the current values of `ne`'s Hessian.
    pub fn factorize(&mut self, ne: &NormalEquations) -> Result<(), LinearError> {
        match self {
            Self::Cholesky(c) => c.factorize(ne),
            Self::Schur(s) => s.factorize(ne),
        }
    }

    /// Solves `H x = b` in place with the last factorisation of `ne`.
    pub fn solve_in_place(&mut self, ne: &NormalEquations, rhs: &mut [f64]) {
        match self {
            Self::Cholesky(c) => c.solve_in_place(rhs),
            Self::Schur(s) => s.solve_in_place(ne, rhs),
        }
    }

    /// Entries stored in the Cholesky factor (of the reduced system under elimination).
    pub fn factor_len(&self) -> usize {
        match self {
            Self::Cholesky(c) => c.factor_len(),
            Self::Schur(s) => s.factor_len(),
        }
    }

    /// The ordering of the full factorisation and the candidates' factor entries and flops
    /// (`None` under elimination: the summary's Schur report describes the reduced system).
    pub fn ordering(&self) -> Option<(Ordering, &[OrderingCandidate])> {
        match self {
            Self::Cholesky(c) => Some((c.ordering(), c.ordering_candidates())),
            Self::Schur(_) => None,
        }
    }

    /// Whether the (reduced) system's factor is computed by blocks
    /// ([`SparseCholesky::is_blockwise`]).
    pub fn is_blockwise(&self) -> bool {
        match self {
            Self::Cholesky(c) => c.is_blockwise(),
            Self::Schur(s) => s.is_blockwise(),
        }
    }

    /// What was eliminated, if anything.
    pub fn schur_report(&self) -> Option<SchurReport> {
        match self {
            Self::Cholesky(_) => None,
            Self::Schur(s) => Some(s.report()),
        }
    }
}
