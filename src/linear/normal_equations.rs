//! Block-sparse normal equations `H = Σ Jᵀ Ω J`, `g = Σ Jᵀ Ω r`, stored as the lower triangle
//! of a CSC matrix whose pattern never changes. Every block of every factor gets, once, where
//! its entries go (a start and a step per column, [`AssemblyPlan`]), so assembly is a dense
//! product per factor and a scatter-add.
//!
//! Variables to be eliminated by Schur complement (landmarks, [`NormalEquations::with_eliminated`])
//! are not in the CSC pattern: each has its own dense blocks after the CSC values — `H_ll`
//! and its kept neighbours' `H_pl` stacked — so that the reduction reads one contiguous run
//! per landmark, and the CSC pattern is already that of the reduced system (the fill the
//! landmarks cause included).

use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};

use super::assembly::AssemblyPlan;
use super::compressed_lists::CompressedLists;

/// A variable whose blocks are stored densely for the Schur complement.
///
/// `H_ll` (`dim × dim`, column-major, lower triangle assembled) is at `values[start..]`, then
/// `H_{·l}`: the blocks `H_pl` of its kept neighbours `p`, stacked in variable order (`rows ×
/// dim`, row-major), at `values[start + dim²..]`.
pub struct EliminatedBlock {
    /// Its scalar offset in `δ`.
    pub offset: usize,
    /// Its tangent dimension.
    pub dim: usize,
    /// Where its `H_ll` starts in [`NormalEquations::values`].
    pub start: usize,
    /// Scalar size of its kept neighbours together.
    pub rows: usize,
    neighbours: (usize, usize),
}

/// Block structure of the free variables and the CSC storage of the lower triangle of `H`.
pub struct NormalEquations {
    /// Scalar offset of each variable, `None` for a fixed one.
    pub(super) offsets: Vec<Option<usize>>,
    pub(super) dims: Vec<usize>,
    /// For each kept variable `j`, the free kept variables `i > j` that share a factor or an
    /// eliminated neighbour with it (sorted).
    pub(super) neighbours: CompressedLists,
    /// For each variable `j` and its `k`-th neighbour (at `neighbours.start(j) + k`), the
    /// scalar rows of the neighbours before it: where that neighbour's rows start below `j`'s
    /// diagonal block in each column.
    pub(super) neighbour_rows: Vec<usize>,
    /// The CSC pattern of the kept variables (eliminated ones have empty columns).
    pub(super) symbolic: SymbolicSparseColMat<usize>,
    /// The CSC values (`csc_len` of them), then the eliminated variables' dense blocks.
    pub(super) values: Vec<f64>,
    pub(super) csc_len: usize,
    pub(super) g: Vec<f64>,
    /// Index into `values` of every diagonal entry, in scalar order.
    pub(super) diagonal_slots: Vec<usize>,
    pub(super) eliminated: Vec<EliminatedBlock>,
    /// Per variable, its index in `eliminated` (`NOT_ELIMINATED` if kept).
    pub(super) eliminated_index: Vec<usize>,
    /// `(kept neighbour, its first row in the stacked H_{·l})` of each eliminated variable.
    pub(super) eliminated_neighbours: Vec<(usize, usize)>,
    /// Stored entries of the lower triangle of the full `H` (fill of the reduction excluded).
    pub(super) hessian_nonzeros: usize,
    /// Scalar unknowns held at a zero step (partial gauge), and the value indices of every
    /// stored entry in their rows and columns.
    pub(super) pinned: Vec<usize>,
    pub(super) pinned_slots: Vec<usize>,
}

/// `eliminated_index` of a kept variable.
pub(super) const NOT_ELIMINATED: usize = usize::MAX;

