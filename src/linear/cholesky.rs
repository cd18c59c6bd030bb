//! The sparse Cholesky `P H Pᵀ = L Lᵀ` with the symbolic analysis done once: by variable
//! blocks where `L` is sparse ([`super::block_cholesky`]), else on faer's supernodal structure
//! with tether's numeric factorisation ([`super::supernodal`]; faer's simplicial one where
//! faer finds no supernodes worth it).
//!
//! The fill-reducing ordering is computed on the *block* graph (one node per free variable),
//! expanded to scalars: a smaller graph than the scalar one and blocks kept contiguous
//! ([`super::ordering`]).

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::{Conj, MatMut, Par, Side, Spec};

use super::block_cholesky::BlockCholesky;
use super::error::LinearError;
use super::normal_equations::NormalEquations;
use super::ordering::{
    BlockOrder, ND_FLOP_RATIO, ND_MIN_BLOCKS, Ordering, OrderingCandidate, OrderingMemory,
    block_order, candidate_orders, remembered_choice,
};
use super::supernodal::SupernodalNumeric;

/// Factors smaller than this (64 MiB) are allocated without reading the available memory.
const UNCHECKED_BYTES: u64 = 64 << 20;

/// The memory the kernel says a new allocation can get (`MemAvailable` of `/proc/meminfo`);
/// `None` where that cannot be read (then nothing is checked).
fn available_memory_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// A sparse Cholesky factorisation whose symbolic part is reused for every refactorisation.
pub struct SparseCholesky {
    ordering: Ordering,
    candidates: Vec<OrderingCandidate>,
    factor: Factor,
    /// Refuse to allocate a factor larger than this (bytes); `None`: the available memory.
    memory_limit: Option<u64>,
}

/// The factor's storage and numeric algorithm, chosen by [`SparseCholesky::analyse_with`].
// One per solve: the size difference of the variants costs nothing.
#[allow(clippy::large_enum_variant)]
enum Factor {
    /// faer's simplicial or supernodal structure, for factors with dense parts.
    Faer {
        symbolic: SymbolicCholesky<usize>,
        /// The fill-reducing order: pivot k eliminates scalar unknown `forward[k]`.
        forward: Vec<usize>,
        /// tether's numeric factorisation on faer's supernodal structure (`None`: faer's
        /// simplicial one, or an index beyond the plan's 32 bits).
        numeric: Option<SupernodalNumeric>,
        l_values: Vec<f64>,
        mem: MemBuffer,
        par: Par,
        factored: bool,
    },
    /// The block left-looking factor, for sparse ones ([`BLOCK_MAX_FLOPS_PER_ENTRY_PER_DIM`]).
    Blocks(BlockCholesky),
}

/// Which numeric factorisation the sparse Cholesky runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Factorisation {
    /// By blocks where the factor is sparse ([`BLOCK_MAX_FLOPS_PER_ENTRY_PER_DIM`]), faer's
    /// otherwise.
    #[default]
    Auto,
    /// Always the left-looking factorisation by variable blocks.
    Blocks,
    /// Always faer's structure (simplicial or supernodal, as faer chooses; the supernodal one
    /// factored by tether's `linear/supernodal.rs`).
    Faer,
}

/// Factors needing fewer flops per stored entry than this times the variables' mean dimension
/// (at most 3) use the block factorisation (the left-looking Cholesky by variable blocks);
/// denser ones faer's, whose supernodes run dense kernels. A block update does `d³` work per index step, so the bound
/// grows with `d`. Measured with `tether optimize FILE --init none --solver gn --factorisation
/// blocks|faer` (the summary's factorisation time, two runs each, 2026-12-17): M3500
/// (3-dimensional, 35 flops per entry) 13 against 26–37 ms, slam-course intel (58) 7–11
/// against 23–25 ms, city10000 (80) 89–111 against 121–124 ms, smallGrid3D (6-dimensional,
/// 101) 4–6 against 6–7 ms; sphere2500 (258) 206–222 against 144–151 ms, torus3D (419) 7.8–8.7
/// against 4.1–4.6 s.
pub const BLOCK_MAX_FLOPS_PER_ENTRY_PER_DIM: f64 = 50.0;

/// The bound of [`BLOCK_MAX_FLOPS_PER_ENTRY_PER_DIM`] for `ne`'s variables.
fn block_max_flops_per_entry(ne: &NormalEquations) -> f64 {
    let blocks = ne.block_neighbours().count().max(1);
    BLOCK_MAX_FLOPS_PER_ENTRY_PER_DIM * (ne.dim() as f64 / blocks as f64).min(3.0)
}

impl SparseCholesky {
    /// Symbolic analysis of the pattern of `ne`'s Hessian with [`Ordering::Auto`].
    pub fn analyse(ne: &NormalEquations) -> Result<Self, LinearError> {
        Self::analyse_ordered(ne, Ordering::Auto, Factorisation::Auto, None)
    }

