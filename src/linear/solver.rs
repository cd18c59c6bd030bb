//! The linear solver of a Gauss-Newton step: a sparse Cholesky of the whole system, or of the
//! pose system left after eliminating the landmarks ([`SchurComplement`]), chosen once per
//! problem.

use serde::{Deserialize, Serialize};

use super::cholesky::{Factorisation, LinearError, SparseCholesky};
use super::normal_equations::NormalEquations;
use super::ordering::{Ordering, OrderingCandidate};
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
    /// Symbolic analysis of `ne`'s pattern; `eliminable[v]` marks the variables (landmarks)
    /// that may be eliminated. With [`Elimination::Auto`] both factorisations are analysed and
    /// the one with the smaller flop estimate (factorisation, plus the reduction's products) is
    /// kept; the reduction is not even planned when its products alone cost more.
    pub fn analyse(
        ne: &NormalEquations,
        eliminable: &[bool],
        elimination: Elimination,
        ordering: Ordering,
        factorisation: Factorisation,
    ) -> Result<Self, LinearError> {
        let full =
            || SparseCholesky::analyse_ordered(ne, ordering, factorisation).map(Self::Cholesky);
        let any_eliminable = (0..eliminable.len()).any(|v| eliminable[v] && ne.offset(v).is_some());
        if !any_eliminable {
            return full();
        }
        match elimination {
            Elimination::Off => full(),
            Elimination::On => match SchurComplement::analyse(ne, eliminable)? {
                Some(schur) => Ok(Self::Schur(schur)),
                None => full(),
            },
            Elimination::Auto => {
                let direct = SparseCholesky::analyse_ordered(ne, ordering, factorisation)?;
                // Skip planning the reduction when its writes alone outweigh the full factor.
                if SchurComplement::reduction_flops_bound(ne, eliminable) >= direct.flop_estimate()
                {
                    return Ok(Self::Cholesky(direct));
                }
                Ok(match SchurComplement::analyse(ne, eliminable)? {
                    Some(schur) if schur.cost_estimate() < direct.flop_estimate() => {
                        Self::Schur(schur)
                    }
                    _ => Self::Cholesky(direct),
                })
            }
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

    /// Solves `H x = b` in place with the last factorisation.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) {
        match self {
            Self::Cholesky(c) => c.solve_in_place(rhs),
            Self::Schur(s) => s.solve_in_place(rhs),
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
