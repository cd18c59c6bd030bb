//! A left-looking sparse Cholesky `P H Pᵀ = L Lᵀ` over the variables' dense blocks, for sparse
//! factors (pose graphs up to city10000, point tracks, the chordal start's systems): there
//! every column of `L` holds a few blocks, and a scalar (simplicial) factorisation spends most
//! of its time on index work. Here `L` is stored
//! by blocks — block column `j` as its diagonal block, then its row blocks, each a contiguous
//! column-major `d_i × d_j` array — and every update is a product of small dense blocks whose
//! size is known at compile time when all variables share one dimension (1, 2, 3 or 6).
//!
//! Column `j`: `L_{·j} = (H_{·j} − Σ_{k<j, L_jk ≠ 0} L_{·k} L_jkᵀ)`, then `L_jj = chol(·)` and
//! `L_ij ← L_ij L_jj⁻ᵀ` below it. The columns `k` that update `j` are found with the classic
//! linked lists: each finished column waits in the list of its next row.

use super::error::LinearError;
use super::normal_equations::NormalEquations;
use super::vectorize::vectorized;

/// No column (the end of a linked list).
const NONE: usize = usize::MAX;

/// The symbolic structure of `L` by blocks and its values.
pub(super) struct BlockCholesky {
    /// Per pivot block `p`: its variable, its dimension, its unknowns' offset in the normal
    /// equations and in the elimination order.
    order: Vec<usize>,
    dims: Vec<usize>,
    offsets: Vec<usize>,
    starts: Vec<usize>,
    /// Block column `p`'s row blocks (sorted positions `> p`): `rows[row_ptr[p]..row_ptr[p + 1]]`,
    /// each stored from `values[block_at[t]]`.
    row_ptr: Vec<usize>,
    rows: Vec<usize>,
    block_at: Vec<usize>,
    /// Block column `p`, its panel (the diagonal block first), spans
    /// `values[panel_ptr[p]..panel_ptr[p + 1]]`.
    panel_ptr: Vec<usize>,
    values: Vec<f64>,
    /// `(index in values, index in H's values)` of every stored entry of `H`'s lower triangle
    /// (planned with the values, at the first factorisation).
    load: Vec<(u32, u32)>,
    /// All blocks of one dimension (the unrolled kernels apply), or 0.
    uniform_dim: usize,
    /// Scratch of the numeric factorisation: the linked lists and the row map.
    head: Vec<usize>,
    next: Vec<usize>,
    cursor: Vec<usize>,
    position: Vec<usize>,
    /// The permuted right-hand side of a solve.
    work: Vec<f64>,
    factored: bool,
}

