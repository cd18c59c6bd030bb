//! Marginal covariances from the sparse Cholesky factor by the selected inverse (Takahashi,
//! Fagan & Chen 1973), never by a dense inverse.
//!
//! With `P H Pᵀ = L Lᵀ` and `Z = (L Lᵀ)⁻¹`, for each column `j` from last to first and every
//! `i > j` in the pattern of column `j` of `L`:
//! `Z_ij = −(1/L_jj) Σ_{k>j} L_kj Z_ik` and `Z_jj = 1/L_jj² − (1/L_jj) Σ_{k>j} L_kj Z_kj`.
//! Every `Z_ik` needed lies in the pattern of `L + Lᵀ`, so `Z` is computed only there; a
//! variable's block of `H⁻¹` is a dense diagonal block of `H`, hence inside that pattern.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholeskyRaw, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::{Par, Side, Spec};
use nalgebra::DMatrix;

use super::cholesky::{LinearError, block_amd};
use super::normal_equations::NormalEquations;

/// The blocks of `H⁻¹` belonging to the free variables `variables` (dense indices), in order.
pub fn marginal_blocks(
    ne: &NormalEquations,
    variables: &[usize],
) -> Result<Vec<DMatrix<f64>>, LinearError> {
    let (forward, inverse) = block_amd(ne)?;
    let perm = PermRef::new_checked(&forward, &inverse, forward.len());
    let params = CholeskySymbolicParams {
        supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SIMPLICIAL,
        ..Default::default()
    };
    let symbolic = factorize_symbolic_cholesky(
        ne.hessian().symbolic(),
        Side::Lower,
        SymmetricOrdering::Custom(perm),
        params,
    )
    .map_err(|e| LinearError::Symbolic(format!("{e:?}")))?;
    let mut l = vec![0.0; symbolic.len_val()];
    let par = Par::Seq;
    let mut mem = MemBuffer::new(StackReq::any_of(&[
        symbolic.factorize_numeric_llt_scratch::<f64>(par, Spec::default())
    ]));
    symbolic
        .factorize_numeric_llt::<f64>(
            &mut l,
            ne.hessian().as_ref(),
            Side::Lower,
            LltRegularization::default(),
            par,
            MemStack::new(&mut mem),
            Spec::default(),
        )
        .map_err(|e| match e {
            faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => {
                LinearError::NotPositiveDefinite {
                    column: forward.get(index).copied().unwrap_or(index),
                }
            }
        })?;
    let SymbolicCholeskyRaw::Simplicial(s) = symbolic.raw() else {
        return Err(LinearError::Symbolic("expected a simplicial factor".into()));
    };
    let (col_ptr, row_idx) = (s.col_ptr(), s.row_idx());
    let n = forward.len();
    // Position of L[i, j] (i ≥ j) in the value arrays.
    let find = |i: usize, j: usize| -> usize {
        let (a, b) = (col_ptr[j], col_ptr[j + 1]);
        a + row_idx[a..b]
            .binary_search(&i)
            .expect("entry in the pattern of L")
    };
    let mut z = vec![0.0; l.len()];
    for j in (0..n).rev() {
        let (a, b) = (col_ptr[j], col_ptr[j + 1]);
        debug_assert_eq!(row_idx[a], j, "the diagonal leads each column");
        let ljj = l[a];
        // Off-diagonal entries, from the bottom up (each needs entries of later columns only).
        for p in (a + 1..b).rev() {
            let i = row_idx[p];
            let mut sum = 0.0;
            for q in a + 1..b {
                let k = row_idx[q];
                let zik = if i >= k { z[find(i, k)] } else { z[find(k, i)] };
                sum += l[q] * zik;
            }
            z[p] = -sum / ljj;
        }
        let sum: f64 = (a + 1..b).map(|q| l[q] * z[q]).sum();
        z[a] = 1.0 / (ljj * ljj) - sum / ljj;
    }
    let mut out = Vec::with_capacity(variables.len());
    for &v in variables {
        let o = ne.offset(v).ok_or_else(|| {
            LinearError::Symbolic(format!("variable {v} is fixed: it has no marginal"))
        })?;
        let d = ne.dims()[v];
        out.push(DMatrix::from_fn(d, d, |r, c| {
            let (pr, pc) = (inverse[o + r], inverse[o + c]);
            if pr >= pc {
                z[find(pr, pc)]
            } else {
                z[find(pc, pr)]
            }
        }));
    }
    Ok(out)
}
