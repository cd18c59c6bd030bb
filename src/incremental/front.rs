//! A clique's front: its own factors and its children's marginal factors summed
//! (extend-add), then partially factored into the clique's conditional and the marginal
//! factor it passes up (the Bayes tree's module docs).

use rustc_hash::FxHashMap as HashMap;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{
    LltError, LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, Par};

use super::bayes_tree::{Clique, Layout, LinearFactor};

/// A clique's front before factorisation: `[H_FF H_FS; H_SF H_SS]` and `[b_F; b_S]`.
pub(super) struct Front {
    frontal: Vec<usize>,
    separator: Vec<usize>,
    frontal_dim: usize,
    matrix: Mat<f64>,
    rhs: Mat<f64>,
}

impl Front {
    /// Sums the clique's own factors (`b = −g`) and its children's marginal factors.
    pub(super) fn assemble<'a>(
        frontal: &[usize],
        separator: &[usize],
        factors: impl Iterator<Item = &'a LinearFactor>,
        children: impl Iterator<Item = &'a Clique>,
        layout: &Layout,
        local: &mut HashMap<usize, usize>,
    ) -> Front {
        local.clear();
        let mut n = 0;
        let mut frontal_dim = 0;
        for (k, &v) in frontal.iter().chain(separator).enumerate() {
            local.insert(v, n);
            n += layout.dims[v];
            if k + 1 == frontal.len() {
                frontal_dim = n;
            }
        }
        let mut matrix = Mat::<f64>::zeros(n, n);
        let mut rhs = Mat::<f64>::zeros(n, 1);
        for f in factors {
            let nf = f.gradient.len();
            let mut fa = 0;
            for &va in &f.vars {
                let (la, da) = (local[&va], layout.dims[va]);
                let mut fc = 0;
                for &vc in &f.vars {
                    let (lc, dc) = (local[&vc], layout.dims[vc]);
                    // Only the lower triangle of the front is read.
                    if la >= lc {
                        for j in 0..dc {
                            let src = &f.hessian[fa + (fc + j) * nf..][..da];
                            let dst = &mut matrix.col_as_slice_mut(lc + j)[la..la + da];
                            for (d, s) in dst.iter_mut().zip(src) {
                                *d += s;
                            }
                        }
                    }
                    fc += dc;
                }
                for i in 0..da {
                    rhs[(la + i, 0)] -= f.gradient[fa + i];
                }
                fa += da;
            }
        }
        for child in children {
            extend_add(&mut matrix, &mut rhs, child, layout, local);
        }
        Front {
            frontal: frontal.to_vec(),
            separator: separator.to_vec(),
            frontal_dim,
            matrix,
            rhs,
        }
    }

    /// Partial Cholesky of the front: the conditional and the marginal factor on `S`.
    pub(super) fn factor(mut self, layout: &Layout) -> Result<Clique, usize> {
        let f = self.frontal_dim;
        if self.matrix.nrows() <= SMALL_FRONT {
            return match partial_cholesky_small(&mut self.matrix, &mut self.rhs, f) {
                Ok(()) => Ok(self.into_clique()),
                Err(index) => Err(self.variable_at(index, layout)),
            };
        }
        let par = Par::Seq;
        let mut mem = MemBuffer::new(cholesky_in_place_scratch::<f64>(f, par, Default::default()));
        let (mut a11, _, mut a21, mut a22) = self.matrix.as_mut().split_at_mut(f, f);
        if let Err(LltError::NonPositivePivot { index }) = cholesky_in_place(
            a11.rb_mut(),
            LltRegularization::default(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        ) {
            return Err(self.variable_at(index, layout));
        }
        let (mut b1, mut b2) = self.rhs.as_mut().split_at_row_mut(f);
        solve_lower_triangular_in_place(a11.rb(), b1.rb_mut(), par);
        if a21.nrows() > 0 {
            solve_lower_triangular_in_place(a11.rb(), a21.rb_mut().transpose_mut(), par);
            // U = F₂₂ − L₂₁ L₂₁ᵀ, lower triangle only (half the flops of the full product).
            triangular::matmul(
                a22.rb_mut(),
                BlockStructure::TriangularLower,
                Accum::Add,
                a21.rb(),
                BlockStructure::Rectangular,
                a21.rb().transpose(),
                BlockStructure::Rectangular,
                -1.0,
                par,
            );
            matmul(b2.rb_mut(), Accum::Add, a21.rb(), b1.rb(), -1.0, par);
        }
        Ok(self.into_clique())
    }

    /// The frontal variable of scalar column `index`.
    fn variable_at(&self, index: usize, layout: &Layout) -> usize {
        let mut row = 0;
        for &v in &self.frontal {
            row += layout.dims[v];
            if index < row {
                return v;
            }
        }
        *self.frontal.last().expect("non-empty")
    }

    pub(super) fn into_clique(self) -> Clique {
        let f = self.frontal_dim;
        Clique {
            front: self.matrix,
            rhs: self.rhs,
            f,
            solved_at: Vec::new(),
            frontal: self.frontal,
            separator: self.separator,
            parent: None,
            children: Vec::new(),
            factors: Vec::new(),
        }
    }
}

