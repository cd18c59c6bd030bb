//! Fill-reducing orderings of the *block* graph of the normal equations (one node per free
//! variable, an edge where a factor joins two), expanded to scalars so that each variable's
//! unknowns stay contiguous.
//!
//! - **AMD** (faer's approximate minimum degree): cheap, and the best on small and on
//!   tree-like graphs.
//! - **Nested dissection** (METIS's `METIS_NodeND`): recursively splits the graph by small
//!   vertex separators, numbered last. On a planar graph of n nodes its factor has
//!   `O(n log n)` entries and costs `O(n^{3/2})` to compute, against AMD's worse growth — what
//!   city-scale pose graphs need.
//! - **Auto**: AMD below [`ND_MIN_BLOCKS`] variables; above, both are analysed and nested
//!   dissection is kept when its factor needs under [`ND_FLOP_RATIO`] of AMD's flops. Its
//!   supernodes are smaller, so a flop of it costs more: on city10000 it needs 0.77× AMD's
//!   flops and takes 2.4× as long; on a generated 40000-pose Manhattan graph 0.15× and 0.32×.

use serde::{Deserialize, Serialize};

use super::cholesky::LinearError;
use super::normal_equations::NormalEquations;

/// Which fill-reducing ordering the sparse Cholesky uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Ordering {
    /// AMD on small problems; on large ones the cheaper factor of AMD and nested dissection.
    #[default]
    Auto,
    /// Approximate minimum degree.
    Amd,
    /// METIS's nested dissection.
    #[cfg_attr(feature = "cli", value(name = "nd"))]
    NestedDissection,
}

/// One ordering analysed: its factor's entries and the flops of one numeric factorisation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrderingCandidate {
    /// The ordering.
    pub ordering: Ordering,
    /// Entries stored in its Cholesky factor.
    pub factor_entries: usize,
    /// `Σ_j c_j²` over the factor's column counts.
    pub flops: f64,
}

/// Below this many free variables [`Ordering::Auto`] takes AMD without trying nested
/// dissection (METIS's own time, 3× AMD's there, would not be won back on the standard files
/// up to city10000).
pub const ND_MIN_BLOCKS: usize = 20_000;

/// [`Ordering::Auto`] keeps nested dissection when its factor's flops are below this fraction
/// of AMD's.
pub const ND_FLOP_RATIO: f64 = 0.5;

/// The scalar order `(forward, inverse)` of `ne`'s unknowns by `ordering` on the block graph
/// (`Auto` is resolved by the caller; here it means AMD): pivot `k` eliminates unknown
/// `forward[k]`.
pub(super) fn block_order(
    ne: &NormalEquations,
    ordering: Ordering,
) -> Result<(Vec<usize>, Vec<usize>), LinearError> {
    let dims = ne.dims();
    let mut block_of = vec![usize::MAX; dims.len()];
    let mut free_vars = Vec::new();
    for (v, _) in ne.block_neighbours() {
        block_of[v] = free_vars.len();
        free_vars.push(v);
    }
    let lower = || {
        ne.block_neighbours()
            .map(|(_, neighbours)| neighbours)
            .collect::<Vec<_>>()
    };
    let perm = match ordering {
        Ordering::Auto | Ordering::Amd => {
            super::cholesky::amd_order(free_vars.len(), lower().into_iter(), |i| block_of[i])
                .map_err(|e| LinearError::Symbolic(format!("{e:?}")))?
        }
        Ordering::NestedDissection => {
            nested_dissection(free_vars.len(), &lower(), |i| block_of[i])?
        }
    };
    // Expand: the k-th pivot block contributes its scalars in order.
    let mut forward = Vec::with_capacity(ne.dim());
    for &b in &perm {
        let v = free_vars[b];
        let o = ne.offset(v).expect("free");
        forward.extend(o..o + dims[v]);
    }
    let mut inverse = vec![0usize; forward.len()];
    for (k, &s) in forward.iter().enumerate() {
        inverse[s] = k;
    }
    Ok((forward, inverse))
}

/// METIS's nested dissection of the graph of `n` nodes whose lower adjacency lists are `lower`
/// (entries mapped to nodes by `node`): the elimination order, `perm[k]` = the node eliminated
/// `k`-th.
#[allow(unsafe_code)] // The one FFI call of the crate (SAFETY below).
fn nested_dissection(
    n: usize,
    lower: &[&[usize]],
    node: impl Fn(usize) -> usize,
) -> Result<Vec<usize>, LinearError> {
    use metis_sys::idx_t;
    if n == 0 {
        return Ok(Vec::new());
    }
    let too_large = || {
        LinearError::Symbolic(format!(
            "a graph of {n} nodes is too large for METIS's 32-bit indices"
        ))
    };
    // METIS wants both directions of every edge, without self loops.
    let mut degree = vec![0usize; n];
    for (j, list) in lower.iter().enumerate() {
        for &i in *list {
            let i = node(i);
            if i != j {
                degree[i] += 1;
                degree[j] += 1;
            }
        }
    }
    let mut xadj: Vec<idx_t> = Vec::with_capacity(n + 1);
    let mut total = 0usize;
    xadj.push(0);
    for d in &degree {
        total += d;
        xadj.push(idx_t::try_from(total).map_err(|_| too_large())?);
    }
    let mut fill: Vec<usize> = xadj[..n].iter().map(|&x| x as usize).collect();
    let mut adjncy: Vec<idx_t> = vec![0; total];
    for (j, list) in lower.iter().enumerate() {
        for &i in *list {
            let i = node(i);
            if i != j {
                adjncy[fill[i]] = j as idx_t;
                fill[i] += 1;
                adjncy[fill[j]] = i as idx_t;
                fill[j] += 1;
            }
        }
    }
    let mut nvtxs = idx_t::try_from(n).map_err(|_| too_large())?;
    let mut options = [0 as idx_t; metis_sys::METIS_NOPTIONS as usize];
    let mut perm: Vec<idx_t> = vec![0; n];
    let mut iperm: Vec<idx_t> = vec![0; n];
    // SAFETY: the pointers are to live buffers of the sizes METIS_NodeND reads and writes
    // (`xadj` n + 1, `adjncy` xadj[n], `perm` and `iperm` n, `options` METIS_NOPTIONS); a null
    // `vwgt` means unit weights.
    let status = unsafe {
        metis_sys::METIS_SetDefaultOptions(options.as_mut_ptr());
        metis_sys::METIS_NodeND(
            &mut nvtxs,
            xadj.as_mut_ptr(),
            adjncy.as_mut_ptr(),
            std::ptr::null_mut(),
            options.as_mut_ptr(),
            perm.as_mut_ptr(),
            iperm.as_mut_ptr(),
        )
    };
    if status != metis_sys::rstatus_et_METIS_OK {
        return Err(LinearError::Symbolic(format!(
            "METIS_NodeND failed with status {status}"
        )));
    }
    // METIS's manual: row k of the permuted matrix is row perm[k] of the original.
    Ok(perm.into_iter().map(|p| p as usize).collect())
}