impl NormalEquations {
    /// The pattern of `H` for variables of the given tangent `dims`, with `free[v] == false`
    /// for fixed variables, and factors connecting `factor_vars` (dense variable indices).
    /// Returns the structure and the assembly plan of the factors, in order.
    pub fn new<'a>(
        dims: &[usize],
        free: &[bool],
        factor_vars: impl Iterator<Item = &'a [usize]> + Clone,
    ) -> (Self, AssemblyPlan) {
        Self::with_eliminated(dims, free, &[], factor_vars)
    }

    /// [`NormalEquations::new`] with the free variables `eliminated[v]` stored as dense
    /// blocks for the Schur complement (module docs); an empty `eliminated` eliminates
    /// nothing.
    ///
    /// # Panics
    ///
    /// If a factor joins two eliminated variables (`choose_eliminated` never picks such).
    pub fn with_eliminated<'a>(
        dims: &[usize],
        free: &[bool],
        eliminated: &[bool],
        factor_vars: impl Iterator<Item = &'a [usize]> + Clone,
    ) -> (Self, AssemblyPlan) {
        let this = Self::pattern(dims, free, eliminated, factor_vars.clone());
        let plan = this.plan(factor_vars);
        (this, plan)
    }

    /// The pattern alone, for a system whose values are written directly (the Schur
    /// complement's reduced system) rather than assembled from factors.
    pub(super) fn pattern<'a>(
        dims: &[usize],
        free: &[bool],
        eliminated: &[bool],
        factor_vars: impl Iterator<Item = &'a [usize]>,
    ) -> Self {
        let nv = dims.len();
        let is_eliminated = |v: usize| eliminated.get(v).copied().unwrap_or(false);
        let mut offsets = vec![None; nv];
        let mut n = 0;
        for v in 0..nv {
            if free[v] {
                offsets[v] = Some(n);
                n += dims[v];
            }
        }
        let (mut neighbours, eliminated_adjacent) =
            block_adjacency(nv, free, &is_eliminated, factor_vars);
        let kept = |j: usize| offsets[j].is_some() && !is_eliminated(j);
        let lower_entries = |neighbours: &CompressedLists| -> usize {
            (0..nv)
                .filter(|&j| kept(j))
                .map(|j| {
                    let below: usize = neighbours.list(j).iter().map(|&i| dims[i]).sum();
                    dims[j] * (dims[j] + 1) / 2 + dims[j] * below
                })
                .sum()
        };
        let mut hessian_nonzeros = lower_entries(&neighbours);
        if eliminated.iter().any(|&e| e) {
            for v in 0..nv {
                for &p in eliminated_adjacent.list(v) {
                    hessian_nonzeros += dims[v] * dims[p];
                }
            }
            neighbours = with_reduction_fill(&neighbours, &eliminated_adjacent);
        }
        // Per neighbour, the scalar rows of its list's neighbours before it.
        let mut neighbour_rows = Vec::with_capacity(neighbours.items().len());
        for j in 0..nv {
            let mut rows = 0;
            for &i in neighbours.list(j) {
                neighbour_rows.push(rows);
                rows += dims[i];
            }
        }
        // Column pointers and row indices of the lower triangle, variable by variable.
        let csc_len = lower_entries(&neighbours);
        // The eliminated variables' blocks follow the CSC values.
        let mut blocks = Vec::new();
        let mut eliminated_index = vec![NOT_ELIMINATED; nv];
        let mut eliminated_neighbours = Vec::new();
        let mut len = csc_len;
        for v in (0..nv).filter(|&v| offsets[v].is_some() && is_eliminated(v)) {
            let first = eliminated_neighbours.len();
            let mut rows = 0;
            for &p in eliminated_adjacent.list(v) {
                eliminated_neighbours.push((p, rows));
                rows += dims[p];
            }
            let dim = dims[v];
            eliminated_index[v] = blocks.len();
            blocks.push(EliminatedBlock {
                offset: offsets[v].expect("free"),
                dim,
                start: len,
                rows,
                neighbours: (first, eliminated_neighbours.len()),
            });
            hessian_nonzeros += dim * (dim + 1) / 2;
            len += dim * dim + rows * dim;
        }
        let (symbolic, diagonal_slots) = lower_csc(
            n,
            csc_len,
            dims,
            &offsets,
            &neighbours,
            &blocks,
            &eliminated_index,
        );
        Self {
            offsets,
            dims: dims.to_vec(),
            neighbours,
            neighbour_rows,
            symbolic,
            values: vec![0.0; len],
            csc_len,
            g: vec![0.0; n],
            diagonal_slots,
            eliminated: blocks,
            eliminated_index,
            eliminated_neighbours,
            hessian_nonzeros,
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
        let is_pinned = |scalar: usize| self.pinned.binary_search(&scalar).is_ok();
        let (col_ptr, row_idx) = (self.symbolic.col_ptr(), self.symbolic.row_idx());
        for col in 0..self.g.len() {
            let col_pinned = is_pinned(col);
            let (start, end) = (col_ptr[col], col_ptr[col + 1]);
            for (slot, &row) in (start..end).zip(&row_idx[start..end]) {
                if col_pinned || is_pinned(row) {
                    self.pinned_slots.push(slot);
                }
            }
        }
        // The dense blocks: H_ll's rows and columns of a pinned landmark scalar, and the rows of
        // H_{·l} of a pinned neighbour scalar or its columns of a pinned landmark scalar.
        for block in &self.eliminated {
            let (d, stacked) = (block.dim, block.start + block.dim * block.dim);
            for c in 0..d {
                for r in 0..d {
                    if is_pinned(block.offset + r) || is_pinned(block.offset + c) {
                        self.pinned_slots.push(block.start + c * d + r);
                    }
                }
            }
            for &(p, row) in &self.eliminated_neighbours[block.neighbours.0..block.neighbours.1] {
                let op = self.offsets[p].expect("kept neighbours are free");
                for r in 0..self.dims[p] {
                    for k in 0..d {
                        if is_pinned(op + r) || is_pinned(block.offset + k) {
                            self.pinned_slots.push(stacked + (row + r) * d + k);
                        }
                    }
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
        let val = &mut self.values;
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
        let below_diagonal = self.below_diagonal(i, j);
        let col_ptr = self.symbolic.col_ptr();
        (0..self.dims[j]).map(move |c| col_ptr[oj + c] + below_diagonal - c)
    }

    /// Where block `(i, j)` (`i ≥ j`, both kept) starts in each column `c` of `j`, counted from
    /// that column's diagonal entry plus `c`: row 0 of the block in column `c` is at
    /// `col_ptr[o_j + c] + below − c` ([`NormalEquations::column_slots`]). Column `c` stores the
    /// diagonal block's `d_j − c` rows first, then the neighbours' blocks in order, so `below`
    /// is `d_j` plus the rows of the neighbours before `i` (0 for `i == j`).
    pub(super) fn below_diagonal(&self, i: usize, j: usize) -> usize {
        if i == j {
            return 0;
        }
        let pos = self
            .neighbours
            .list(j)
            .binary_search(&i)
            .expect("block is in the pattern");
        self.dims[j] + self.neighbour_rows[self.neighbours.start(j) + pos]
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
    pub fn hessian(&self) -> SparseColMatRef<'_, usize, f64> {
        SparseColMatRef::new(self.symbolic.as_ref(), &self.values[..self.csc_len])
    }

    /// Entries of the lower triangle of `H`, eliminated variables' blocks included (and the
    /// pattern's fill for them excluded).
    pub fn hessian_nonzeros(&self) -> usize {
        self.hessian_nonzeros
    }

    /// The variables stored as dense blocks ([`NormalEquations::with_eliminated`]).
    pub fn eliminated(&self) -> &[EliminatedBlock] {
        &self.eliminated
    }

    /// `(kept neighbour, its first row in H_{·l})` for each kept neighbour of `block`.
    pub fn eliminated_neighbours(&self, block: &EliminatedBlock) -> &[(usize, usize)] {
        &self.eliminated_neighbours[block.neighbours.0..block.neighbours.1]
    }

    /// All stored values: the CSC values of [`NormalEquations::hessian`], then the eliminated
    /// variables' blocks at [`EliminatedBlock::start`].
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Where block `H[a, b]` (`a ≥ b`, one of them eliminated; `a == b` for `H_ll`) is in
    /// the dense blocks: entry (row `r` of `a`, column `c` of `b`) is at `base + r·rs + c·cs`,
    /// returned as `(base, rs, cs)`.
    pub(super) fn block_layout(&self, a: usize, b: usize) -> (usize, usize, usize) {
        let (la, lb) = (self.eliminated_index[a], self.eliminated_index[b]);
        let (block, kept, landmark_rows) = if la != NOT_ELIMINATED {
            (&self.eliminated[la], b, true)
        } else {
            (&self.eliminated[lb], a, false)
        };
        let d = block.dim;
        if a == b {
            return (block.start, 1, d);
        }
        let neighbours = self.eliminated_neighbours(block);
        let pos = neighbours
            .binary_search_by_key(&kept, |&(p, _)| p)
            .expect("kept neighbour of the eliminated variable");
        // H_{·l} is row-major over the kept rows: entry (kept row, landmark column).
        let base = block.start + d * d + neighbours[pos].1 * d;
        if landmark_rows {
            (base, 1, d)
        } else {
            (base, d, 1)
        }
    }

    /// `g`.
    pub fn gradient(&self) -> &[f64] {
        &self.g
    }

    /// Free variables `i > j` sharing a factor with `j` (the block graph's lower pattern), for
    /// every free `j`; with eliminated variables, the kept ones only, with the fill of their
    /// elimination.
    pub fn block_neighbours(&self) -> impl Iterator<Item = (usize, &[usize])> {
        (0..self.neighbours.len())
            .filter(|&v| self.offsets[v].is_some() && self.eliminated_index[v] == NOT_ELIMINATED)
            .map(|v| (v, self.neighbours.list(v)))
    }

    /// The tangent dimension of every variable.
    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    /// The values of `H`'s lower triangle, for the Schur reduction that writes them directly,
    /// with the column pointers that locate them.
    pub(super) fn values_mut(&mut self) -> (&[usize], &mut [f64]) {
        (self.symbolic.col_ptr(), &mut self.values[..self.csc_len])
    }

    /// Zeroes `H` and `g`, keeping the pattern.
    pub fn clear(&mut self) {
        self.values.fill(0.0);
        self.g.fill(0.0);
    }

    /// `xᵀ H x` from the stored lower triangle (off-diagonal entries count twice) and the
    /// eliminated variables' blocks.
    pub fn quadratic_form(&self, x: &[f64]) -> f64 {
        let sym = &self.symbolic;
        let (col_ptr, row_idx, val) = (sym.col_ptr(), sym.row_idx(), &self.values);
        let mut total = 0.0;
        for (col, &xc) in x.iter().enumerate() {
            let (start, end) = (col_ptr[col], col_ptr[col + 1]);
            for (&row, &v) in row_idx[start..end].iter().zip(&val[start..end]) {
                let term = v * x[row] * xc;
                total += if row == col { term } else { 2.0 * term };
            }
        }
        for block in &self.eliminated {
            let (d, xl) = (block.dim, &x[block.offset..block.offset + block.dim]);
            for c in 0..d {
                for r in c..d {
                    let term = val[block.start + c * d + r] * xl[r] * xl[c];
                    total += if r == c { term } else { 2.0 * term };
                }
            }
            let stacked = &val[block.start + d * d..block.start + d * d + block.rows * d];
            for &(p, row) in self.eliminated_neighbours(block) {
                let op = self.offsets[p].expect("kept neighbours are free");
                for (r, &xp) in x[op..op + self.dims[p]].iter().enumerate() {
                    let h = &stacked[(row + r) * d..(row + r + 1) * d];
                    total += 2.0 * xp * h.iter().zip(xl).map(|(h, x)| h * x).sum::<f64>();
                }
            }
        }
        total
    }

    /// The diagonal of `H`, in scalar order.
    pub fn diagonal(&self, out: &mut [f64]) {
        let val = &self.values;
        for (o, &s) in out.iter_mut().zip(&self.diagonal_slots) {
            *o = val[s];
        }
    }

    /// Overwrites the diagonal of `H` (used for the LM damping `H + λ D`).
    pub fn set_diagonal(&mut self, diagonal: &[f64]) {
        let slots = &self.diagonal_slots;
        let val = &mut self.values;
        for (&s, &d) in slots.iter().zip(diagonal) {
            val[s] = d;
        }
    }
}

/// Each kept variable's kept neighbours after it (`(j, i > j)` pairs) and each eliminated
/// variable's kept neighbours, from every factor's pairs of free variables.
///
/// # Panics
/// If a factor joins two eliminated variables.
fn block_adjacency<'a>(
    nv: usize,
    free: &[bool],
    is_eliminated: &dyn Fn(usize) -> bool,
    factor_vars: impl Iterator<Item = &'a [usize]>,
) -> (CompressedLists, CompressedLists) {
    let (mut kept_pairs, mut eliminated_pairs) = (Vec::new(), Vec::new());
    for vars in factor_vars {
        for &a in vars {
            for &b in vars {
                if a <= b || !free[a] || !free[b] {
                    continue;
                }
                match (is_eliminated(a), is_eliminated(b)) {
                    (false, false) => kept_pairs.push((b, a)),
                    (true, false) => eliminated_pairs.push((a, b)),
                    (false, true) => eliminated_pairs.push((b, a)),
                    (true, true) => panic!("a factor joins two eliminated variables"),
                }
            }
        }
    }
    let mut neighbours = CompressedLists::from_pairs(nv, &kept_pairs);
    let mut eliminated_adjacent = CompressedLists::from_pairs(nv, &eliminated_pairs);
    neighbours.sort_and_dedup();
    eliminated_adjacent.sort_and_dedup();
    (neighbours, eliminated_adjacent)
}

/// `neighbours` with the fill of the reduction: every pair of an eliminated variable's kept
/// neighbours.
fn with_reduction_fill(
    neighbours: &CompressedLists,
    eliminated_adjacent: &CompressedLists,
) -> CompressedLists {
    let nv = eliminated_adjacent.len();
    let mut kept_pairs: Vec<(usize, usize)> = neighbours.pairs().collect();
    for v in 0..nv {
        let list = eliminated_adjacent.list(v);
        for (k, &p) in list.iter().enumerate() {
            kept_pairs.extend(list[k + 1..].iter().map(|&q| (p, q)));
        }
    }
    let mut filled = CompressedLists::from_pairs(nv, &kept_pairs);
    filled.sort_and_dedup();
    filled
}

/// The lower triangle's column pointers and row indices, variable by variable (an
/// eliminated variable's columns are empty: its block is stored densely), and the value slot
/// of each scalar unknown's diagonal entry.
fn lower_csc(
    n: usize,
    csc_len: usize,
    dims: &[usize],
    offsets: &[Option<usize>],
    neighbours: &CompressedLists,
    blocks: &[EliminatedBlock],
    eliminated_index: &[usize],
) -> (SymbolicSparseColMat<usize>, Vec<usize>) {
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::with_capacity(csc_len);
    let mut diagonal_slots = Vec::with_capacity(n);
    col_ptr.push(0usize);
    for j in 0..dims.len() {
        let Some(oj) = offsets[j] else { continue };
        if let Some(block) = blocks.get(eliminated_index[j]) {
            let d = block.dim;
            diagonal_slots.extend((0..d).map(|c| block.start + c * d + c));
            col_ptr.extend(std::iter::repeat_n(row_idx.len(), d));
            continue;
        }
        for c in 0..dims[j] {
            diagonal_slots.push(row_idx.len());
            row_idx.extend(oj + c..oj + dims[j]);
            for &i in neighbours.list(j) {
                let oi = offsets[i].expect("neighbours are free");
                row_idx.extend(oi..oi + dims[i]);
            }
            col_ptr.push(row_idx.len());
        }
    }
    debug_assert_eq!(csc_len, row_idx.len());
    (
        SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx),
        diagonal_slots,
    )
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