    /// Symbolic analysis of the pattern of `ne`'s Hessian (supernodal when it pays) under
    /// `ordering`; `Auto`, on large problems, estimates both orderings' costs from the block
    /// graph and keeps nested dissection when its factor needs under [`ND_FLOP_RATIO`] of
    /// AMD's flops ([`Ordering`]).
    /// The numeric factorisation is the one `factorisation` asks for. With a `memory`, a
    /// graph it has seen takes the order chosen then, and a new one is remembered there.
    pub fn analyse_ordered(
        ne: &NormalEquations,
        ordering: Ordering,
        factorisation: Factorisation,
        memory: Option<&OrderingMemory>,
    ) -> Result<Self, LinearError> {
        // Remembered even when small: the chordal initialisation's two systems and the solve
        // after it would otherwise each order the same graph (three AMD runs, 21M of the
        // 547M instructions of `tether optimize` on SE-Sync's manhattan).
        let small = ne.block_neighbours().count() < ND_MIN_BLOCKS;
        let (order, candidates) = remembered_choice(ne, ordering, memory, || {
            if small || ordering != Ordering::Auto {
                // Nothing to weigh: the symbolic factor below gives the one candidate.
                return Ok((block_order(ne, ordering)?, Vec::new()));
            }
            // Both block orders, their costs estimated; the kept one is analysed below.
            let [(amd, amd_cost), (nd, nd_cost)] = candidate_orders(ne)?;
            let keep = if nd_cost.flops < ND_FLOP_RATIO * amd_cost.flops {
                nd
            } else {
                amd
            };
            Ok((keep, vec![amd_cost, nd_cost]))
        })?;
        let mut cholesky = Self::analyse_with(ne, &order, factorisation)?;
        if candidates.len() > 1 {
            cholesky.candidates = candidates;
        }
        Ok(cholesky)
    }

    fn analyse_with(
        ne: &NormalEquations,
        order: &BlockOrder,
        factorisation: Factorisation,
    ) -> Result<Self, LinearError> {
        let ordering = order.ordering();
        let sparse =
            |flops: f64, entries: usize| flops < block_max_flops_per_entry(ne) * entries as f64;
        let blocks = if factorisation != Factorisation::Auto {
            (factorisation == Factorisation::Blocks)
                .then(|| BlockCholesky::analyse(ne, order.blocks()))
        } else if order.blocks().len() < ND_MIN_BLOCKS {
            // Small: the block structure costs less than an estimate of it and is exact.
            Some(BlockCholesky::analyse(ne, order.blocks()))
                .filter(|blocks| sparse(blocks.flops(), blocks.factor_entries()))
        } else {
            let estimate = order.estimate(ne)?;
            sparse(estimate.flops, estimate.factor_entries)
                .then(|| BlockCholesky::analyse(ne, order.blocks()))
        };
        let factor = if let Some(blocks) = blocks {
            Factor::Blocks(blocks)
        } else {
            let (forward, inverse) = order.scalar(ne);
            let perm = PermRef::new_checked(&forward, &inverse, forward.len());
            let symbolic = factorize_symbolic_cholesky(
                ne.hessian().symbolic(),
                Side::Lower,
                SymmetricOrdering::Custom(perm),
                CholeskySymbolicParams::default(),
            )
            .map_err(LinearError::Symbolic)?;
            let numeric = match symbolic.raw() {
                SymbolicCholeskyRaw::Supernodal(supernodal) => {
                    SupernodalNumeric::analyse(supernodal, ne.hessian().symbolic(), &inverse)
                }
                SymbolicCholeskyRaw::Simplicial(_) => None,
            };
            // The factor's values and the scratch are allocated at the first factorisation,
            // so that an analysis not kept never holds them.
            Factor::Faer {
                symbolic,
                forward,
                numeric,
                l_values: Vec::new(),
                mem: MemBuffer::new(StackReq::EMPTY),
                par: Par::Seq,
                factored: false,
            }
        };
        let mut cholesky = Self {
            candidates: Vec::new(),
            ordering,
            factor,
            memory_limit: None,
        };
        cholesky.candidates = vec![OrderingCandidate {
            ordering,
            factor_entries: cholesky.factor_len(),
            flops: cholesky.factor_flops(),
        }];
        Ok(cholesky)
    }

    /// Runs the numeric factorisation and the solves on `threads` threads (rayon; 1:
    /// sequential). The block factorisation, used on small sparse factors, stays sequential.
    pub fn set_threads(&mut self, threads: usize) {
        if let Factor::Faer {
            symbolic,
            numeric,
            l_values,
            mem,
            par,
            ..
        } = &mut self.factor
        {
            *par = if threads > 1 {
                Par::rayon(threads)
            } else {
                Par::Seq
            };
            // The scratch depends on the parallelism; the factor's values stay.
            if !l_values.is_empty() {
                *mem = faer_scratch(symbolic, *par, numeric.is_some());
            }
        }
    }

