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
//! The factors are assembled straight into this layout
//! ([`NormalEquations::with_eliminated`]): `H_pp` into a CSC pattern that is already `S`'s,
//! and each landmark's `H_ll` and stacked `H_{·l}` into one dense run. Reducing is then a copy
//! of `H_pp` and, per landmark, dense products written to slots computed once. `S` is the
//! information matrix of the poses with the landmarks marginalised out, so its inverse blocks
//! are the pose covariances.

use super::cholesky::SparseCholesky;
use super::compressed_lists::CompressedLists;
use super::error::LinearError;
use super::normal_equations::NormalEquations;
use super::small_inverse::{inverse_times, invert_spd};
use super::vectorize::vectorized;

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
struct Landmark {
    /// Scalar offset in the full system, dimension, and where its `H_ll` (then `H_{·l}`)
    /// starts in the normal equations' values.
    offset: usize,
    dim: usize,
    start: usize,
    /// Its edges are `edges[edges.0..edges.1]`, its edge pairs `pairs[pairs.0..pairs.1]`.
    edges: (usize, usize),
    pairs: (usize, usize),
    /// Start of `H_ll⁻¹` in `inverses`.
    inverse: usize,
    /// Scalar size `D` of its kept neighbours (the rows of its stacked `H_{·l}`).
    rows: usize,
    /// The dimension its kept neighbours share, 0 when they differ (picks the unrolled
    /// reduction).
    kept_dim: usize,
}

/// A block `H_pl` between an eliminated variable and a kept one.
struct Edge {
    reduced_offset: usize,
    dim: usize,
    /// First row of this edge in its landmark's stacked `H_{·l}` and `W`.
    row: usize,
}

/// `S[a, b] −= W_a H_bᵀ` for two edges of one landmark, stored as the lower block.
struct EdgePair {
    a: u32,
    b: u32,
    /// Where the block starts below each column's diagonal in `S`: row 0 of column `c` is at
    /// `col_ptr[o_b + c] + below − c` ([`NormalEquations::below_diagonal`]). Computed from
    /// `S`'s column pointers per column rather than stored per column: a landmark seen `n`
    /// times has `n (n + 1) / 2` pairs.
    below: u32,
    diagonal: bool,
}

impl EdgePair {
    /// The value index in `S` of row 0 of column `c` of the block, `col_ptr` being `S`'s.
    fn slot(&self, col_ptr: &[usize], column_offset: usize, c: usize) -> usize {
        col_ptr[column_offset + c] + self.below as usize - c
    }
}

/// The landmarks eliminated by Schur complement, planned once per pattern (module docs).
pub struct SchurComplement {
    reduced: NormalEquations,
    cholesky: SparseCholesky,
    /// `(full offset, reduced offset, dim)` of every kept variable.
    kept: Vec<(usize, usize, usize)>,
    landmarks: Vec<Landmark>,
    edges: Vec<Edge>,
    pairs: Vec<EdgePair>,
    inverses: Vec<f64>,
    /// Room for one landmark's `W = H_{·l} H_ll⁻¹` per reducing thread.
    products: [Vec<f64>; 2],
    reduced_rhs: Vec<f64>,
    /// Threads of the reduction, and the half of `S` the second one accumulates.
    threads: usize,
    partial_s: Vec<f64>,
}

/// The largest block eliminated (points are 2 or 3; a 6 leaves room for oriented landmarks).
pub(super) const MAX_ELIMINATED_DIM: usize = 6;

