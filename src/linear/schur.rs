//! Landmark elimination by Schur complement: GraphSLAM's "reduce" and "solve" steps.
//!
//! With the unknowns split into kept variables `p` (poses) and eliminated ones `l` (landmarks
//! that share no factor with each other, so `H_ll` is block diagonal),
//! `[H_pp H_pl; H_lp H_ll] [x_p; x_l] = [b_p; b_l]` is solved as
//!
//! * reduce: `S = H_pp − Σ_l H_pl H_ll⁻¹ H_lp` and `b̃ = b_p − Σ_l H_pl H_ll⁻¹ b_l`;
//! * factor `S` (sparse Cholesky, symbolic analysis once) and solve `S x_p = b̃`;
//! * back-substitute `x_l = H_ll⁻¹ (b_l − H_lp x_p)`, one landmark at a time.
//!
//! `S` is the information matrix of the poses with the landmarks marginalised out, so its
//! inverse blocks are the pose covariances. Every slot (where an entry of `H` is read, where a
//! product is subtracted in `S`) is computed once; a factorisation only does arithmetic.

use super::cholesky::{LinearError, SparseCholesky};
use super::normal_equations::NormalEquations;

/// What the elimination removed, for reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SchurReport {
    /// Landmarks eliminated.
    pub eliminated_variables: usize,
    /// Their scalar unknowns.
    pub eliminated_unknowns: usize,
    /// Size of the reduced (pose) system that is factored.
    pub reduced_unknowns: usize,
}

/// One eliminated variable.
struct Eliminated {
    offset: usize,
    dim: usize,
    /// `dim²` value slots of `H_ll` in the full `H` (column-major) start here in `diag_slots`.
    diag_slots: usize,
    /// Its edges are `edges[edges.0..edges.1]`, its edge pairs `pairs[pairs.0..pairs.1]`.
    edges: (usize, usize),
    pairs: (usize, usize),
    /// Start of `H_ll⁻¹` in `inverses`.
    inverse: usize,
    /// Scalar size `D` of its kept neighbours, and the start of `W = H_{·l} H_ll⁻¹`
    /// (`D × dim`, row-major, the edges' rows stacked) in `products`.
    rows: usize,
    product: usize,
    /// The dimension its kept neighbours share, 0 when they differ (picks the unrolled
    /// reduction).
    kept_dim: usize,
}

/// A block `H_pl` between an eliminated variable and a kept one.
struct Edge {
    reduced_offset: usize,
    dim: usize,
    /// Where `H_pl` is in the full `H`'s lower storage, from `slots` in `edge_slots`: when
    /// `transposed` (the kept variable comes first, so `H_lp` is stored), the value index of
    /// `H_pl[r, 0]` for each row `r`, the row's `dim_l` entries following it; otherwise that of
    /// `H_pl[0, k]` for each column `k`, its `dim` entries following it.
    slots: usize,
    transposed: bool,
    /// First row of this edge in its landmark's stacked `H_{·l}` and `W`.
    row: usize,
}

/// `S[a, b] −= W_a H_bᵀ` for two edges of one landmark, stored as the lower block.
struct EdgePair {
    a: usize,
    b: usize,
    /// Per column of the block, the value index in `S` of its row 0.
    slots: usize,
    diagonal: bool,
}

/// The landmarks eliminated by Schur complement, planned once per pattern (module docs).
pub struct SchurComplement {
    reduced: NormalEquations,
    cholesky: SparseCholesky,
    /// `(full value index, reduced value index)` of every kept–kept entry of `H`.
    copy: Vec<(usize, usize)>,
    /// `(full offset, reduced offset, dim)` of every kept variable.
    kept: Vec<(usize, usize, usize)>,
    eliminated: Vec<Eliminated>,
    edges: Vec<Edge>,
    pairs: Vec<EdgePair>,
    diag_slots: Vec<usize>,
    edge_slots: Vec<usize>,
    pair_slots: Vec<usize>,
    inverses: Vec<f64>,
    products: Vec<f64>,
    /// Scratch for one landmark's stacked `H_{·l}`.
    stacked: Vec<f64>,
    reduced_rhs: Vec<f64>,
}