impl BlockCholesky {
    /// The structure of `L` for `ne`'s pattern eliminated in the order `blocks` (variables).
    pub fn analyse(ne: &NormalEquations, blocks: &[usize]) -> Self {
        let n = blocks.len();
        let var_dims = ne.dims();
        let mut position = vec![NONE; var_dims.len()];
        for (p, &v) in blocks.iter().enumerate() {
            position[v] = p;
        }
        // The lower pattern of the permuted block matrix, by column (counted, then filled).
        let mut lower_ptr = vec![0usize; n + 1];
        for (v, neighbours) in ne.block_neighbours() {
            for &a in neighbours {
                lower_ptr[position[v].min(position[a]) + 1] += 1;
            }
        }
        for j in 0..n {
            lower_ptr[j + 1] += lower_ptr[j];
        }
        let mut lower = vec![0usize; lower_ptr[n]];
        let mut fill = lower_ptr.clone();
        for (v, neighbours) in ne.block_neighbours() {
            for &a in neighbours {
                let (p, q) = (position[v], position[a]);
                lower[fill[p.min(q)]] = p.max(q);
                fill[p.min(q)] += 1;
            }
        }
        // struct(L_j) = struct(H_{·j}) ∪ ⋃_{children c} struct(L_c) \ {j}; the parent of j is
        // the first row of its column. Children are linked lists: first child, next sibling.
        let (mut first_child, mut sibling) = (vec![NONE; n], vec![NONE; n]);
        let mut row_ptr = Vec::with_capacity(n + 1);
        let mut rows: Vec<usize> = Vec::with_capacity(lower.len());
        let mut mark = fill;
        mark.fill(NONE);
        row_ptr.push(0);
        for j in 0..n {
            let start = rows.len();
            mark[j] = j;
            for &i in &lower[lower_ptr[j]..lower_ptr[j + 1]] {
                if mark[i] != j {
                    mark[i] = j;
                    rows.push(i);
                }
            }
            let mut c = first_child[j];
            while c != NONE {
                for t in row_ptr[c]..row_ptr[c + 1] {
                    let i = rows[t];
                    if mark[i] != j {
                        mark[i] = j;
                        rows.push(i);
                    }
                }
                c = sibling[c];
            }
            rows[start..].sort_unstable();
            if let Some(&parent) = rows.get(start) {
                sibling[j] = first_child[parent];
                first_child[parent] = j;
            }
            row_ptr.push(rows.len());
        }
        drop((lower, first_child, sibling, mark));
        let dims: Vec<usize> = blocks.iter().map(|&v| var_dims[v]).collect();
        let offsets: Vec<usize> = blocks
            .iter()
            .map(|&v| ne.offset(v).expect("ordered variables are free"))
            .collect();
        let starts = dims
            .iter()
            .scan(0, |next, &d| {
                let s = *next;
                *next += d;
                Some(s)
            })
            .collect();
        let mut block_at = Vec::with_capacity(rows.len());
        let mut panel_ptr = Vec::with_capacity(n + 1);
        let mut next_value = 0;
        for j in 0..n {
            panel_ptr.push(next_value);
            next_value += dims[j] * dims[j];
            for &i in &rows[row_ptr[j]..row_ptr[j + 1]] {
                block_at.push(next_value);
                next_value += dims[i] * dims[j];
            }
        }
        panel_ptr.push(next_value);
        Self {
            uniform_dim: if dims.windows(2).all(|w| w[0] == w[1]) {
                dims.first().copied().unwrap_or(0)
            } else {
                0
            },
            order: blocks.to_vec(),
            dims,
            offsets,
            starts,
            row_ptr,
            rows,
            block_at,
            values: Vec::new(),
            load: Vec::new(),
            head: vec![NONE; n],
            next: vec![NONE; n],
            cursor: vec![0; n],
            position: vec![0; n],
            work: Vec::new(),
            factored: false,
            panel_ptr,
        }
    }

    /// Where each stored entry of `H` goes in the panels: block `(a, v)` of `H` (`a ≥ v` as
    /// variables) is block `(pa, pv)` of the permuted matrix, below the diagonal as it is when
    /// `pa > pv`, transposed into column `pa` otherwise.
    fn load_plan(&self, ne: &NormalEquations, position: &[usize]) -> Vec<(u32, u32)> {
        let index = |i: usize| u32::try_from(i).expect("H and L have fewer than 2³² entries");
        let mut load = Vec::with_capacity(ne.hessian().val().len());
        for (v, neighbours) in ne.block_neighbours() {
            let pv = position[v];
            let (base, d) = (self.panel_ptr[pv], self.dims[pv]);
            for (c, slot) in ne.column_slots(v, v).enumerate() {
                load.extend((c..d).map(|r| (index(base + r + d * c), index(slot + r))));
            }
            for &a in neighbours {
                let pa = position[a];
                let base = self.block_at[self.row_of(pv.min(pa), pv.max(pa))];
                let (da, dv) = (self.dims[pa], self.dims[pv]);
                for (c, slot) in ne.column_slots(a, v).enumerate() {
                    // Entry (row r of a, column c of v) of H: block (a, v) of L as it is, or
                    // its transpose in block (v, a).
                    load.extend((0..da).map(|r| {
                        let at = if pa > pv { r + da * c } else { c + dv * r };
                        (index(base + at), index(slot + r))
                    }));
                }
            }
        }
        load
    }