/// The variables to eliminate: the free ones with `eliminable[v]` (and a dimension up to 6)
/// that share no factor with another eliminated one, chosen greedily in index order. Empty
/// when nothing can be eliminated or nothing would be left to factor.
pub fn choose_eliminated<'a>(
    dims: &[usize],
    free: &[bool],
    eliminable: &[bool],
    factor_vars: impl Iterator<Item = &'a [usize]>,
) -> Vec<bool> {
    let nv = dims.len();
    let candidate = |v: usize| {
        free[v] && eliminable.get(v).copied().unwrap_or(false) && dims[v] <= MAX_ELIMINATED_DIM
    };
    if !(0..nv).any(candidate) {
        return Vec::new();
    }
    // Each candidate's free neighbours (repeats do no harm).
    let mut pairs = Vec::new();
    for vars in factor_vars {
        for &a in vars.iter().filter(|&&a| candidate(a)) {
            pairs.extend(vars.iter().filter(|&&b| free[b] && b != a).map(|&b| (a, b)));
        }
    }
    let adjacent = CompressedLists::from_pairs(nv, &pairs);
    let mut eliminate = vec![false; nv];
    for v in 0..nv {
        if candidate(v) && adjacent.list(v).iter().all(|&u| !eliminate[u]) {
            eliminate[v] = true;
        }
    }
    let kept_left = (0..nv).any(|v| free[v] && !eliminate[v]);
    if !kept_left || !eliminate.iter().any(|&e| e) {
        return Vec::new();
    }
    eliminate
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Where one landmark's products are written: its edges, their pairs and `S`'s column pointers.
type LandmarkPlan<'a> = (&'a [Edge], &'a [EdgePair], &'a [usize]);

/// [`reduce_landmark`]'s plan, landmark, `H_{·l}`, `H_ll⁻¹`, `W` and `S` values.
type ReduceArgs<'a> = (
    LandmarkPlan<'a>,
    &'a Landmark,
    &'a [f64],
    &'a [f64],
    &'a mut [f64],
    &'a mut [f64],
);

/// Subtracts landmark `lm`'s `H_pl H_ll⁻¹ H_lp` from the reduced values `sv`, given its
/// stacked `H_{·l}` (`D × dl`, row-major) and `inverse = H_ll⁻¹` (`dl × dl`), and leaves
/// `W = H_{·l} H_ll⁻¹` in `w` (`D × dl`, row-major, for the back-substitution). `DL` is the
/// landmark's dimension and `DP` that of all its neighbours when they share one known at
/// compile time (0: any), so that the block products unroll.
#[inline(always)]
fn reduce_landmark<const DL: usize, const DP: usize>(
    ((edges, pairs, col_ptr), lm, stacked, inverse, w, sv): ReduceArgs,
) {
    let dl = DL;
    products_with_inverse::<DL>(stacked, inverse, w);
    // S[a, b] −= W_a H_bᵀ, column by column of the lower block.
    for pair in &pairs[lm.pairs.0..lm.pairs.1] {
        let (ea, eb) = (&edges[pair.a as usize], &edges[pair.b as usize]);
        if DP > 0 {
            fn rows<const DL: usize, const DP: usize>(m: &[f64], first: usize) -> &[[f64; DL]; DP] {
                let (rows, _) = m[first * DL..(first + DP) * DL].as_chunks::<DL>();
                rows.try_into().expect("DP rows")
            }
            let wa = rows::<DL, DP>(w, ea.row);
            let wt: [[f64; DP]; DL] = std::array::from_fn(|k| std::array::from_fn(|r| wa[r][k]));
            let hb = rows::<DL, DP>(stacked, eb.row);
            let slots: [usize; DP] =
                std::array::from_fn(|c| pair.slot(col_ptr, eb.reduced_offset, c));
            if pair.diagonal {
                subtract_block::<DL, DP, true>(&wt, hb, &slots, sv);
            } else {
                subtract_block::<DL, DP, false>(&wt, hb, &slots, sv);
            }
            continue;
        }
        for c in 0..eb.dim {
            let base = pair.slot(col_ptr, eb.reduced_offset, c);
            let first = if pair.diagonal { c } else { 0 };
            let h = &stacked[(eb.row + c) * dl..(eb.row + c + 1) * dl];
            let w_rows = w[(ea.row + first) * dl..(ea.row + ea.dim) * dl].chunks_exact(dl);
            for (s, wrow) in sv[base + first..base + ea.dim].iter_mut().zip(w_rows) {
                *s -= dot(wrow, h);
            }
        }
    }
}

