//! Block-sparse normal equations `H = Σ Jᵀ Ω J`, `g = Σ Jᵀ Ω r`, stored as the lower triangle
//! of a CSC matrix whose pattern never changes. Every factor gets, once, the slot of each of
//! its blocks' columns in the value array, so assembly is a scatter-add with no search.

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

/// One stored block of a factor's contribution: `H[row var, col var] += J_rowᵀ Ω J_col`.
#[derive(Clone, Copy, Debug)]
struct PlannedBlock {
    /// First Jacobian column of the row / column variable within the factor's Jacobian.
    row_jcol: usize,
    col_jcol: usize,
    row_dim: usize,
    col_dim: usize,
    diagonal: bool,
    /// Where this block's column slots start in `AssemblyPlan::slots`.
    slots: usize,
}

/// Where each factor's blocks and gradient entries go, computed once per pattern.
#[derive(Default)]
pub struct AssemblyPlan {
    blocks: Vec<PlannedBlock>,
    factor_blocks: Vec<usize>,
    /// For column `c` of a block: index in `h.val` of the entry in row 0 of the block.
    slots: Vec<usize>,
    /// `(first Jacobian column, scalar offset, dim)` of each free variable of each factor.
    gradient: Vec<(usize, usize, usize)>,
    factor_gradient: Vec<usize>,
}

/// `aᵀ b` for two columns of `D` entries (`D == 0`: any length). With `D` known the slices
/// are viewed as arrays, so the loop unrolls with no bounds checks.
#[inline(always)]
fn dot_product<const D: usize>(a: &[f64], b: &[f64]) -> f64 {
    match (<&[f64; D]>::try_from(a), <&[f64; D]>::try_from(b)) {
        (Ok(a), Ok(b)) if D > 0 => (0..D).map(|i| a[i] * b[i]).sum(),
        _ => a.iter().zip(b).map(|(x, y)| x * y).sum(),
    }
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
        let (mut factors, mut blocks, mut slot_count, mut gradient) = (0, 0, 0, 0);
        for vars in factor_vars.clone() {
            factors += 1;
            for (p, &a) in vars.iter().enumerate() {
                if self.offsets[a].is_none() {
                    continue;
                }
                gradient += 1;
                for &b in vars[..=p].iter().filter(|&&b| self.offsets[b].is_some()) {
                    blocks += 1;
                    slot_count += self.dims[a.min(b)];
                }
            }
        }
        let mut plan = AssemblyPlan {
            blocks: Vec::with_capacity(blocks),
            factor_blocks: Vec::with_capacity(factors + 1),
            slots: Vec::with_capacity(slot_count),
            gradient: Vec::with_capacity(gradient),
            factor_gradient: Vec::with_capacity(factors + 1),
        };
        let mut jcols = Vec::new();
        for vars in factor_vars {
            plan.factor_blocks.push(plan.blocks.len());
            plan.factor_gradient.push(plan.gradient.len());
            jcols.clear();
            jcols.extend(vars.iter().scan(0, |acc, &v| {
                let c = *acc;
                *acc += self.dims[v];
                Some(c)
            }));
            for (p, &a) in vars.iter().enumerate() {
                let Some(oa) = self.offsets[a] else { continue };
                plan.gradient.push((jcols[p], oa, self.dims[a]));
                for (q, &b) in vars.iter().enumerate() {
                    // Store each unordered pair once, as the lower block (row var index ≥ col var index).
                    if self.offsets[b].is_none()
                        || a < b
                        || (a == b && p != q)
                        || (a != b && p == q)
                    {
                        continue;
                    }
                    let slots = plan.slots.len();
                    plan.slots.extend(self.column_slots(a, b));
                    plan.blocks.push(PlannedBlock {
                        row_jcol: jcols[p],
                        col_jcol: jcols[q],
                        row_dim: self.dims[a],
                        col_dim: self.dims[b],
                        diagonal: a == b,
                        slots,
                    });
                }
            }
        }
        plan.factor_blocks.push(plan.blocks.len());
        plan.factor_gradient.push(plan.gradient.len());
        debug_assert_eq!((plan.blocks.len(), plan.slots.len()), (blocks, slot_count));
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

    /// Adds factor `k`'s `Jᵀ Ω J` and `Jᵀ Ω r`. `jacobian` is D×C column-major, `information`
    /// D×D column-major, `weighted` a scratch of length D·C that receives `Ω J`.
    pub fn accumulate(
        &mut self,
        plan: &AssemblyPlan,
        k: usize,
        residual: &[f64],
        jacobian: &[f64],
        information: &[f64],
        weighted: &mut [f64],
    ) {
        let args = (plan, k, residual, jacobian, information, weighted);
        match residual.len() {
            1 => self.accumulate_rows::<1>(args),
            2 => self.accumulate_rows::<2>(args),
            3 => self.accumulate_rows::<3>(args),
            6 => self.accumulate_rows::<6>(args),
            12 => self.accumulate_rows::<12>(args),
            _ => self.accumulate_rows::<0>(args),
        }
    }

    /// [`NormalEquations::accumulate`] with `D` residual rows known at compile time, so the
    /// short dot products unroll (`D == 0`: any number of rows).
    #[allow(clippy::type_complexity)]
    fn accumulate_rows<const D: usize>(
        &mut self,
        (plan, k, residual, jacobian, information, weighted): (
            &AssemblyPlan,
            usize,
            &[f64],
            &[f64],
            &[f64],
            &mut [f64],
        ),
    ) {
        let d = if D == 0 { residual.len() } else { D };
        let dot = dot_product::<D>;
        // Index loops over columns of exactly `d` entries: with `D` known they unroll.
        fn nth(m: &[f64], d: usize, c: usize) -> &[f64] {
            &m[c * d..][..d]
        }
        let column = |m, c| nth(m, d, c);
        // W = Ω J, column by column (Ω is symmetric, so its columns are its rows).
        let columns = jacobian.len() / d;
        for c in 0..columns {
            for i in 0..d {
                weighted[c * d + i] = dot(column(information, i), column(jacobian, c));
            }
        }
        let val = self.h.val_mut();
        for block in &plan.blocks[plan.factor_blocks[k]..plan.factor_blocks[k + 1]] {
            let slots = &plan.slots[block.slots..block.slots + block.col_dim];
            for (cc, &s) in slots.iter().enumerate() {
                let w = column(weighted, block.col_jcol + cc);
                let first = if block.diagonal { cc } else { 0 };
                for r in first..block.row_dim {
                    val[s + r] += dot(column(jacobian, block.row_jcol + r), w);
                }
            }
        }
        for &(jcol, offset, dim) in
            &plan.gradient[plan.factor_gradient[k]..plan.factor_gradient[k + 1]]
        {
            for c in 0..dim {
                self.g[offset + c] += dot(column(weighted, jcol + c), residual);
            }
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
        let mut seed = 1.0f64;
        let mut next = || {
            seed = (seed * 7919.0 + 0.12345).fract();
            seed - 0.5
        };
        for (k, vars) in factors.iter().enumerate() {
            let d = 4;
            let cols: usize = vars.iter().map(|&v| dims[v]).sum();
            let j = nalgebra::DMatrix::<f64>::from_fn(d, cols, |_, _| next());
            let a = nalgebra::DMatrix::<f64>::from_fn(d, d, |_, _| next());
            let omega = &a * a.transpose() + nalgebra::DMatrix::identity(d, d);
            let r = nalgebra::DVector::<f64>::from_fn(d, |_, _| next());
            let mut w = vec![0.0; d * cols];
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