/// The largest block eliminated (points are 2 or 3; a 6 leaves room for oriented landmarks).
const MAX_ELIMINATED_DIM: usize = 6;

/// Value indices of the full `dim × dim` diagonal block `H[v, v]` (column-major), its upper
/// entries read from their lower mirror.
fn diagonal_block_slots(ne: &NormalEquations, v: usize, out: &mut Vec<usize>) {
    let columns: Vec<usize> = ne.column_slots(v, v).collect();
    for (c, &column) in columns.iter().enumerate() {
        out.extend(
            columns
                .iter()
                .enumerate()
                .map(|(r, &row_column)| if r >= c { column + r } else { row_column + c }),
        );
    }
}

/// `a⁻¹` in place for a symmetric positive definite `n × n` column-major `a`, by Cholesky;
/// `false` (and `a` unspecified) if `a` is not positive definite.
fn invert_spd(a: &mut [f64], n: usize) -> bool {
    let mut l = [0.0f64; MAX_ELIMINATED_DIM * MAX_ELIMINATED_DIM];
    for j in 0..n {
        let d = a[j * n + j] - (0..j).map(|k| l[j + k * n].powi(2)).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        l[j + j * n] = d.sqrt();
        for i in j + 1..n {
            let s = a[i + j * n] - (0..j).map(|k| l[i + k * n] * l[j + k * n]).sum::<f64>();
            l[i + j * n] = s / l[j + j * n];
        }
    }
    for col in 0..n {
        // L y = e_col, then Lᵀ x = y.
        let mut x = [0.0; MAX_ELIMINATED_DIM];
        for i in 0..n {
            let e = if i == col { 1.0 } else { 0.0 };
            x[i] = (e - (0..i).map(|k| l[i + k * n] * x[k]).sum::<f64>()) / l[i + i * n];
        }
        for i in (0..n).rev() {
            x[i] = (x[i] - (i + 1..n).map(|k| l[k + i * n] * x[k]).sum::<f64>()) / l[i + i * n];
        }
        a[col * n..col * n + n].copy_from_slice(&x[..n]);
    }
    true
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Where one landmark's blocks are read and written: its edges, their pairs, the edges' slots
/// in `H` and the pairs' slots in `S`.
type LandmarkPlan<'a> = (&'a [Edge], &'a [EdgePair], &'a [usize], &'a [usize]);

/// Subtracts landmark `lm`'s `H_pl H_ll⁻¹ H_lp` from the reduced values `sv`, given
/// `inverse = H_ll⁻¹` (`dl × dl`), and leaves `W = H_{·l} H_ll⁻¹` in `w` (`D × dl`, row-major,
/// for the back-substitution). `DL` is the landmark's dimension and `DP` that of all its
/// neighbours when known at compile time, so that the block products unroll (0: any).
fn reduce_landmark<const DL: usize, const DP: usize>(
    (edges, pairs, edge_slots, pair_slots): LandmarkPlan,
    lm: &Eliminated,
    hv: &[f64],
    inverse: &[f64],
    stacked: &mut [f64],
    w: &mut [f64],
    sv: &mut [f64],
) {
    let dl = if DL == 0 { lm.dim } else { DL };
    let d = lm.rows;
    // Stack H_{·l} (D × dl, row-major), then W = H_{·l} H_ll⁻¹ row by row.
    let stacked = &mut stacked[..d * dl];
    for e in &edges[lm.edges.0..lm.edges.1] {
        let rows = &mut stacked[e.row * dl..(e.row + e.dim) * dl];
        if e.transposed {
            let starts = &edge_slots[e.slots..e.slots + e.dim];
            for (row, &start) in rows.chunks_exact_mut(dl).zip(starts) {
                row.copy_from_slice(&hv[start..start + dl]);
            }
        } else {
            let starts = &edge_slots[e.slots..e.slots + dl];
            for (k, &start) in starts.iter().enumerate() {
                for (row, &h) in rows.chunks_exact_mut(dl).zip(&hv[start..start + e.dim]) {
                    row[k] = h;
                }
            }
        }
    }
    for (wrow, hrow) in w.chunks_exact_mut(dl).zip(stacked.chunks_exact(dl)) {
        for (wk, column) in wrow.iter_mut().zip(inverse.chunks_exact(dl)) {
            *wk = dot(hrow, column);
        }
    }
    // S[a, b] −= W_a H_bᵀ, column by column of the lower block.
    for pair in &pairs[lm.pairs.0..lm.pairs.1] {
        let (ea, eb) = (&edges[pair.a], &edges[pair.b]);
        if DL > 0 && DP > 0 {
            // The DP × DP block in registers: row r, column c is W_a[r] · H_b[c].
            let rows = |m: &[f64], first: usize| -> [[f64; DL]; DP] {
                let (rows, _) = m[first * DL..(first + DP) * DL].as_chunks::<DL>();
                std::array::from_fn(|r| rows[r])
            };
            let (wa, hb) = (rows(w, ea.row), rows(stacked, eb.row));
            for (c, h) in hb.iter().enumerate() {
                let first = if pair.diagonal { c } else { 0 };
                let column: [f64; DP] =
                    std::array::from_fn(|r| (0..DL).map(|k| wa[r][k] * h[k]).sum());
                let base = pair_slots[pair.slots + c];
                for (s, x) in sv[base + first..base + DP].iter_mut().zip(&column[first..]) {
                    *s -= x;
                }
            }
            continue;
        }
        for c in 0..eb.dim {
            let base = pair_slots[pair.slots + c];
            let first = if pair.diagonal { c } else { 0 };
            let h = &stacked[(eb.row + c) * dl..(eb.row + c + 1) * dl];
            let w_rows = w[(ea.row + first) * dl..(ea.row + ea.dim) * dl].chunks_exact(dl);
            for (s, wrow) in sv[base + first..base + ea.dim].iter_mut().zip(w_rows) {
                *s -= dot(wrow, h);
            }
        }
    }
}

impl SchurComplement {
    /// The elimination plan for `ne`: the free variables with `eliminable[v]` that share no
    /// factor with another eliminated one (chosen greedily in index order) are eliminated.
    /// `None` when nothing can be eliminated or nothing would be left to factor.
    pub fn analyse(ne: &NormalEquations, eliminable: &[bool]) -> Result<Option<Self>, LinearError> {
        let nv = ne.dims().len();
        let mut adjacent: Vec<Vec<usize>> = vec![Vec::new(); nv];
        for (j, neighbours) in ne.block_neighbours() {
            for &i in neighbours {
                adjacent[j].push(i);
                adjacent[i].push(j);
            }
        }
        let mut eliminate = vec![false; nv];
        for v in 0..nv {
            let free = ne.offset(v).is_some();
            if free && eliminable[v] && adjacent[v].iter().all(|&u| !eliminate[u]) {
                eliminate[v] = true;
            }
        }
        let mut reduced_index = vec![usize::MAX; nv];
        let mut reduced_dims = Vec::new();
        for v in 0..nv {
            if ne.offset(v).is_some() && !eliminate[v] {
                reduced_index[v] = reduced_dims.len();
                reduced_dims.push(ne.dims()[v]);
            }
        }
        if reduced_dims.is_empty() || !eliminate.iter().any(|&e| e) {
            return Ok(None);
        }
        // The reduced pattern: kept–kept blocks of H plus every pair of a landmark's neighbours.
        let mut connections: Vec<Vec<usize>> = Vec::new();
        for (j, neighbours) in ne.block_neighbours() {
            if eliminate[j] {
                let kept: Vec<usize> = adjacent[j].iter().map(|&u| reduced_index[u]).collect();
                connections.push(kept);
            } else {
                for &i in neighbours.iter().filter(|&&i| !eliminate[i]) {
                    connections.push(vec![reduced_index[j], reduced_index[i]]);
                }
            }
        }
        let all_free = vec![true; reduced_dims.len()];
        let reduced = NormalEquations::pattern(
            &reduced_dims,
            &all_free,
            connections.iter().map(Vec::as_slice),
        );
        let cholesky = SparseCholesky::analyse(&reduced)?;

        // The plan's sizes, so that it is allocated once: per eliminated variable of dimension
        // d with kept neighbours of total dimension D, ≤ D edge slots, ≤ D pair slots per
        // neighbour, D·d products and d² diagonal slots.
        let dims = ne.dims();
        let (mut eliminated, mut edges, mut pairs, mut edge_slots, mut pair_slots) =
            (0, 0, 0, 0, 0);
        let (mut products, mut diagonal) = (0, 0);
        for v in (0..nv).filter(|&v| eliminate[v]) {
            let (n, d) = (adjacent[v].len(), dims[v]);
            let rows: usize = adjacent[v].iter().map(|&p| dims[p]).sum();
            eliminated += 1;
            edges += n;
            pairs += n * (n + 1) / 2;
            edge_slots += rows.max(n * d);
            pair_slots += n * rows;
            products += rows * d;
            diagonal += d * d;
        }
        let mut this = Self {
            copy: Vec::with_capacity(ne.hessian().val().len().min(reduced.hessian().val().len())),
            kept: Vec::with_capacity(reduced_dims.len()),
            eliminated: Vec::with_capacity(eliminated),
            edges: Vec::with_capacity(edges),
            pairs: Vec::with_capacity(pairs),
            diag_slots: Vec::with_capacity(diagonal),
            edge_slots: Vec::with_capacity(edge_slots),
            pair_slots: Vec::with_capacity(pair_slots),
            inverses: Vec::with_capacity(diagonal),
            products: Vec::with_capacity(products),
            stacked: Vec::new(),
            reduced_rhs: vec![0.0; reduced.dim()],
            reduced,
            cholesky,
        };
        for v in 0..nv {
            let Some(offset) = ne.offset(v) else { continue };
            let dim = ne.dims()[v];
            if !eliminate[v] {
                let ro = this.reduced.offset(reduced_index[v]).expect("kept is free");
                this.kept.push((offset, ro, dim));
                continue;
            }
            if dim > MAX_ELIMINATED_DIM {
                return Ok(None);
            }
            let edge_start = this.edges.len();
            let mut kept_neighbours = adjacent[v].clone();
            kept_neighbours.sort_unstable();
            let mut rows = 0;
            for &p in &kept_neighbours {
                let slots = this.edge_slots.len();
                let transposed = p < v;
                if transposed {
                    this.edge_slots.extend(ne.column_slots(v, p));
                } else {
                    this.edge_slots.extend(ne.column_slots(p, v));
                }
                this.edges.push(Edge {
                    reduced_offset: this.reduced.offset(reduced_index[p]).expect("kept"),
                    dim: ne.dims()[p],
                    slots,
                    transposed,
                    row: rows,
                });
                rows += ne.dims()[p];
            }
            let product = this.products.len();
            this.products.resize(product + rows * dim, 0.0);
            this.stacked.resize(this.stacked.len().max(rows * dim), 0.0);
            let pair_start = this.pairs.len();
            for (ia, &pa) in kept_neighbours.iter().enumerate() {
                for (ib, &pb) in kept_neighbours.iter().enumerate().take(ia + 1) {
                    let (ra, rb) = (reduced_index[pa], reduced_index[pb]);
                    let slots = this.pair_slots.len();
                    this.pair_slots.extend(this.reduced.column_slots(ra, rb));
                    this.pairs.push(EdgePair {
                        a: edge_start + ia,
                        b: edge_start + ib,
                        slots,
                        diagonal: ia == ib,
                    });
                }
            }
            let diag_slots = this.diag_slots.len();
            diagonal_block_slots(ne, v, &mut this.diag_slots);
            let neighbours = &this.edges[edge_start..];
            let kept_dim = neighbours.first().map_or(0, |e| e.dim);
            let kept_dim = if neighbours.iter().all(|e| e.dim == kept_dim) {
                kept_dim
            } else {
                0
            };
            this.eliminated.push(Eliminated {
                offset,
                dim,
                diag_slots,
                edges: (edge_start, this.edges.len()),
                pairs: (pair_start, this.pairs.len()),
                inverse: this.inverses.len(),
                rows,
                product,
                kept_dim,
            });
            this.inverses.resize(this.inverses.len() + dim * dim, 0.0);
        }
        // Kept–kept entries of H, block by block of the full lower storage.
        for (j, neighbours) in ne.block_neighbours() {
            if eliminate[j] {
                continue;
            }
            let rj = reduced_index[j];
            let kept = std::iter::once(j).chain(neighbours.iter().copied());
            for i in kept.filter(|&i| !eliminate[i]) {
                let (ri, di) = (reduced_index[i], ne.dims()[i]);
                let columns = ne.column_slots(i, j).zip(this.reduced.column_slots(ri, rj));
                for (c, (src, dst)) in columns.enumerate() {
                    let first = if i == j { c } else { 0 };
                    this.copy.extend((first..di).map(|r| (src + r, dst + r)));
                }
            }
        }
        Ok(Some(this))
    }

    /// A lower bound of [`SchurComplement::cost_estimate`] that needs no plan: the flops of
    /// `H_pl H_ll⁻¹ H_lp`, `Σ_l d_l D_l (D_l + 1) / 2` with `D_l` the scalar size of the free
    /// neighbours of each free `eliminable` variable and `d_l` its own.
    pub fn reduction_flops_bound(ne: &NormalEquations, eliminable: &[bool]) -> f64 {
        let mut neighbour_dims = vec![0usize; ne.dims().len()];
        for (j, neighbours) in ne.block_neighbours() {
            for &i in neighbours {
                neighbour_dims[j] += ne.dims()[i];
                neighbour_dims[i] += ne.dims()[j];
            }
        }
        (0..ne.dims().len())
            .filter(|&v| eliminable[v] && ne.offset(v).is_some())
            .map(|v| (ne.dims()[v] * neighbour_dims[v] * (neighbour_dims[v] + 1) / 2) as f64)
            .sum()
    }

    /// What was eliminated, for the summary.
    pub fn report(&self) -> SchurReport {
        SchurReport {
            eliminated_variables: self.eliminated.len(),
            eliminated_unknowns: self.eliminated.iter().map(|e| e.dim).sum(),
            reduced_unknowns: self.reduced.dim(),
        }
    }

    /// Whether the reduced system's factor is computed by blocks.
    pub fn is_blockwise(&self) -> bool {
        self.cholesky.is_blockwise()
    }

    /// A flop estimate of one factorisation through the reduction, to compare with
    /// [`SparseCholesky::flop_estimate`] of the full system: the reduced factor's plus the
    /// reduction's `Σ_pairs d_a d_b d_l`.
    pub fn cost_estimate(&self) -> f64 {
        let reduction: usize = self
            .eliminated
            .iter()
            .map(|l| {
                self.pairs[l.pairs.0..l.pairs.1]
                    .iter()
                    .map(|p| self.edges[p.a].dim * self.edges[p.b].dim * l.dim)
                    .sum::<usize>()
            })
            .sum();
        self.cholesky.flop_estimate() + reduction as f64
    }

    /// Factorises the reduced system on `threads` threads.
    pub fn set_threads(&mut self, threads: usize) {
        self.cholesky.set_threads(threads);
    }

    /// Refuses a reduced factor larger than `bytes`.
    pub fn set_memory_limit(&mut self, bytes: Option<u64>) {
        self.cholesky.set_memory_limit(bytes);
    }

    /// Nonzeros of the reduced system's factor.
    pub fn factor_len(&self) -> usize {
        self.cholesky.factor_len()
    }

    /// Forms `S` from the current values of `ne`'s `H` and factors it. A failed pivot is
    /// reported at its scalar column in `ne`'s order.
    pub fn factorize(&mut self, ne: &NormalEquations) -> Result<(), LinearError> {
        let hv = ne.hessian().val();
        self.reduced.clear();
        let sv = self.reduced.values_mut();
        for &(src, dst) in &self.copy {
            sv[dst] = hv[src];
        }
        for lm in &self.eliminated {
            let dl = lm.dim;
            let inverse = &mut self.inverses[lm.inverse..lm.inverse + dl * dl];
            for (a, &s) in inverse
                .iter_mut()
                .zip(&self.diag_slots[lm.diag_slots..lm.diag_slots + dl * dl])
            {
                *a = hv[s];
            }
            if !invert_spd(inverse, dl) {
                return Err(LinearError::NotPositiveDefinite { column: lm.offset });
            }
            let w = &mut self.products[lm.product..lm.product + lm.rows * dl];
            let plan = (
                &self.edges[..],
                &self.pairs[..],
                &self.edge_slots[..],
                &self.pair_slots[..],
            );
            let stacked = &mut self.stacked;
            match (dl, lm.kept_dim) {
                (2, 3) => reduce_landmark::<2, 3>(plan, lm, hv, inverse, stacked, w, sv),
                (3, 6) => reduce_landmark::<3, 6>(plan, lm, hv, inverse, stacked, w, sv),
                (2, _) => reduce_landmark::<2, 0>(plan, lm, hv, inverse, stacked, w, sv),
                (3, _) => reduce_landmark::<3, 0>(plan, lm, hv, inverse, stacked, w, sv),
                _ => reduce_landmark::<0, 0>(plan, lm, hv, inverse, stacked, w, sv),
            }
        }
        self.cholesky.factorize(&self.reduced).map_err(|e| match e {
            LinearError::NotPositiveDefinite { column } => {
                let full = self
                    .kept
                    .iter()
                    .find(|(_, ro, d)| column >= *ro && column < ro + d)
                    .map_or(column, |(fo, ro, _)| fo + (column - ro));
                LinearError::NotPositiveDefinite { column: full }
            }
            other => other,
        })
    }

    /// Solves `H x = b` in place (`rhs` in `ne`'s scalar order) with the last factorisation.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) {
        let b = &mut self.reduced_rhs;
        for &(fo, ro, d) in &self.kept {
            b[ro..ro + d].copy_from_slice(&rhs[fo..fo + d]);
        }
        for lm in &self.eliminated {
            let bl = &rhs[lm.offset..lm.offset + lm.dim];
            let w = &self.products[lm.product..lm.product + lm.rows * lm.dim];
            for e in &self.edges[lm.edges.0..lm.edges.1] {
                let rows = w[e.row * lm.dim..(e.row + e.dim) * lm.dim].chunks_exact(lm.dim);
                for (bp, wrow) in b[e.reduced_offset..e.reduced_offset + e.dim]
                    .iter_mut()
                    .zip(rows)
                {
                    *bp -= dot(wrow, bl);
                }
            }
        }
        self.cholesky.solve_in_place(b);
        for &(fo, ro, d) in &self.kept {
            rhs[fo..fo + d].copy_from_slice(&b[ro..ro + d]);
        }
        // x_l = H_ll⁻¹ b_l − Σ_p Wᵀ x_p.
        for lm in &self.eliminated {
            let dl = lm.dim;
            let inverse = &self.inverses[lm.inverse..lm.inverse + dl * dl];
            let bl = &rhs[lm.offset..lm.offset + dl];
            let mut x = [0.0; MAX_ELIMINATED_DIM];
            for (k, xk) in x.iter_mut().enumerate().take(dl) {
                *xk = (0..dl).map(|m| inverse[k + m * dl] * bl[m]).sum();
            }
            let w = &self.products[lm.product..lm.product + lm.rows * dl];
            for e in &self.edges[lm.edges.0..lm.edges.1] {
                let xp = &b[e.reduced_offset..e.reduced_offset + e.dim];
                let rows = w[e.row * dl..(e.row + e.dim) * dl].chunks_exact(dl);
                for (&xr, wrow) in xp.iter().zip(rows) {
                    for (xk, wk) in x.iter_mut().zip(wrow) {
                        *xk -= wk * xr;
                    }
                }
            }
            rhs[lm.offset..lm.offset + dl].copy_from_slice(&x[..dl]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_inverse_is_exact_and_indefinite_is_refused() {
        let mut a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0];
        let m = nalgebra::Matrix3::from_column_slice(&a);
        assert!(invert_spd(&mut a, 3));
        let product = m * nalgebra::Matrix3::from_column_slice(&a);
        assert!((product - nalgebra::Matrix3::identity()).norm() < 1e-14);
        let mut b = [1.0, 2.0, 2.0, 1.0];
        assert!(!invert_spd(&mut b, 2));
    }
}