    /// Refuses, at the first factorisation, a factor whose values need more than `bytes`
    /// (`None`: the machine's available memory, where it can be read).
    pub fn set_memory_limit(&mut self, bytes: Option<u64>) {
        self.memory_limit = bytes;
    }

    /// The ordering the factor uses (never `Auto`).
    pub fn ordering(&self) -> Ordering {
        self.ordering
    }

    /// The orderings analysed, with their factors' entries and flops (two under `Auto` on large
    /// problems).
    pub fn ordering_candidates(&self) -> &[OrderingCandidate] {
        &self.candidates
    }

    /// Whether the block factorisation (the left-looking Cholesky by variable blocks of small
    /// sparse factors) was chosen over faer's.
    pub fn is_blockwise(&self) -> bool {
        matches!(self.factor, Factor::Blocks(_))
    }

    /// Fails with [`LinearError::FactorTooLarge`] when `entries` values would not fit in the
    /// memory limit (or the memory available).
    fn check_memory(&self, entries: usize) -> Result<(), LinearError> {
        let factor_bytes = (entries * std::mem::size_of::<f64>()) as u64;
        // Without a limit set, factors under UNCHECKED_BYTES are not worth asking the kernel
        // about.
        let limit = self.memory_limit.or_else(|| {
            (factor_bytes >= UNCHECKED_BYTES)
                .then(available_memory_bytes)
                .flatten()
        });
        match limit.filter(|&limit| factor_bytes > limit) {
            Some(available_bytes) => Err(LinearError::FactorTooLarge {
                entries,
                factor_bytes,
                available_bytes,
            }),
            None => Ok(()),
        }
    }

    /// Numeric factorisation of the current values of `ne`'s Hessian.
    pub fn factorize(&mut self, ne: &NormalEquations) -> Result<(), LinearError> {
        let (entries, allocated) = match &self.factor {
            Factor::Faer {
                symbolic, l_values, ..
            } => (symbolic.len_val(), l_values.len() == symbolic.len_val()),
            Factor::Blocks(blocks) => (blocks.len(), blocks.is_allocated()),
        };
        if !allocated {
            self.check_memory(entries)?;
        }
        match &mut self.factor {
            Factor::Blocks(blocks) => {
                if !allocated {
                    blocks.allocate(ne);
                }
                blocks.factorize(ne)
            }
            Factor::Faer {
                symbolic,
                forward,
                numeric,
                l_values,
                mem,
                par,
                factored,
            } => {
                *factored = false;
                if !allocated {
                    *l_values = vec![0.0; entries];
                    *mem = faer_scratch(symbolic, *par, numeric.is_some());
                }
                if let (Some(numeric), SymbolicCholeskyRaw::Supernodal(supernodal)) =
                    (numeric, symbolic.raw())
                {
                    let threads = match *par {
                        Par::Seq => 1,
                        Par::Rayon(n) => n.get(),
                    };
                    numeric
                        .factorize(supernodal, ne.hessian().val(), l_values, threads)
                        .map_err(|index| LinearError::NotPositiveDefinite {
                            column: forward[index],
                        })?;
                    *factored = true;
                    return Ok(());
                }
                symbolic
                    .factorize_numeric_llt::<f64>(
                        l_values,
                        ne.hessian().as_ref(),
                        Side::Lower,
                        LltRegularization::default(),
                        *par,
                        MemStack::new(mem),
                        Spec::default(),
                    )
                    .map_err(|e| match e {
                        faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot {
                            index,
                        } => LinearError::NotPositiveDefinite {
                            column: forward.get(index).copied().unwrap_or(index),
                        },
                    })?;
                *factored = true;
                Ok(())
            }
        }
    }