    /// The index in `rows` of row block `i` of column `j`.
    fn row_of(&self, j: usize, i: usize) -> usize {
        let range = self.row_ptr[j]..self.row_ptr[j + 1];
        range.start
            + self.rows[range]
                .binary_search(&i)
                .expect("the pattern of H is inside the pattern of L")
    }

    /// Values stored (each diagonal block in full).
    pub fn len(&self) -> usize {
        *self.panel_ptr.last().unwrap_or(&0)
    }

    /// Entries of `L`: the stored values but the diagonal blocks' upper triangles.
    pub fn factor_entries(&self) -> usize {
        self.len() - self.dims.iter().map(|d| d * (d - 1) / 2).sum::<usize>()
    }

    /// `Σ_c c²` over the scalar columns' entry counts `c` (column `c` of block column `j`
    /// has `h_j − c` entries, `h_j` the rows of its blocks).
    pub fn flops(&self) -> f64 {
        (0..self.dims.len())
            .map(|j| {
                let d = self.dims[j];
                let height = (self.panel_ptr[j + 1] - self.panel_ptr[j]) / d;
                (0..d).map(|c| ((height - c) as f64).powi(2)).sum::<f64>()
            })
            .sum()
    }

    /// Allocates the values and plans where `ne`'s entries go in them (at the first
    /// factorisation, so that an analysis not kept — the sparse Cholesky analyses the blocks'
    /// structure to choose between it and faer's — never pays for either).
    pub fn allocate(&mut self, ne: &NormalEquations) {
        let mut position = vec![NONE; ne.dims().len()];
        for (p, &v) in self.order.iter().enumerate() {
            position[v] = p;
        }
        self.load = self.load_plan(ne, &position);
        self.values = vec![0.0; self.len()];
    }

    /// Whether [`BlockCholesky::allocate`] has run.
    pub fn is_allocated(&self) -> bool {
        self.values.len() == self.len()
    }

    /// Scalar unknowns.
    pub fn unknowns(&self) -> usize {
        self.dims.iter().sum()
    }

    /// Factorises `H` (its current values in `ne`).
    pub fn factorize(&mut self, ne: &NormalEquations) -> Result<(), LinearError> {
        self.load_values(ne);
        // AVX2 pays for 6×6 blocks and for mixed ones (smallGrid3D's factorisations 5.4 →
        // 3.8 ms), not for blocks of 1 to 3 (M3500's 8.7 → 9.4 ms).
        match self.uniform_dim {
            1 => self.factorize_baseline::<1>(),
            2 => self.factorize_baseline::<2>(),
            3 => self.factorize_baseline::<3>(),
            6 => vectorized(Factorize::<6>(self)),
            _ => vectorized(Factorize::<0>(self)),
        }?;
        self.factored = true;
        Ok(())
    }

    /// `H`'s values into the panels, the fill zero.
    fn load_values(&mut self, ne: &NormalEquations) {
        self.factored = false;
        self.values.fill(0.0);
        let h = ne.hessian().val();
        for &(to, from) in &self.load {
            self.values[to as usize] = h[from as usize];
        }
    }

    /// [`BlockCholesky::factorize_with`] compiled for baseline x86-64 only.
    #[inline(never)]
    fn factorize_baseline<const D: usize>(&mut self) -> Result<(), LinearError> {
        self.factorize_with::<D>()
    }