/// `S[a, b] −= W_a H_bᵀ` for one pair of a landmark's `DP`-dimensional edges, given `Wₐᵀ`
/// (`DL × DP`) and `H_b` (`DP × DL`), with `slots[c]` the value index of row 0 of column `c`
/// of the block in `S`. Column `c` is `Σ_k H_b[c][k] Wₐᵀ[k]`, a `DP`-vector operation per
/// term; a `DIAGONAL` block (`a == b`) writes its lower triangle only.
/// `W = H_{·l} H_ll⁻¹` row by row, for `DL` known at compile time: `stacked` and `w` are
/// `D × DL` row-major, `inverse` `DL × DL` column-major (symmetric).
#[inline(always)]
// Index loops with constant bounds: they unroll completely, the iterator chains did not.
#[allow(clippy::needless_range_loop)]
fn products_with_inverse<const DL: usize>(stacked: &[f64], inverse: &[f64], w: &mut [f64]) {
    let inverse: &[[f64; DL]; DL] = inverse.as_chunks::<DL>().0.try_into().expect("DL × DL");
    let (w_rows, _) = w.as_chunks_mut::<DL>();
    let (h_rows, _) = stacked.as_chunks::<DL>();
    for (wr, hr) in w_rows.iter_mut().zip(h_rows) {
        for k in 0..DL {
            let mut x = 0.0;
            for m in 0..DL {
                x += hr[m] * inverse[k][m];
            }
            wr[k] = x;
        }
    }
}

#[inline(always)]
// Index loops with constant bounds: they unroll completely, the iterator chains did not.
#[allow(clippy::needless_range_loop)]
fn subtract_block<const DL: usize, const DP: usize, const DIAGONAL: bool>(
    wt: &[[f64; DP]; DL],
    hb: &[[f64; DL]; DP],
    slots: &[usize],
    sv: &mut [f64],
) {
    let slots: &[usize; DP] = slots.try_into().expect("a slot per column");
    for c in 0..DP {
        let mut column = [0.0; DP];
        for k in 0..DL {
            for r in 0..DP {
                column[r] += wt[k][r] * hb[c][k];
            }
        }
        // In a diagonal block, rows above `c` of this window belong to the previous column.
        let window: &mut [f64; DP] = (&mut sv[slots[c]..slots[c] + DP])
            .try_into()
            .expect("DP rows");
        for r in 0..DP {
            if !DIAGONAL || r >= c {
                window[r] -= column[r];
            }
        }
    }
}

/// Fewest landmarks for which [`SchurComplement::factorize`] splits the reduction over two
/// threads: below it, spawning costs more than half the products.
const PARALLEL_MIN_LANDMARKS: usize = 2000;

/// Inverts each landmark's `H_ll` from the values `hv` and subtracts its products from the
/// reduced values `sv`, with `products` room for one landmark's `W`. `inverses` starts at the
/// first landmark's. A vectorised kernel: run it through [`vectorized`].
struct ReduceLandmarks<'a>(
    LandmarkPlan<'a>,
    &'a [Landmark],
    &'a [f64],
    &'a mut [f64],
    &'a mut [f64],
    &'a mut [f64],
);

impl pulp::WithSimd for ReduceLandmarks<'_> {
    type Output = Result<(), LinearError>;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> Self::Output {
        let Self(plan, landmarks, hv, inverses, products, sv) = self;
        let Some(first) = landmarks.first() else {
            return Ok(());
        };
        let inverse_base = first.inverse;
        for lm in landmarks {
            let dl = lm.dim;
            let inverse = &mut inverses[lm.inverse - inverse_base..][..dl * dl];
            // H_ll from its assembled lower triangle.
            let h_ll = &hv[lm.start..lm.start + dl * dl];
            for c in 0..dl {
                for r in 0..dl {
                    inverse[c * dl + r] = if r >= c {
                        h_ll[c * dl + r]
                    } else {
                        h_ll[r * dl + c]
                    };
                }
            }
            if !invert_spd(inverse, dl) {
                return Err(LinearError::NotPositiveDefinite { column: lm.offset });
            }
            let stacked_start = lm.start + dl * dl;
            let stacked = &hv[stacked_start..stacked_start + lm.rows * dl];
            let w = &mut products[..lm.rows * dl];
            let args = (plan, lm, stacked, &*inverse, w, &mut *sv);
            match (dl, lm.kept_dim) {
                // 2D points seen from SE(2) poses, 3D points from SE(3) poses.
                (2, 3) => reduce_landmark::<2, 3>(args),
                (3, 6) => reduce_landmark::<3, 6>(args),
                (1, _) => reduce_landmark::<1, 0>(args),
                (2, _) => reduce_landmark::<2, 0>(args),
                (3, _) => reduce_landmark::<3, 0>(args),
                (4, _) => reduce_landmark::<4, 0>(args),
                (5, _) => reduce_landmark::<5, 0>(args),
                _ => reduce_landmark::<6, 0>(args),
            }
        }
        Ok(())
    }
}