    /// Solves `H x = b` in place (`rhs` holds `b` on entry, `x` on exit).
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) {
        match &mut self.factor {
            Factor::Blocks(blocks) => blocks.solve_in_place(rhs),
            Factor::Faer {
                symbolic,
                l_values,
                mem,
                par,
                factored,
                ..
            } => {
                assert!(
                    *factored,
                    "solve_in_place called before a successful factorize"
                );
                let n = rhs.len();
                let llt = LltRef::<'_, usize, f64>::new(symbolic, l_values);
                llt.solve_in_place_with_conj(
                    Conj::No,
                    MatMut::from_column_major_slice_mut(rhs, n, 1),
                    *par,
                    MemStack::new(mem),
                );
            }
        }
    }

    /// Stored entries of the factor `L` (supernodal storage counts explicit zeros).
    pub fn factor_len(&self) -> usize {
        match &self.factor {
            Factor::Faer { symbolic, .. } => symbolic.len_val(),
            Factor::Blocks(blocks) => blocks.factor_entries(),
        }
    }

    /// A flop estimate of one numeric factorisation, `Σ_j c_j² ≈ nnz(L)² / n` (the column counts
    /// `c_j` replaced by their mean): what the choice of elimination compares.
    pub fn flop_estimate(&self) -> f64 {
        let n = match &self.factor {
            Factor::Faer { forward, .. } => forward.len(),
            Factor::Blocks(blocks) => blocks.unknowns(),
        };
        (self.factor_len() as f64).powi(2) / n.max(1) as f64
    }

    /// The flops of one numeric factorisation from the factor's structure, `Σ_j c_j²` over its
    /// columns' entry counts `c_j`: what the choice of ordering compares (two factors of the
    /// same size can differ several times in cost).
    pub fn factor_flops(&self) -> f64 {
        let square = |c: usize| (c as f64).powi(2);
        let symbolic = match &self.factor {
            Factor::Faer { symbolic, .. } => symbolic,
            Factor::Blocks(blocks) => return blocks.flops(),
        };
        match symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                s.col_ptr().windows(2).map(|w| square(w[1] - w[0])).sum()
            }
            SymbolicCholeskyRaw::Supernodal(s) => (0..s.n_supernodes())
                .map(|k| {
                    let width = s.supernode_end()[k] - s.supernode_begin()[k];
                    let below = s.supernode(k).pattern().len();
                    (0..width).map(|j| square(width - j + below)).sum::<f64>()
                })
                .sum(),
        }
    }
}

/// The workspace of one of faer's factorisations and of a solve at parallelism `par`.
/// With tether's numeric factorisation (`own_numeric`) only the solve's: faer's numeric one
/// holds a permuted copy of `H`, values and row indices (16 bytes per entry: about 300 MB for
/// the 18.4 M entries of the 1e6-pose graph).
fn faer_scratch(symbolic: &SymbolicCholesky<usize>, par: Par, own_numeric: bool) -> MemBuffer {
    let solve = symbolic.solve_in_place_scratch::<f64>(1, par);
    MemBuffer::new(match own_numeric {
        true => solve,
        false => StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Spec::default()),
            solve,
        ]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_block_tridiagonal_system_and_reports_indefinite() {
        let dims = vec![3; 6];
        let free = vec![true; 6];
        let factors: Vec<Vec<usize>> = (0..5)
            .map(|i| vec![i, i + 1])
            .chain([vec![0], vec![0, 5]])
            .collect();
        let (mut ne, plan) =
            NormalEquations::new(&dims, &free, factors.iter().map(|f| f.as_slice()));
        let omega: Vec<f64> = nalgebra::Matrix3::<f64>::identity().as_slice().to_vec();
        for (k, f) in factors.iter().enumerate() {
            let cols = 3 * f.len();
            let j: Vec<f64> = (0..3 * cols)
                .map(|x| {
                    ((x * 37 + k * 11) % 17) as f64 / 17.0 - 0.3
                        + if x % 4 == 0 { 1.0 } else { 0.0 }
                })
                .collect();
            let r = [1.0, -2.0, 0.5];
            let mut w = vec![0.0; NormalEquations::scratch_len(3, cols)];
            ne.accumulate(&plan, k, &r, &j, &omega, &mut w);
        }
        let n = ne.dim();
        let mut dense = nalgebra::DMatrix::<f64>::zeros(n, n);
        let h = ne.hessian();
        for c in 0..n {
            for p in h.symbolic().col_ptr()[c]..h.symbolic().col_ptr()[c + 1] {
                let r = h.symbolic().row_idx()[p];
                dense[(r, c)] = h.val()[p];
                dense[(c, r)] = h.val()[p];
            }
        }
        let mut chol = SparseCholesky::analyse(&ne).unwrap();
        chol.factorize(&ne).unwrap();
        let b: Vec<f64> = ne.gradient().to_vec();
        let mut x = b.clone();
        chol.solve_in_place(&mut x);
        let residual = &dense * nalgebra::DVector::from_column_slice(&x)
            - nalgebra::DVector::from_column_slice(&b);
        assert!(residual.norm() < 1e-9 * (1.0 + nalgebra::DVector::from_column_slice(&b).norm()));
        // Make it indefinite: a negative diagonal entry must be reported, not turned into NaN.
        let mut diag = vec![0.0; n];
        ne.diagonal(&mut diag);
        diag[4] = -1.0;
        ne.set_diagonal(&diag);
        assert!(matches!(
            chol.factorize(&ne),
            Err(LinearError::NotPositiveDefinite { .. })
        ));
    }
}