    /// The left-looking factorisation, with every block `D × D` when `D > 0`.
    #[inline(always)]
    fn factorize_with<const D: usize>(&mut self) -> Result<(), LinearError> {
        let n = self.dims.len();
        self.head.fill(NONE);
        for j in 0..n {
            let (dj, base_j) = (self.dim::<D>(j), self.panel_ptr[j]);
            for t in self.row_ptr[j]..self.row_ptr[j + 1] {
                self.position[self.rows[t]] = self.block_at[t] - base_j;
            }
            self.position[j] = 0;
            // Updates from every finished column k with a block in row j.
            let mut k = self.head[j];
            while k != NONE {
                let following = self.next[k];
                let dk = self.dim::<D>(k);
                let first = self.cursor[k];
                let (values_k, panel_j) = {
                    let (before, after) = self.values.split_at_mut(base_j);
                    (&*before, &mut after[..self.panel_ptr[j + 1] - base_j])
                };
                let l_jk = &values_k[self.block_at[first]..][..dj * dk];
                // L_jk once per column k, as D columns when D is fixed.
                let l_jk_fixed: [[f64; D]; D] = if D > 0 {
                    let (columns, _) = l_jk.as_chunks::<D>();
                    std::array::from_fn(|m| columns[m])
                } else {
                    [[0.0; D]; D]
                };
                for t in first..self.row_ptr[k + 1] {
                    let i = self.rows[t];
                    let di = if D > 0 { D } else { self.dims[i] };
                    let l_ik = &values_k[self.block_at[t]..][..di * dk];
                    // L_ij −= L_ik L_jkᵀ (in the diagonal block's upper part too, never read).
                    let target = &mut panel_j[self.position[i]..][..di * dj];
                    if D > 0 {
                        subtract_product::<D, D, D>(target, l_ik, &l_jk_fixed);
                    } else {
                        subtract_product_any(target, l_ik, l_jk, (di, dj, dk));
                    }
                }
                self.cursor[k] = first + 1;
                if first + 1 < self.row_ptr[k + 1] {
                    let i = self.rows[first + 1];
                    self.next[k] = self.head[i];
                    self.head[i] = k;
                }
                k = following;
            }
            let panel = &mut self.values[base_j..self.panel_ptr[j + 1]];
            let (diagonal, below) = panel.split_at_mut(dj * dj);
            // L_jj = chol(diagonal block), by columns.
            for c in 0..dj {
                let pivot = diagonal[c + dj * c];
                if !(pivot > 0.0 && pivot.is_finite()) {
                    return Err(LinearError::NotPositiveDefinite {
                        column: self.offsets[j] + c,
                    });
                }
                let root = pivot.sqrt();
                for x in &mut diagonal[c + dj * c..dj * (c + 1)] {
                    *x /= root;
                }
                for m in c + 1..dj {
                    let factor = diagonal[m + dj * c];
                    let (left, right) = diagonal.split_at_mut(dj * m);
                    for (x, s) in right[m..dj].iter_mut().zip(&left[dj * c + m..dj * (c + 1)]) {
                        *x -= s * factor;
                    }
                }
            }
            // Every row block X ← X L_jj⁻ᵀ, column by column.
            for t in self.row_ptr[j]..self.row_ptr[j + 1] {
                let di = if D > 0 { D } else { self.dims[self.rows[t]] };
                let block = &mut below[self.block_at[t] - base_j - dj * dj..][..di * dj];
                for c in 0..dj {
                    let (done, rest) = block.split_at_mut(di * c);
                    let column = &mut rest[..di];
                    for m in 0..c {
                        let l = diagonal[c + dj * m];
                        for (x, s) in column.iter_mut().zip(&done[di * m..di * (m + 1)]) {
                            *x -= s * l;
                        }
                    }
                    let pivot = diagonal[c + dj * c];
                    for x in column.iter_mut() {
                        *x /= pivot;
                    }
                }
            }
            if self.row_ptr[j] < self.row_ptr[j + 1] {
                let i = self.rows[self.row_ptr[j]];
                self.cursor[j] = self.row_ptr[j];
                self.next[j] = self.head[i];
                self.head[i] = j;
            }
        }
        Ok(())
    }

    /// The dimension of block `p` (`D` when fixed).
    #[inline(always)]
    fn dim<const D: usize>(&self, p: usize) -> usize {
        if D > 0 { D } else { self.dims[p] }
    }