impl SchurComplement {
    /// The elimination plan for `ne`'s eliminated variables
    /// ([`NormalEquations::with_eliminated`]); `None` when it has none.
    pub fn analyse(ne: &NormalEquations) -> Result<Option<Self>, LinearError> {
        if ne.eliminated().is_empty() {
            return Ok(None);
        }
        let nv = ne.dims().len();
        let mut reduced_index = vec![usize::MAX; nv];
        let mut reduced_dims = Vec::new();
        for (v, _) in ne.block_neighbours() {
            reduced_index[v] = reduced_dims.len();
            reduced_dims.push(ne.dims()[v]);
        }
        // `ne`'s kept pattern already holds the fill, so the reduced system has the same
        // CSC layout and its values are a copy of `ne`'s.
        let index = &reduced_index;
        let connections: Vec<[usize; 2]> = ne
            .block_neighbours()
            .flat_map(|(j, neighbours)| neighbours.iter().map(move |&i| [index[j], index[i]]))
            .collect();
        let all_free = vec![true; reduced_dims.len()];
        let reduced = NormalEquations::pattern(
            &reduced_dims,
            &all_free,
            &[],
            connections.iter().map(|c| c.as_slice()),
        );
        debug_assert_eq!(reduced.hessian().val().len(), ne.hessian().val().len());
        let cholesky = SparseCholesky::analyse(&reduced)?;

        let blocks = ne.eliminated();
        let (mut edges, mut pairs, mut products, mut inverses) = (0, 0, 0, 0);
        for block in blocks {
            let n = ne.eliminated_neighbours(block).len();
            edges += n;
            pairs += n * (n + 1) / 2;
            products = usize::max(products, block.rows * block.dim);
            inverses += block.dim * block.dim;
        }
        let mut this = Self {
            kept: Vec::with_capacity(reduced_dims.len()),
            landmarks: Vec::with_capacity(blocks.len()),
            edges: Vec::with_capacity(edges),
            pairs: Vec::with_capacity(pairs),
            inverses: vec![0.0; inverses],
            products: [vec![0.0; products], vec![0.0; products]],
            reduced_rhs: vec![0.0; reduced.dim()],
            threads: 1,
            partial_s: Vec::new(),
            reduced,
            cholesky,
        };
        for (v, _) in ne.block_neighbours() {
            let ro = this.reduced.offset(reduced_index[v]).expect("kept is free");
            let fo = ne.offset(v).expect("kept is free");
            this.kept.push((fo, ro, ne.dims()[v]));
        }
        // Pair indices fit in u32: every value index of `ne` does (its assembly plan checks).
        let to_u32 = |i: usize| u32::try_from(i).expect("fewer than 2³² edges and rows");
        let mut inverse = 0;
        for block in blocks {
            let neighbours = ne.eliminated_neighbours(block);
            let edge_start = this.edges.len();
            for &(p, row) in neighbours {
                this.edges.push(Edge {
                    reduced_offset: this.reduced.offset(reduced_index[p]).expect("kept"),
                    dim: ne.dims()[p],
                    row,
                });
            }
            let pair_start = this.pairs.len();
            for (ia, &(pa, _)) in neighbours.iter().enumerate() {
                for (ib, &(pb, _)) in neighbours.iter().enumerate().take(ia + 1) {
                    let (ra, rb) = (reduced_index[pa], reduced_index[pb]);
                    this.pairs.push(EdgePair {
                        a: to_u32(edge_start + ia),
                        b: to_u32(edge_start + ib),
                        below: to_u32(this.reduced.below_diagonal(ra, rb)),
                        diagonal: ia == ib,
                    });
                }
            }
            let own = &this.edges[edge_start..];
            let kept_dim = own.first().map_or(0, |e| e.dim);
            let kept_dim = if own.iter().all(|e| e.dim == kept_dim) {
                kept_dim
            } else {
                0
            };
            this.landmarks.push(Landmark {
                offset: block.offset,
                dim: block.dim,
                start: block.start,
                edges: (edge_start, this.edges.len()),
                pairs: (pair_start, this.pairs.len()),
                inverse,
                rows: block.rows,
                kept_dim,
            });
            inverse += block.dim * block.dim;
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
            eliminated_variables: self.landmarks.len(),
            eliminated_unknowns: self.landmarks.iter().map(|e| e.dim).sum(),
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
            .landmarks
            .iter()
            .map(|l| {
                self.pairs[l.pairs.0..l.pairs.1]
                    .iter()
                    .map(|p| self.edges[p.a as usize].dim * self.edges[p.b as usize].dim * l.dim)
                    .sum::<usize>()
            })
            .sum();
        self.cholesky.flop_estimate() + reduction as f64
    }

    /// Reduces (on two threads when there are many landmarks) and factorises the reduced
    /// system on `threads` threads.
    pub fn set_threads(&mut self, threads: usize) {
        self.cholesky.set_threads(threads);
        self.threads = threads;
        let parallel = threads > 1 && self.landmarks.len() >= PARALLEL_MIN_LANDMARKS;
        self.partial_s = vec![
            0.0;
            if parallel {
                self.reduced.hessian().val().len()
            } else {
                0
            }
        ];
    }

    /// Refuses a reduced factor larger than `bytes`.
    pub fn set_memory_limit(&mut self, bytes: Option<u64>) {
        self.cholesky.set_memory_limit(bytes);
    }

    /// Nonzeros of the reduced system's factor.
    pub fn factor_len(&self) -> usize {
        self.cholesky.factor_len()
    }

    /// Forms `S` from the current values of `ne` (the normal equations this plan was
    /// analysed for) and factors it. A failed pivot is reported at its scalar column in `ne`'s
    /// order.
    pub fn factorize(&mut self, ne: &NormalEquations) -> Result<(), LinearError> {
        let hv = ne.values();
        let (col_ptr, sv) = self.reduced.values_mut();
        sv.copy_from_slice(&hv[..sv.len()]);
        let plan = (&self.edges[..], &self.pairs[..], col_ptr);
        let landmarks = &self.landmarks[..];
        if self.threads < 2 || landmarks.len() < PARALLEL_MIN_LANDMARKS {
            let w = &mut self.products[0];
            vectorized(ReduceLandmarks(
                plan,
                landmarks,
                hv,
                &mut self.inverses,
                w,
                sv,
            ))?;
        } else {
            // Two halves of the landmarks, the first into a zeroed copy of S added at the end.
            let (first, second) = landmarks.split_at(landmarks.len() / 2);
            let (inverses_a, inverses_b) = self.inverses.split_at_mut(second[0].inverse);
            let [products_a, products_b] = &mut self.products;
            let partial = &mut self.partial_s;
            partial.fill(0.0);
            let (a, b) = super::join(
                true,
                || {
                    vectorized(ReduceLandmarks(
                        plan, first, hv, inverses_a, products_a, partial,
                    ))
                },
                || {
                    vectorized(ReduceLandmarks(
                        plan, second, hv, inverses_b, products_b, sv,
                    ))
                },
            );
            a?;
            b?;
            for (s, p) in sv.iter_mut().zip(&self.partial_s) {
                *s += p;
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

    /// Solves `H x = b` in place (`rhs` in `ne`'s scalar order) with the last factorisation of
    /// `ne`, whose values must not have changed since.
    pub fn solve_in_place(&mut self, ne: &NormalEquations, rhs: &mut [f64]) {
        let b = &mut self.reduced_rhs[..];
        for &(fo, ro, d) in &self.kept {
            b[ro..ro + d].copy_from_slice(&rhs[fo..fo + d]);
        }
        let stored = (&self.edges[..], ne.values(), &self.inverses[..]);
        for lm in &self.landmarks {
            let args = (lm.parts(stored), &*rhs, &mut *b);
            match lm.dim {
                1 => reduce_rhs::<1>(args),
                2 => reduce_rhs::<2>(args),
                3 => reduce_rhs::<3>(args),
                4 => reduce_rhs::<4>(args),
                5 => reduce_rhs::<5>(args),
                _ => reduce_rhs::<6>(args),
            }
        }
        self.cholesky.solve_in_place(b);
        for &(fo, ro, d) in &self.kept {
            rhs[fo..fo + d].copy_from_slice(&b[ro..ro + d]);
        }
        for lm in &self.landmarks {
            let args = (lm.parts(stored), &*b, &mut *rhs);
            match lm.dim {
                1 => back_substitute::<1>(args),
                2 => back_substitute::<2>(args),
                3 => back_substitute::<3>(args),
                4 => back_substitute::<4>(args),
                5 => back_substitute::<5>(args),
                _ => back_substitute::<6>(args),
            }
        }
    }
}

/// A landmark's scalar offset, edges, stacked `H_{·l}` (`D × dl`, row-major) and `H_ll⁻¹`.
type LandmarkParts<'a> = (usize, &'a [Edge], &'a [f64], &'a [f64]);

impl Landmark {
    /// Its offset, edges, `H_{·l}` and `H_ll⁻¹`, from the plan's edges, the normal equations'
    /// values and the plan's inverses.
    fn parts<'a>(
        &self,
        (edges, values, inverses): (&'a [Edge], &'a [f64], &'a [f64]),
    ) -> LandmarkParts<'a> {
        let dl = self.dim;
        let stacked = self.start + dl * dl;
        (
            self.offset,
            &edges[self.edges.0..self.edges.1],
            &values[stacked..stacked + self.rows * dl],
            &inverses[self.inverse..self.inverse + dl * dl],
        )
    }
}

/// `b̃_p −= H_pl H_ll⁻¹ b_l` for each kept neighbour `p` of a `DL`-dimensional landmark;
/// `rhs` is the full right-hand side, `b` the reduced one.
#[allow(clippy::needless_range_loop)] // constant bounds unroll
fn reduce_rhs<const DL: usize>(
    ((offset, edges, stacked, inverse), rhs, b): (LandmarkParts, &[f64], &mut [f64]),
) {
    let y = inverse_times::<DL>(inverse, &rhs[offset..offset + DL]);
    let (h_rows, _) = stacked.as_chunks::<DL>();
    for e in edges {
        let rows = &h_rows[e.row..e.row + e.dim];
        for (bp, hr) in b[e.reduced_offset..e.reduced_offset + e.dim]
            .iter_mut()
            .zip(rows)
        {
            let mut x = 0.0;
            for k in 0..DL {
                x += hr[k] * y[k];
            }
            *bp -= x;
        }
    }
}

/// `x_l = H_ll⁻¹ (b_l − Σ_p H_lp x_p)` for a `DL`-dimensional landmark, given the reduced
/// solution `xp`, written over `b_l` in `rhs`.
#[allow(clippy::needless_range_loop)] // constant bounds unroll
fn back_substitute<const DL: usize>(
    ((offset, edges, stacked, inverse), xp, rhs): (LandmarkParts, &[f64], &mut [f64]),
) {
    let bl: &mut [f64; DL] = (&mut rhs[offset..offset + DL])
        .try_into()
        .expect("DL entries");
    let (h_rows, _) = stacked.as_chunks::<DL>();
    for e in edges {
        let rows = &h_rows[e.row..e.row + e.dim];
        for (&xr, hr) in xp[e.reduced_offset..e.reduced_offset + e.dim]
            .iter()
            .zip(rows)
        {
            for k in 0..DL {
                bl[k] -= hr[k] * xr;
            }
        }
    }
    *bl = inverse_times::<DL>(inverse, &bl[..]);
}

#[cfg(test)]
mod tests;