/// Fronts up to this size are factored by [`partial_cholesky_small`]: for them the set-up of
/// faer's blocked kernels costs more than the arithmetic.
const SMALL_FRONT: usize = 48;

/// Left-looking partial Cholesky of the first `f` columns of an `n × n` front (`L₁₁`, `L₂₁`),
/// the lower triangle of `U = F₂₂ − L₂₁ L₂₁ᵀ` and the right-hand side (`L₁₁ y = b₁`,
/// `u = b₂ − L₂₁ y`), with loops over contiguous columns. Returns the column of a pivot that is
/// not positive.
fn partial_cholesky_small(m: &mut Mat<f64>, rhs: &mut Mat<f64>, f: usize) -> Result<(), usize> {
    let n = m.nrows();
    for j in 0..n {
        let (left, mut right) = m.as_mut().split_at_col_mut(j);
        let col_j = right
            .rb_mut()
            .col_mut(0)
            .try_as_col_major_mut()
            .expect("contiguous column")
            .as_slice_mut();
        for k in 0..j.min(f) {
            let col_k = left
                .rb()
                .col(k)
                .try_as_col_major()
                .expect("contiguous column")
                .as_slice();
            let ljk = col_k[j];
            if ljk != 0.0 {
                for (d, s) in col_j[j..].iter_mut().zip(&col_k[j..]) {
                    *d -= ljk * s;
                }
            }
        }
        if j < f {
            let pivot = col_j[j];
            if !(pivot > 0.0 && pivot.is_finite()) {
                return Err(j);
            }
            let d = pivot.sqrt();
            for x in &mut col_j[j..] {
                *x /= d;
            }
        }
    }
    let b = rhs.col_as_slice_mut(0);
    for j in 0..f {
        let col_j = m.col_as_slice(j);
        b[j] /= col_j[j];
        let bj = b[j];
        for (d, s) in b[j + 1..].iter_mut().zip(&col_j[j + 1..]) {
            *d -= bj * s;
        }
    }
    Ok(())
}

/// Adds a child's marginal factor `(U, u)` into its parent's front. Only the lower triangle
/// of `U` is valid and only the lower triangle of the front is read; an orphan's separator may
/// come in another order than the new front's, so a block that lands above the diagonal is
/// added transposed below it.
fn extend_add(
    matrix: &mut Mat<f64>,
    rhs: &mut Mat<f64>,
    child: &Clique,
    layout: &Layout,
    local: &HashMap<usize, usize>,
) {
    let update = child.update();
    let u_rhs = child.update_rhs();
    let sep = &child.separator;
    let mut offsets = Vec::with_capacity(sep.len());
    let mut o = 0;
    for &v in sep {
        offsets.push(o);
        o += layout.dims[v];
    }
    for (ia, &va) in sep.iter().enumerate() {
        let (ua, da, la) = (offsets[ia], layout.dims[va], local[&va]);
        for i in 0..da {
            rhs[(la + i, 0)] += u_rhs[(ua + i, 0)];
        }
        for j in 0..da {
            let col = update.col(ua + j).try_as_col_major().expect("contiguous");
            let src = &col.as_slice()[ua + j..ua + da];
            let dst = &mut matrix.col_as_slice_mut(la + j)[la + j..la + da];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += s;
            }
        }
        for (ic, &vc) in sep[..ia].iter().enumerate() {
            let (uc, dc, lc) = (offsets[ic], layout.dims[vc], local[&vc]);
            if la > lc {
                for j in 0..dc {
                    let col = update.col(uc + j).try_as_col_major().expect("contiguous");
                    let src = &col.as_slice()[ua..ua + da];
                    let dst = &mut matrix.col_as_slice_mut(lc + j)[la..la + da];
                    for (d, s) in dst.iter_mut().zip(src) {
                        *d += s;
                    }
                }
            } else {
                for j in 0..dc {
                    for i in 0..da {
                        matrix[(lc + j, la + i)] += update[(ua + i, uc + j)];
                    }
                }
            }
        }
    }
}