    /// Solves `H x = b` in place with the last factorisation.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) {
        assert!(
            self.factored,
            "solve_in_place called before a successful factorize"
        );
        let mut work = std::mem::take(&mut self.work);
        work.resize(rhs.len(), 0.0);
        for p in 0..self.dims.len() {
            let (d, s, o) = (self.dims[p], self.starts[p], self.offsets[p]);
            work[s..s + d].copy_from_slice(&rhs[o..o + d]);
        }
        // As in `factorize`: AVX2 for 6×6 and mixed blocks only.
        match self.uniform_dim {
            1 => self.substitute_baseline::<1>(&mut work),
            2 => self.substitute_baseline::<2>(&mut work),
            3 => self.substitute_baseline::<3>(&mut work),
            6 => vectorized(Substitute::<6>(self, &mut work)),
            _ => vectorized(Substitute::<0>(self, &mut work)),
        }
        for p in 0..self.dims.len() {
            let (d, s, o) = (self.dims[p], self.starts[p], self.offsets[p]);
            rhs[o..o + d].copy_from_slice(&work[s..s + d]);
        }
        self.work = work;
    }

    /// [`BlockCholesky::substitute`] compiled for baseline x86-64 only.
    #[inline(never)]
    fn substitute_baseline<const D: usize>(&self, work: &mut [f64]) {
        self.substitute::<D>(work)
    }

    /// `L Lᵀ x = b` in the elimination order, every block `D × D` when `D > 0`.
    #[inline(always)]
    fn substitute<const D: usize>(&self, work: &mut [f64]) {
        let n = self.dims.len();
        // L y = b, column by column: y_j = L_jj⁻¹ b_j, then b_i −= L_ij y_j below.
        for j in 0..n {
            let (dj, sj) = (self.dim::<D>(j), self.starts[j]);
            let diagonal = &self.values[self.panel_ptr[j]..][..dj * dj];
            for c in 0..dj {
                let x = work[sj + c] / diagonal[c + dj * c];
                work[sj + c] = x;
                for r in c + 1..dj {
                    work[sj + r] -= diagonal[r + dj * c] * x;
                }
            }
            for t in self.row_ptr[j]..self.row_ptr[j + 1] {
                let i = self.rows[t];
                let (si, di) = (self.starts[i], self.dim::<D>(i));
                let block = &self.values[self.block_at[t]..][..di * dj];
                let (head, tail) = work.split_at_mut(si);
                let (x, target) = (&head[sj..sj + dj], &mut tail[..di]);
                for (c, &xc) in x.iter().enumerate() {
                    for (w, l) in target.iter_mut().zip(&block[di * c..di * (c + 1)]) {
                        *w -= l * xc;
                    }
                }
            }
        }
        // Lᵀ x = y, backwards: y_j −= Σ_i L_ijᵀ x_i, then x_j = L_jj⁻ᵀ y_j.
        for j in (0..n).rev() {
            let (dj, sj) = (self.dim::<D>(j), self.starts[j]);
            for t in self.row_ptr[j]..self.row_ptr[j + 1] {
                let i = self.rows[t];
                let (si, di) = (self.starts[i], self.dim::<D>(i));
                let block = &self.values[self.block_at[t]..][..di * dj];
                let (head, tail) = work.split_at_mut(si);
                let (y, x) = (&mut head[sj..sj + dj], &tail[..di]);
                for (c, yc) in y.iter_mut().enumerate() {
                    *yc -= x
                        .iter()
                        .zip(&block[di * c..di * (c + 1)])
                        .map(|(x, l)| x * l)
                        .sum::<f64>();
                }
            }
            let diagonal = &self.values[self.panel_ptr[j]..][..dj * dj];
            for c in (0..dj).rev() {
                let mut x = work[sj + c];
                for r in c + 1..dj {
                    x -= diagonal[r + dj * c] * work[sj + r];
                }
                work[sj + c] = x / diagonal[c + dj * c];
            }
        }
    }
}

/// [`BlockCholesky::factorize_with`] as a vectorised kernel.
struct Factorize<'a, const D: usize>(&'a mut BlockCholesky);

impl<const D: usize> pulp::WithSimd for Factorize<'_, D> {
    type Output = Result<(), LinearError>;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> Self::Output {
        self.0.factorize_with::<D>()
    }
}

/// [`BlockCholesky::substitute`] as a vectorised kernel.
struct Substitute<'a, const D: usize>(&'a BlockCholesky, &'a mut [f64]);

impl<const D: usize> pulp::WithSimd for Substitute<'_, D> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        self.0.substitute::<D>(self.1)
    }
}

