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

use super::error::LinearError;
use super::normal_equations::NormalEquations;
use super::ordering::{Ordering, block_order};

/// `H = Pᵀ L Lᵀ P` factored once, with `Z = H⁻¹` on the pattern of `L + Lᵀ` (the selected
/// inverse): any variable's block is read from `Z`; a joint block of variables that share no
/// entry of `L` is computed by solving `H x = eᵢ` for the scalar columns of all but the last.
pub struct SelectedInverse {
    /// Scalar offset and dimension of every variable (`None`: fixed).
    offsets: Vec<Option<usize>>,
    dims: Vec<usize>,
    /// `inverse[c]`: the position of scalar unknown `c` in the elimination order.
    inverse: Vec<usize>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    l: Vec<f64>,
    z: Vec<f64>,
}

impl SelectedInverse {
    /// Factors `H` of `ne` (block AMD order, simplicial) and computes its selected inverse.
    pub fn new(ne: &NormalEquations) -> Result<Self, LinearError> {
        let (forward, inverse) = block_order(ne, Ordering::Amd)?.scalar(ne);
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
        .map_err(LinearError::Symbolic)?;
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
            unreachable!("FORCE_SIMPLICIAL gives a simplicial factor");
        };
        let (col_ptr, row_idx) = (s.col_ptr().to_vec(), s.row_idx().to_vec());
        let mut this = Self {
            offsets: (0..ne.dims().len()).map(|v| ne.offset(v)).collect(),
            dims: ne.dims().to_vec(),
            inverse,
            col_ptr,
            row_idx,
            l,
            z: Vec::new(),
        };
        this.z = this.takahashi();
        Ok(this)
    }

    /// Position of `L[i, j]` (i ≥ j, in the pattern) in the value arrays.
    fn find(&self, i: usize, j: usize) -> Option<usize> {
        let (a, b) = (self.col_ptr[j], self.col_ptr[j + 1]);
        self.row_idx[a..b].binary_search(&i).ok().map(|p| a + p)
    }

    /// `Z` on the pattern of `L` (module docs). For column `j` with pattern `S` below the
    /// diagonal, `Z_Sj = −(1/L_jj) Z_SS L_Sj`: every `Z_ik` with `i > k` both in `S` lies in
    /// column `k` (if `L_kj` and `L_ij` are nonzero, so is `L_ik`), so a scan of each column
    /// `k ∈ S` against a marker of `S` visits `Z_SS` once, with no searching.
    fn takahashi(&self) -> Vec<f64> {
        let (col_ptr, row_idx, l) = (&self.col_ptr, &self.row_idx, &self.l);
        let n = col_ptr.len() - 1;
        let mut z = vec![0.0; l.len()];
        // slot[i]: position of row i in the current column's pattern (usize::MAX: not in it).
        let mut slot = vec![usize::MAX; n];
        let mut acc: Vec<f64> = Vec::new();
        for j in (0..n).rev() {
            let (a, b) = (col_ptr[j], col_ptr[j + 1]);
            debug_assert_eq!(row_idx[a], j, "the diagonal leads each column");
            let ljj = l[a];
            let below = a + 1..b;
            for (s, p) in below.clone().enumerate() {
                slot[row_idx[p]] = s;
            }
            acc.clear();
            acc.resize(b - a - 1, 0.0);
            // acc = Z_SS L_Sj, visiting each Z_ik (i ≥ k in S) once, in column k.
            for (sk, q) in below.clone().enumerate() {
                let k = row_idx[q];
                let lkj = l[q];
                let (ka, kb) = (col_ptr[k], col_ptr[k + 1]);
                acc[sk] += z[ka] * lkj;
                // Column k's rows below k include S's rows after k; when there are as many,
                // they are the same rows in the same order (a supernode: a pose's scalar
                // columns), and the marker is not needed.
                let after = b - a - 2 - sk;
                if kb - ka - 1 == after {
                    let (zk, lj) = (&z[ka + 1..kb], &l[q + 1..b]);
                    let mut cross = 0.0;
                    for ((acc_i, &zik), &lij) in acc[sk + 1..].iter_mut().zip(zk).zip(lj) {
                        *acc_i += zik * lkj;
                        cross += zik * lij;
                    }
                    acc[sk] += cross;
                    continue;
                }
                for r in ka + 1..kb {
                    let si = slot[row_idx[r]];
                    if si != usize::MAX {
                        acc[si] += z[r] * lkj;
                        acc[sk] += z[r] * l[a + 1 + si];
                    }
                }
            }
            for (s, p) in below.clone().enumerate() {
                z[p] = -acc[s] / ljj;
                slot[row_idx[p]] = usize::MAX;
            }
            let sum: f64 = below.map(|q| l[q] * z[q]).sum();
            z[a] = 1.0 / (ljj * ljj) - sum / ljj;
        }
        z
    }

    fn offset(&self, v: usize) -> Result<usize, LinearError> {
        self.offsets[v].ok_or(LinearError::FixedVariable { variable: v })
    }

    /// The block of `H⁻¹` of free variable `v` (dense index).
    pub fn block(&self, v: usize) -> Result<DMatrix<f64>, LinearError> {
        let (o, d) = (self.offset(v)?, self.dims[v]);
        Ok(DMatrix::from_fn(d, d, |r, c| {
            let (pr, pc) = (self.inverse[o + r], self.inverse[o + c]);
            let (i, j) = if pr >= pc { (pr, pc) } else { (pc, pr) };
            self.z[self
                .find(i, j)
                .expect("a variable's block is in the pattern")]
        }))
    }

    /// The joint block of `H⁻¹` of free variables `vars` (stacked in that order): entries in
    /// the pattern of `L` are read from `Z`, the others from solves `H x = eᵢ`.
    pub fn joint(&self, vars: &[usize]) -> Result<DMatrix<f64>, LinearError> {
        let mut scalars = Vec::new();
        for &v in vars {
            let o = self.offset(v)?;
            scalars.extend(o..o + self.dims[v]);
        }
        let m = scalars.len();
        let mut out = DMatrix::zeros(m, m);
        let mut missing = vec![false; m];
        for (a, &sa) in scalars.iter().enumerate() {
            for (b, &sb) in scalars.iter().enumerate().take(a + 1) {
                let (pa, pb) = (self.inverse[sa], self.inverse[sb]);
                let (i, j) = if pa >= pb { (pa, pb) } else { (pb, pa) };
                match self.find(i, j) {
                    Some(p) => {
                        out[(a, b)] = self.z[p];
                        out[(b, a)] = self.z[p];
                    }
                    None => missing[a] = true,
                }
            }
        }
        let n = self.col_ptr.len() - 1;
        let mut x = vec![0.0; n];
        for (a, &sa) in scalars.iter().enumerate() {
            if !missing[a] {
                continue;
            }
            x.fill(0.0);
            x[self.inverse[sa]] = 1.0;
            self.solve_permuted(&mut x);
            for (b, &sb) in scalars.iter().enumerate() {
                out[(a, b)] = x[self.inverse[sb]];
                out[(b, a)] = x[self.inverse[sb]];
            }
        }
        Ok(out)
    }

    /// `x ← (L Lᵀ)⁻¹ x` in the elimination order.
    fn solve_permuted(&self, x: &mut [f64]) {
        let (col_ptr, row_idx, l) = (&self.col_ptr, &self.row_idx, &self.l);
        let n = col_ptr.len() - 1;
        for j in 0..n {
            let (a, b) = (col_ptr[j], col_ptr[j + 1]);
            x[j] /= l[a];
            let xj = x[j];
            for p in a + 1..b {
                x[row_idx[p]] -= l[p] * xj;
            }
        }
        for j in (0..n).rev() {
            let (a, b) = (col_ptr[j], col_ptr[j + 1]);
            let mut v = x[j];
            for p in a + 1..b {
                v -= l[p] * x[row_idx[p]];
            }
            x[j] = v / l[a];
        }
    }
}

/// The blocks of `H⁻¹` belonging to the free variables `variables` (dense indices), in order.
pub fn marginal_blocks(
    ne: &NormalEquations,
    variables: &[usize],
) -> Result<Vec<DMatrix<f64>>, LinearError> {
    let inverse = SelectedInverse::new(ne)?;
    variables.iter().map(|&v| inverse.block(v)).collect()
}
