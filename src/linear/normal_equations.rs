//! Block-sparse normal equations `H = Σ Jᵀ Ω J`, `g = Σ Jᵀ Ω r`, stored as the lower triangle
//! of a CSC matrix whose pattern never changes. Every factor gets, once, the value index of
//! each entry it adds to, so assembly is a dense product per factor and a scatter-add.

use faer::sparse::{SparseColMat, SymbolicSparseColMat};

/// Block structure of the free variables and the CSC storage of the lower triangle of `H`.
pub struct NormalEquations {
    /// Scalar offset of each variable, `None` for a fixed one.
    offsets: Vec<Option<usize>>,
    dims: Vec<usize>,
    /// For each variable `j`, the free variables `i > j` that share a factor with it (sorted).
    neighbours: Vec<Vec<usize>>,
    /// For each variable `j` and its `k`-th neighbour, the scalar rows of the neighbours
    /// before it: where that neighbour's rows start below `j`'s diagonal block in each column.
    neighbour_rows: Vec<Vec<usize>>,
    h: SparseColMat<usize, f64>,
    g: Vec<f64>,
    /// Index into `h`'s values of every diagonal entry, in scalar order.
    diagonal_slots: Vec<usize>,
    /// Scalar unknowns held at a zero step (partial gauge), and the value indices of every
    /// stored entry in their rows and columns.
    pinned: Vec<usize>,
    pinned_slots: Vec<usize>,
}

/// Where each factor's `Jᵀ Ω J` and `Jᵀ Ω r` entries go, computed once per pattern.
#[derive(Default)]
pub struct AssemblyPlan {
    /// For every stored entry of `H` a factor adds to, factor after factor: its index in
    /// `H`'s values and its index in the factor's dense column-major `C×C` product.
    entries: Vec<(u32, u32)>,
    /// Per factor (and one past the last), its first entry in `entries` / `gradient`.
    factor_entries: Vec<usize>,
    factor_gradient: Vec<usize>,
    /// `(scalar row of g, Jacobian column)` of each free column of each factor.
    gradient: Vec<(u32, u32)>,
}

/// One factor's dense `h = Jᵀ (Ω J)` (C×C, both triangles) and `g = (Ω J)ᵀ r`, for `D`
/// residual rows and `C` Jacobian columns known at compile time: on the stack, unrolled.
#[inline(always)]
fn dense_normal<const D: usize, const C: usize>(
    residual: &[f64],
    jacobian: &[f64],
    information: &[f64],
) -> ([[f64; C]; C], [f64; C]) {
    let shape = "factor shape matches the dispatch";
    let j: &[[f64; D]; C] = jacobian.as_chunks().0.try_into().expect(shape);
    let omega: &[[f64; D]; D] = information.as_chunks().0.try_into().expect(shape);
    let r: &[f64; D] = residual.try_into().expect(shape);
    let dot = |a: &[f64; D], b: &[f64; D]| (0..D).map(|i| a[i] * b[i]).sum::<f64>();
    // Ω J, column by column (Ω is symmetric, so its columns are its rows).
    let weighted: [[f64; D]; C] =
        std::array::from_fn(|c| std::array::from_fn(|i| dot(&omega[i], &j[c])));
    let mut h = [[0.0; C]; C];
    for c in 0..C {
        for i in c..C {
            h[c][i] = dot(&j[i], &weighted[c]);
            h[i][c] = h[c][i];
        }
    }
    (h, std::array::from_fn(|c| dot(&weighted[c], r)))
}

/// [`dense_normal`] for any shape, in `scratch` (`Ω J`, then `h`, then `g`, which are
/// returned).
fn dense_normal_any<'s>(
    residual: &[f64],
    jacobian: &[f64],
    information: &[f64],
    scratch: &'s mut [f64],
) -> (&'s [f64], &'s [f64]) {
    let (d, c) = (residual.len(), jacobian.len() / residual.len().max(1));
    let j = nalgebra::DMatrixView::from_slice(jacobian, d, c);
    let omega = nalgebra::DMatrixView::from_slice(information, d, d);
    let (weighted, rest) = scratch.split_at_mut(d * c);
    let (h, rest) = rest.split_at_mut(c * c);
    let g = &mut rest[..c];
    let mut weighted = nalgebra::DMatrixViewMut::from_slice(weighted, d, c);
    weighted.gemm(1.0, &omega, &j, 0.0);
    nalgebra::DMatrixViewMut::from_slice(h, c, c).gemm_tr(1.0, &j, &weighted, 0.0);
    nalgebra::DVectorViewMut::from_slice(g, c).gemv_tr(
        1.0,
        &weighted,
        &nalgebra::DVectorView::from_slice(residual, d),
        0.0,
    );
    (h, g)
}