/// `C −= A Bᵀ` for one block with its sizes known at compile time, all column-major: `C`
/// (`DI × DJ`) in `target`, `A` (`DI × DK`) in `a`, `B` (`DJ × DK`) given by its `DK` columns;
/// each column of `C` accumulated in registers.
#[inline(always)]
fn subtract_product<const DI: usize, const DJ: usize, const DK: usize>(
    target: &mut [f64],
    a: &[f64],
    b: &[[f64; DJ]],
) {
    let (a, _) = a.as_chunks::<DI>();
    let (target, _) = target.as_chunks_mut::<DI>();
    for (c, target) in target.iter_mut().enumerate().take(DJ) {
        let mut column = [0.0; DI];
        for (a, b) in a.iter().zip(b).take(DK) {
            for r in 0..DI {
                column[r] += a[r] * b[c];
            }
        }
        for r in 0..DI {
            target[r] -= column[r];
        }
    }
}

/// [`subtract_product`] for blocks of mixed sizes (`C` is `di × dj`, `A` `di × dk`, `B`
/// `dj × dk`): the shapes of 2D landmark graphs (poses 3, landmarks 2) and of 3D point graphs
/// (poses 6, points 3) compiled with their sizes, any other by a plain loop.
#[inline(always)]
fn subtract_product_any(target: &mut [f64], a: &[f64], b: &[f64], dims: (usize, usize, usize)) {
    macro_rules! sized {
        ($(($di:literal, $dj:literal, $dk:literal)),*) => {
            match dims {
                $(($di, $dj, $dk) => {
                    return subtract_product::<$di, $dj, $dk>(target, a, b.as_chunks::<$dj>().0)
                })*
                _ => {}
            }
        };
    }
    sized!(
        (2, 2, 2),
        (2, 2, 3),
        (2, 3, 2),
        (2, 3, 3),
        (3, 2, 2),
        (3, 2, 3),
        (3, 3, 2),
        (3, 3, 3),
        (3, 3, 6),
        (3, 6, 3),
        (3, 6, 6),
        (6, 3, 3),
        (6, 3, 6),
        (6, 6, 3),
        (6, 6, 6)
    );
    let (di, dj, dk) = dims;
    for c in 0..dj {
        let column = &mut target[di * c..di * (c + 1)];
        for m in 0..dk {
            let bcm = b[c + dj * m];
            for (x, s) in column.iter_mut().zip(&a[di * m..di * (m + 1)]) {
                *x -= s * bcm;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// `H` of random factors on `dims` (variable 2 fixed), and its dense symmetric copy.
    fn system(dims: &[usize], factors: &[Vec<usize>]) -> (NormalEquations, DMatrix<f64>) {
        let free: Vec<bool> = (0..dims.len()).map(|v| v != 2).collect();
        let (mut ne, plan) =
            NormalEquations::new(dims, &free, factors.iter().map(|f| f.as_slice()));
        let mut next = crate::test_support::unit_sequence(0.3);
        for (k, vars) in factors.iter().enumerate() {
            let d = 6;
            let cols: usize = vars.iter().map(|&v| dims[v]).sum();
            let j: Vec<f64> = (0..d * cols).map(|_| next()).collect();
            let omega = DMatrix::<f64>::identity(d, d);
            let r: Vec<f64> = (0..d).map(|_| next()).collect();
            let mut w = vec![0.0; NormalEquations::scratch_len(d, cols)];
            ne.accumulate(&plan, k, &r, &j, omega.as_slice(), &mut w);
        }
        let n = ne.dim();
        let h = ne.hessian();
        let mut dense = DMatrix::<f64>::zeros(n, n);
        for c in 0..n {
            for p in h.symbolic().col_ptr()[c]..h.symbolic().col_ptr()[c + 1] {
                let r = h.symbolic().row_idx()[p];
                dense[(r, c)] = h.val()[p];
                dense[(c, r)] = h.val()[p];
            }
        }
        (ne, dense)
    }

    /// Solves with the block factor in the order `order` and checks against the dense solve.
    fn check(dims: &[usize], factors: &[Vec<usize>], order: &[usize]) {
        let (ne, dense) = system(dims, factors);
        let mut chol = BlockCholesky::analyse(&ne, order);
        chol.allocate(&ne);
        chol.factorize(&ne).unwrap();
        let b = DVector::from_column_slice(ne.gradient());
        let mut x = b.as_slice().to_vec();
        chol.solve_in_place(&mut x);
        let expected = dense.clone().cholesky().unwrap().solve(&b);
        let error = (DVector::from_column_slice(&x) - &expected).norm();
        assert!(error < 1e-10 * expected.norm(), "error {error}");
    }

    /// A loop with chords (so that elimination fills in), eliminated in a scrambled order.
    fn loop_factors(n: usize) -> Vec<Vec<usize>> {
        let mut factors: Vec<Vec<usize>> = (0..n).map(|i| vec![i, (i + 1) % n]).collect();
        factors.extend([vec![0, 4], vec![1, 5, 3], vec![6], vec![2, 7]]);
        factors
    }

    #[test]
    fn uniform_blocks_match_the_dense_solve() {
        for d in [1, 2, 3, 6] {
            let dims = vec![d; 8];
            check(&dims, &loop_factors(8), &[5, 0, 7, 3, 1, 6, 4]);
        }
    }

    #[test]
    fn mixed_blocks_match_the_dense_solve() {
        let dims = [3, 2, 3, 1, 2, 3, 6, 2];
        check(&dims, &loop_factors(8), &[7, 3, 0, 5, 1, 6, 4]);
        check(&dims, &loop_factors(8), &[0, 1, 3, 4, 5, 6, 7]);
    }

    /// The dispatched factorisation and substitution (AVX2 where the CPU has it) against the
    /// baseline build of the same loops; they differ only in optimised builds
    /// (`cargo test --release`), where the loops are vectorised.
    #[test]
    fn the_vectorised_factor_and_solve_equal_the_baseline_bit_for_bit() {
        use pulp::WithSimd;
        let dims = vec![6; 8];
        let (ne, _) = system(&dims, &loop_factors(8));
        let order = [5, 0, 7, 3, 1, 6, 4];
        let mut chol = BlockCholesky::analyse(&ne, &order);
        chol.allocate(&ne);
        chol.factorize(&ne).unwrap();
        let mut x = ne.gradient().to_vec();
        chol.solve_in_place(&mut x);
        let (values, solution) = (chol.values.clone(), x);
        chol.load_values(&ne);
        Factorize::<6>(&mut chol)
            .with_simd(pulp::Scalar::new())
            .unwrap();
        assert!(
            values
                .iter()
                .zip(&chol.values)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        // The substitution by itself works in the elimination order.
        let (b, mut work) = (ne.gradient(), vec![0.0; ne.dim()]);
        for p in 0..chol.dims.len() {
            let (d, s, o) = (chol.dims[p], chol.starts[p], chol.offsets[p]);
            work[s..s + d].copy_from_slice(&b[o..o + d]);
        }
        Substitute::<6>(&chol, &mut work).with_simd(pulp::Scalar::new());
        for p in 0..chol.dims.len() {
            let (d, s, o) = (chol.dims[p], chol.starts[p], chol.offsets[p]);
            let same = (0..d).all(|r| work[s + r].to_bits() == solution[o + r].to_bits());
            assert!(same, "block {p}");
        }
    }

    #[test]
    fn an_indefinite_pivot_names_its_scalar_column() {
        let dims = vec![3; 8];
        let (mut ne, _) = system(&dims, &loop_factors(8));
        let mut chol = BlockCholesky::analyse(&ne, &[5, 0, 7, 3, 1, 6, 4]);
        chol.allocate(&ne);
        let mut diagonal = vec![0.0; ne.dim()];
        ne.diagonal(&mut diagonal);
        // Scalar column 10 is coordinate 1 of variable 4 (variable 2 is fixed).
        diagonal[10] = -1.0;
        ne.set_diagonal(&diagonal);
        assert_eq!(
            chol.factorize(&ne),
            Err(LinearError::NotPositiveDefinite { column: 10 })
        );
    }
}