impl NormalEquations {
    /// The pattern of `H` for variables of the given tangent `dims`, with `free[v] == false`
    /// for fixed variables, and factors connecting `factor_vars` (dense variable indices).
    /// Returns the structure and the assembly plan of the factors, in order.
    pub fn new<'a>(
        dims: &[usize],
        free: &[bool],
        factor_vars: impl Iterator<Item = &'a [usize]> + Clone,
    ) -> (Self, AssemblyPlan) {
        let this = Self::pattern(dims, free, factor_vars.clone());
        let plan = this.plan(factor_vars);
        (this, plan)
    }

    /// The pattern alone, for a system whose values are written directly (the Schur
    /// complement's reduced system) rather than assembled from factors.
    pub(super) fn pattern<'a>(
        dims: &[usize],
        free: &[bool],
        factor_vars: impl Iterator<Item = &'a [usize]>,
    ) -> Self {
        let nv = dims.len();
        let mut offsets = vec![None; nv];
        let mut n = 0;
        for v in 0..nv {
            if free[v] {
                offsets[v] = Some(n);
                n += dims[v];
            }
        }
        let mut neighbours: Vec<Vec<usize>> = vec![Vec::new(); nv];
        for vars in factor_vars {
            for &a in vars {
                for &b in vars {
                    if a > b && free[a] && free[b] {
                        neighbours[b].push(a);
                    }
                }
            }
        }
        for list in &mut neighbours {
            list.sort_unstable();
            list.dedup();
        }
        let neighbour_rows = neighbours
            .iter()
            .map(|list| {
                list.iter()
                    .scan(0, |rows, &i| {
                        let before = *rows;
                        *rows += dims[i];
                        Some(before)
                    })
                    .collect()
            })
            .collect();
        // Column pointers and row indices of the lower triangle, variable by variable.
        let nnz: usize = (0..nv)
            .filter(|&j| offsets[j].is_some())
            .map(|j| {
                let below: usize = neighbours[j].iter().map(|&i| dims[i]).sum();
                dims[j] * (dims[j] + 1) / 2 + dims[j] * below
            })
            .sum();
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::with_capacity(nnz);
        let mut diagonal_slots = Vec::with_capacity(n);
        col_ptr.push(0usize);
        for j in 0..nv {
            let Some(oj) = offsets[j] else { continue };
            for c in 0..dims[j] {
                diagonal_slots.push(row_idx.len());
                row_idx.extend(oj + c..oj + dims[j]);
                for &i in &neighbours[j] {
                    let oi = offsets[i].expect("neighbours are free");
                    row_idx.extend(oi..oi + dims[i]);
                }
                col_ptr.push(row_idx.len());
            }
        }
        debug_assert_eq!(nnz, row_idx.len());
        let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let h = SparseColMat::new(symbolic, vec![0.0; nnz]);
        Self {
            offsets,
            dims: dims.to_vec(),
            neighbours,
            neighbour_rows,
            h,
            g: vec![0.0; n],
            diagonal_slots,
            pinned: Vec::new(),
            pinned_slots: Vec::new(),
        }
    }

    /// Holds the scalar unknowns `scalars` at a zero step: after every assembly
    /// ([`NormalEquations::apply_pins`]) their rows and columns of `H` become those of the
    /// identity and their gradient entries zero, so `δ` is zero there and the rest of the
    /// system is solved exactly as if they were fixed. The pattern does not change.
    pub fn pin(&mut self, scalars: &[usize]) {
        self.pinned = scalars.to_vec();
        self.pinned.sort_unstable();
        self.pinned.dedup();
        self.pinned_slots.clear();
        if self.pinned.is_empty() {
            return;
        }
        let sym = self.h.symbolic();
        let (col_ptr, row_idx) = (sym.col_ptr(), sym.row_idx());
        for col in 0..self.g.len() {
            let col_pinned = self.pinned.binary_search(&col).is_ok();
            let (start, end) = (col_ptr[col], col_ptr[col + 1]);
            for (slot, row) in (start..end).zip(&row_idx[start..end]) {
                if col_pinned || self.pinned.binary_search(row).is_ok() {
                    self.pinned_slots.push(slot);
                }
            }
        }
    }

    /// The scalar unknowns held at a zero step.
    pub fn pinned(&self) -> &[usize] {
        &self.pinned
    }

    /// Makes the pinned rows and columns those of the identity (call after assembling).
    pub fn apply_pins(&mut self) {
        let val = self.h.val_mut();
        for &s in &self.pinned_slots {
            val[s] = 0.0;
        }
        for &c in &self.pinned {
            val[self.diagonal_slots[c]] = 1.0;
            self.g[c] = 0.0;
        }
    }

    /// The value index of entry (row 0 of variable `i`, column `c` of variable `j`), `i ≥ j`,
    /// for each column `c` of `j` in turn: one search for the block, then an offset per column.
    /// For `i == j` each points `c` entries before the diagonal, so that row `r ≥ c` is at `+ r`.
    pub(super) fn column_slots(&self, i: usize, j: usize) -> impl Iterator<Item = usize> + '_ {
        let oj = self.offsets[j].expect("free variable");
        // Column c stores the diagonal block's dims[j] − c rows first, then the neighbours'
        // blocks in order: the block starts dims[j] − c + (rows of the neighbours before it)
        // entries after the column's diagonal.
        let below_diagonal = if i == j {
            0
        } else {
            let pos = self.neighbours[j]
                .binary_search(&i)
                .expect("block is in the pattern");
            self.dims[j] + self.neighbour_rows[j][pos]
        };
        let col_ptr = self.h.symbolic().col_ptr();
        (0..self.dims[j]).map(move |c| col_ptr[oj + c] + below_diagonal - c)
    }

    fn plan<'a>(&self, factor_vars: impl Iterator<Item = &'a [usize]> + Clone) -> AssemblyPlan {
        // Sized exactly in a first pass: the plan is the largest structure built per pattern.
        let (mut factors, mut entries, mut gradient, mut widest) = (0, 0, 0, 0);
        for vars in factor_vars.clone() {
            factors += 1;
            widest = widest.max(vars.iter().map(|&v| self.dims[v]).sum::<usize>());
            for (p, &a) in vars.iter().enumerate() {
                if self.offsets[a].is_none() {
                    continue;
                }
                gradient += self.dims[a];
                for &b in vars[..=p].iter().filter(|&&b| self.offsets[b].is_some()) {
                    entries += if a == b {
                        self.dims[a] * (self.dims[a] + 1) / 2
                    } else {
                        self.dims[a] * self.dims[b]
                    };
                }
            }
        }
        // The plan stores its indices as u32 to halve its size: into H's values and into a
        // factor's dense C×C product.
        assert!(
            self.h.val().len().max(widest * widest) <= u32::MAX as usize,
            "H has fewer than 2³² stored entries (checked against memory first)"
        );
        let index = |i: usize| i as u32;
        let mut plan = AssemblyPlan {
            entries: Vec::with_capacity(entries),
            factor_entries: Vec::with_capacity(factors + 1),
            factor_gradient: Vec::with_capacity(factors + 1),
            gradient: Vec::with_capacity(gradient),
        };
        let mut jcols = Vec::new();
        for vars in factor_vars {
            plan.factor_entries.push(plan.entries.len());
            plan.factor_gradient.push(plan.gradient.len());
            jcols.clear();
            jcols.extend(vars.iter().scan(0, |acc, &v| {
                let c = *acc;
                *acc += self.dims[v];
                Some(c)
            }));
            let columns: usize = vars.iter().map(|&v| self.dims[v]).sum();
            for (p, &a) in vars.iter().enumerate() {
                let Some(oa) = self.offsets[a] else { continue };
                plan.gradient
                    .extend((0..self.dims[a]).map(|r| (index(oa + r), index(jcols[p] + r))));
                for (q, &b) in vars.iter().enumerate() {
                    // Store each unordered pair once, as the lower block (row var index ≥ col var index).
                    if self.offsets[b].is_none()
                        || a < b
                        || (a == b && p != q)
                        || (a != b && p == q)
                    {
                        continue;
                    }
                    for (cc, slot) in self.column_slots(a, b).enumerate() {
                        // Entry (jcols[p] + r, jcols[q] + cc) of the dense product.
                        let column = (jcols[q] + cc) * columns + jcols[p];
                        let first = if a == b { cc } else { 0 };
                        plan.entries.extend(
                            (first..self.dims[a]).map(|r| (index(slot + r), index(column + r))),
                        );
                    }
                }
            }
        }
        plan.factor_entries.push(plan.entries.len());
        plan.factor_gradient.push(plan.gradient.len());
        debug_assert_eq!(
            (plan.entries.len(), plan.gradient.len()),
            (entries, gradient)
        );
        plan
    }

    /// Number of scalar unknowns.
    pub fn dim(&self) -> usize {
        self.g.len()
    }

    /// The variable that scalar unknown `column` belongs to.
    pub fn variable_of(&self, column: usize) -> Option<usize> {
        (0..self.offsets.len())
            .find(|&v| self.offsets[v].is_some_and(|o| column >= o && column < o + self.dims[v]))
    }

    /// Scalar offset of variable `v` in `δ`, `None` if it is fixed.
    pub fn offset(&self, v: usize) -> Option<usize> {
        self.offsets[v]
    }

    /// `H`, lower triangle.
    pub fn hessian(&self) -> &SparseColMat<usize, f64> {
        &self.h
    }

    /// `g`.
    pub fn gradient(&self) -> &[f64] {
        &self.g
    }

    /// Free variables `i > j` sharing a factor with `j` (the block graph's lower pattern).
    pub fn block_neighbours(&self) -> impl Iterator<Item = (usize, &[usize])> {
        self.neighbours
            .iter()
            .enumerate()
            .filter(|(v, _)| self.offsets[*v].is_some())
            .map(|(v, n)| (v, n.as_slice()))
    }

    /// The tangent dimension of every variable.
    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    /// The values of `H`'s lower triangle, for the Schur reduction that writes them directly.
    pub(super) fn values_mut(&mut self) -> &mut [f64] {
        self.h.val_mut()
    }

    /// Zeroes `H` and `g`, keeping the pattern.
    pub fn clear(&mut self) {
        self.h.val_mut().fill(0.0);
        self.g.fill(0.0);
    }

    /// Length of the scratch [`NormalEquations::accumulate`] needs for a factor of `rows`
    /// residual rows and `columns` Jacobian columns: `Ω J`, the dense `Jᵀ Ω J` and `Jᵀ Ω r`.
    pub fn scratch_len(rows: usize, columns: usize) -> usize {
        rows * columns + columns * columns + columns
    }

    /// Adds factor `k`'s `Jᵀ Ω J` and `Jᵀ Ω r`. `jacobian` is D×C column-major, `information`
    /// D×D column-major, `scratch` at least [`NormalEquations::scratch_len`]`(D, C)` long.
    ///
    /// The factor's whole `C×C` product is formed densely first (for the common shapes (D, C)
    /// on the stack with both sizes known, so the products unroll) and then added entry by
    /// entry through the plan.
    pub fn accumulate(
        &mut self,
        plan: &AssemblyPlan,
        k: usize,
        residual: &[f64],
        jacobian: &[f64],
        information: &[f64],
        scratch: &mut [f64],
    ) {
        macro_rules! fixed {
            ($d:literal, $c:literal) => {{
                let (h, g) = dense_normal::<$d, $c>(residual, jacobian, information);
                self.scatter(plan, k, h.as_flattened(), &g)
            }};
        }
        match (residual.len(), jacobian.len() / residual.len().max(1)) {
            // Chordal translations and 2D rotations, then the measurement factors.
            (1, 2) => fixed!(1, 2),
            (2, 4) => fixed!(2, 4),
            (2, 5) => fixed!(2, 5),
            (3, 3) => fixed!(3, 3),
            (3, 6) => fixed!(3, 6),
            (3, 9) => fixed!(3, 9),
            (6, 6) => fixed!(6, 6),
            (6, 12) => fixed!(6, 12),
            _ => {
                let (h, g) = dense_normal_any(residual, jacobian, information, scratch);
                self.scatter(plan, k, h, g)
            }
        }
    }

    /// Adds factor `k`'s dense `h = Jᵀ Ω J` (C×C column-major) and `g = Jᵀ Ω r` at the
    /// entries of its plan.
    fn scatter(&mut self, plan: &AssemblyPlan, k: usize, h: &[f64], g: &[f64]) {
        let val = self.h.val_mut();
        for &(slot, entry) in &plan.entries[plan.factor_entries[k]..plan.factor_entries[k + 1]] {
            val[slot as usize] += h[entry as usize];
        }
        for &(row, column) in &plan.gradient[plan.factor_gradient[k]..plan.factor_gradient[k + 1]] {
            self.g[row as usize] += g[column as usize];
        }
    }

    /// `xᵀ H x` from the stored lower triangle (off-diagonal entries count twice).
    pub fn quadratic_form(&self, x: &[f64]) -> f64 {
        let sym = self.h.symbolic();
        let (col_ptr, row_idx, val) = (sym.col_ptr(), sym.row_idx(), self.h.val());
        let mut total = 0.0;
        for (col, &xc) in x.iter().enumerate() {
            let (start, end) = (col_ptr[col], col_ptr[col + 1]);
            for (&row, &v) in row_idx[start..end].iter().zip(&val[start..end]) {
                let term = v * x[row] * xc;
                total += if row == col { term } else { 2.0 * term };
            }
        }
        total
    }

    /// The diagonal of `H`, in scalar order.
    pub fn diagonal(&self, out: &mut [f64]) {
        let val = self.h.val();
        for (o, &s) in out.iter_mut().zip(&self.diagonal_slots) {
            *o = val[s];
        }
    }

    /// Overwrites the diagonal of `H` (used for the LM damping `H + λ D`).
    pub fn set_diagonal(&mut self, diagonal: &[f64]) {
        let slots = &self.diagonal_slots;
        let val = self.h.val_mut();
        for (&s, &d) in slots.iter().zip(diagonal) {
            val[s] = d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense reference: H = Σ JᵀΩJ over the free variables.
    #[test]
    fn scatter_matches_dense_assembly() {
        let dims = [3, 2, 3, 3];
        let free = [true, true, false, true];
        let factors: Vec<Vec<usize>> =
            vec![vec![0, 1], vec![3, 0], vec![2, 3], vec![1, 3, 0], vec![1]];
        let (mut ne, plan) =
            NormalEquations::new(&dims, &free, factors.iter().map(|f| f.as_slice()));
        let n = ne.dim();
        assert_eq!(n, 8);
        let mut dense_h = nalgebra::DMatrix::<f64>::zeros(n, n);
        let mut dense_g = nalgebra::DVector::<f64>::zeros(n);
        let mut next = crate::test_support::unit_sequence(1.0);
        for (k, vars) in factors.iter().enumerate() {
            let d = 4;
            let cols: usize = vars.iter().map(|&v| dims[v]).sum();
            let j = nalgebra::DMatrix::<f64>::from_fn(d, cols, |_, _| next());
            let a = nalgebra::DMatrix::<f64>::from_fn(d, d, |_, _| next());
            let omega = &a * a.transpose() + nalgebra::DMatrix::identity(d, d);
            let r = nalgebra::DVector::<f64>::from_fn(d, |_, _| next());
            let mut w = vec![0.0; NormalEquations::scratch_len(d, cols)];
            ne.accumulate(
                &plan,
                k,
                r.as_slice(),
                j.as_slice(),
                omega.as_slice(),
                &mut w,
            );
            // Dense: select the free columns into global positions.
            let mut jg = nalgebra::DMatrix::<f64>::zeros(d, n);
            let mut col = 0;
            for &v in vars {
                if let Some(o) = ne.offset(v) {
                    jg.columns_mut(o, dims[v])
                        .copy_from(&j.columns(col, dims[v]));
                }
                col += dims[v];
            }
            dense_h += jg.transpose() * &omega * &jg;
            dense_g += jg.transpose() * &omega * &r;
        }
        let h = ne.hessian();
        let mut sparse_lower = nalgebra::DMatrix::<f64>::zeros(n, n);
        for c in 0..n {
            let range = h.symbolic().col_ptr()[c]..h.symbolic().col_ptr()[c + 1];
            for p in range {
                sparse_lower[(h.symbolic().row_idx()[p], c)] += h.val()[p];
            }
        }
        for r in 0..n {
            for c in 0..=r {
                assert!(
                    (sparse_lower[(r, c)] - dense_h[(r, c)]).abs() < 1e-12,
                    "({r},{c})"
                );
            }
        }
        assert!((nalgebra::DVector::from_column_slice(ne.gradient()) - dense_g).norm() < 1e-12);
    }
}
