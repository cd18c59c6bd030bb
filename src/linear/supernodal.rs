//! The numeric supernodal Cholesky `P H Pᵀ = L Lᵀ` on faer's symbolic supernodal factor,
//! reading `H` in the normal equations' own order.
//!
//! faer's numeric factorisation takes `H` as a sparse matrix: every call permutes it to the
//! elimination order (a counting sort of all its entries) and zeroes the whole of `L` before
//! filling it. Here the place of each entry of `H` in `L` is found once, at the analysis,
//! grouped by supernode; a factorisation then zeroes and fills one supernode just before it
//! is factored, while it is in cache. The supernodes are factored left-looking as in faer:
//! supernode `s` (columns `S`, rows `S ∪ R` of `L`) receives from every descendant `d` with
//! rows in `S` the update `L_{S∪R, S} −= L_{(S∪R)∩d, d} L_{S∩d, d}ᵀ`, then
//! `L_{SS} = chol(·)` and `L_{RS} ← L_{RS} L_{SS}⁻ᵀ`.
//!
//! Two subtrees of the elimination tree share no supernode and read only their own
//! descendants, so with two threads two sets of whole subtrees of equal work (under nested
//! dissection, about the two halves below the top separators) are factored side by side, and
//! the supernodes above them after, with faer's parallel dense kernels where they are large.
//! The supernodes must be in a postorder, so that a subtree is a range of them: AMD's are,
//! and nested dissection's block order is renumbered into one ([`super::ordering`]).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{
    LltError, LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::sparse::SymbolicSparseColMatRef;
use faer::sparse::linalg::cholesky::supernodal::SymbolicSupernodalCholesky;
use faer::{Accum, MatMut, MatRef, Par, Spec};

use super::compressed_lists::CompressedLists;

/// Marks a row that is not in the current supernode's pattern.
const NONE: usize = usize::MAX;

/// [`two_subtrees`] refines the subtrees until the two threads' work differs by at most this
/// fraction of it, or for this many refinements.
const BALANCE: f64 = 0.05;
const MAX_REFINEMENTS: usize = 256;

/// Dense work below this many flops (`rows · columns · depth`) stays on one thread: on
/// sphere2500, whose top supernodes run products of about 3e7, faer's parallel kernels from
/// 4e6 flops made two threads as slow as one (`tether optimize sphere2500.g2o --solver gn
/// --init none --threads 2`, 2026-12-18). On the 1e6-pose graph two threads factor in 26.8 s
/// with this bound, 24.5 s with 4e6 and 47.7 s on one (one run each).
const PARALLEL_MIN_FLOPS: usize = 1 << 27;

/// Where `H`'s entries go in `L`, which descendants update which supernode, and the subtrees
/// factored side by side.
pub(super) struct SupernodalNumeric {
    /// Per supernode `s`, `entry_start[s]..entry_start[s + 1]` of `entries`: pairs (index in
    /// the supernode's column-major values, index in `H`'s values).
    entry_start: Vec<usize>,
    entries: Vec<(u32, u32)>,
    /// Per supernode, the supernodes with rows in its columns (its updating descendants), in
    /// increasing order.
    descendants: CompressedLists,
    /// The largest update product (`rows × columns`) of any supernode by a descendant.
    max_update: usize,
    /// With two threads, the supernodes `0..split[0]` and `split[0]..split[1]` not
    /// `deferred` are factored side by side (whole subtrees: [`two_subtrees`]), then the
    /// deferred ones and those from `split[1]` in order; `[0, 0]` when the tree does not split.
    split: [usize; 2],
    deferred: Vec<bool>,
    /// The widest supernode's columns.
    max_width: usize,
    /// The threads' scratch, allocated at the first factorisation.
    workers: Vec<Worker>,
}

/// One thread's scratch: the rows of the current supernode, an update product and where its
/// rows go.
struct Worker {
    global_to_local: Vec<usize>,
    product: Vec<f64>,
    runs: Vec<(usize, usize, usize)>,
    mem: MemBuffer,
}

impl Worker {
    fn new(n: usize, max_update: usize, max_width: usize) -> Self {
        Self {
            global_to_local: vec![NONE; n],
            product: vec![0.0; max_update],
            runs: Vec::new(),
            mem: MemBuffer::new(cholesky_in_place_scratch::<f64>(
                max_width,
                Par::Seq,
                Spec::default(),
            )),
        }
    }
}

impl SupernodalNumeric {
    /// The plan of `symbolic`, the supernodal factor of `P H Pᵀ` where `H` has the lower
    /// pattern `h` and `inverse[i]` is the position of unknown `i`. `None` when an index does
    /// not fit the plan's 32 bits (then faer's own numeric factorisation runs).
    pub(super) fn analyse(
        symbolic: &SymbolicSupernodalCholesky<usize>,
        h: SymbolicSparseColMatRef<'_, usize>,
        inverse: &[usize],
    ) -> Option<Self> {
        let n = symbolic.nrows();
        let n_super = symbolic.n_supernodes();
        let (begin, end) = (symbolic.supernode_begin(), symbolic.supernode_end());
        let mut supernode_of = vec![0usize; n];
        for s in 0..n_super {
            supernode_of[begin[s]..end[s]].fill(s);
        }
        let pattern = |s: usize| symbolic.supernode(s).pattern();
        // Each entry (i, j) of H's lower triangle is entry (max, min) of P H Pᵀ's, in the
        // supernode of column min: bucketed by supernode first, then placed at their local
        // rows through the supernode's row map.
        u32::try_from(h.row_idx().len()).ok()?;
        let (col_ptr, row_idx) = (h.col_ptr(), h.row_idx());
        let permuted = |j: usize, k: usize| {
            let (a, b) = (inverse[row_idx[k]], inverse[j]);
            (a.max(b), a.min(b))
        };
        let mut entry_start = vec![0usize; n_super + 1];
        for j in 0..h.ncols() {
            for k in col_ptr[j]..col_ptr[j + 1] {
                entry_start[supernode_of[permuted(j, k).1] + 1] += 1;
            }
        }
        for s in 0..n_super {
            entry_start[s + 1] += entry_start[s];
        }
        let mut next = entry_start[..n_super].to_vec();
        // (entry, its column of H), both under 2³².
        let mut bucketed = vec![(0u32, 0u32); row_idx.len()];
        for j in 0..h.ncols() {
            for k in col_ptr[j]..col_ptr[j + 1] {
                let s = supernode_of[permuted(j, k).1];
                bucketed[next[s]] = (k as u32, j as u32);
                next[s] += 1;
            }
        }
        drop(next);
        let mut global_to_local = vec![NONE; n];
        let mut entries = Vec::with_capacity(row_idx.len());
        for s in 0..n_super {
            let width = end[s] - begin[s];
            let rows = width + pattern(s).len();
            for (i, &r) in pattern(s).iter().enumerate() {
                global_to_local[r] = width + i;
            }
            for &(k, j) in &bucketed[entry_start[s]..entry_start[s + 1]] {
                let (row, col) = permuted(j as usize, k as usize);
                let local_row = if row < end[s] {
                    row - begin[s]
                } else {
                    global_to_local[row]
                };
                entries.push((u32::try_from((col - begin[s]) * rows + local_row).ok()?, k));
            }
            for &r in pattern(s) {
                global_to_local[r] = NONE;
            }
        }
        drop(bucketed);
        // d updates every supernode its pattern's rows fall in; the first is its parent.
        let mut pairs = Vec::new();
        let mut parent = vec![NONE; n_super];
        let mut max_update = 0;
        for (d, parent) in parent.iter_mut().enumerate() {
            let rows = pattern(d);
            let mut first = 0;
            while first < rows.len() {
                let s = supernode_of[rows[first]];
                let mid = rows[first..].partition_point(|&r| r < end[s]);
                max_update = max_update.max((rows.len() - first) * mid);
                if *parent == NONE {
                    *parent = s;
                }
                pairs.push((s, d));
                first += mid;
            }
        }
        let descendants = CompressedLists::from_pairs(n_super, &pairs);
        let (split, deferred) = two_subtrees(symbolic, &parent).unwrap_or_default();
        let max_width = (0..n_super).map(|s| end[s] - begin[s]).max().unwrap_or(0);
        Some(Self {
            entry_start,
            entries,
            descendants,
            max_update,
            split,
            deferred,
            max_width,
            workers: Vec::new(),
        })
    }

    /// Factors `P H Pᵀ` (`h_values`: `H`'s lower values in the order of the pattern analysed)
    /// into `l_values`, in faer's supernodal layout, on one or two threads. A non-positive
    /// pivot fails with its column in the elimination order.
    pub(super) fn factorize(
        &mut self,
        symbolic: &SymbolicSupernodalCholesky<usize>,
        h_values: &[f64],
        l_values: &mut [f64],
        threads: usize,
    ) -> Result<(), usize> {
        let n = symbolic.nrows();
        let [a, b] = self.split;
        let two = threads > 1 && a > 0 && b > a;
        let wanted = if two { 2 } else { 1 };
        while self.workers.len() < wanted {
            let worker = Worker::new(n, self.max_update, self.max_width);
            self.workers.push(worker);
        }
        let mut workers = std::mem::take(&mut self.workers);
        let result = self.factor_all(symbolic, h_values, l_values, threads, two, &mut workers);
        self.workers = workers;
        result
    }

    fn factor_all(
        &self,
        symbolic: &SymbolicSupernodalCholesky<usize>,
        h_values: &[f64],
        l_values: &mut [f64],
        threads: usize,
        two: bool,
        workers: &mut [Worker],
    ) -> Result<(), usize> {
        let col_ptr_val = symbolic.col_ptr_for_val();
        let [a, b] = self.split;
        let (worker, others) = workers.split_first_mut().expect("one worker at least");
        let mut first = 0;
        if two {
            // Two disjoint sets of subtrees: their values are disjoint ranges, and each reads
            // only its own supernodes.
            let (left, rest) = l_values.split_at_mut(col_ptr_val[a]);
            let right = &mut rest[..col_ptr_val[b] - col_ptr_val[a]];
            let second = &mut others[0];
            let (ra, rb) = std::thread::scope(|scope| {
                let job =
                    scope.spawn(|| self.factor_range(symbolic, h_values, left, 0, 0..a, second));
                let rb = self.factor_range(symbolic, h_values, right, col_ptr_val[a], a..b, worker);
                (job.join(), rb)
            });
            match ra {
                Ok(result) => result?,
                Err(panic) => std::panic::resume_unwind(panic),
            }
            rb?;
            first = b;
        }
        let par = if threads > 1 {
            Par::rayon(threads)
        } else {
            Par::Seq
        };
        let deferred = (0..first).filter(|&s| self.deferred[s]);
        let rest = deferred.chain(first..symbolic.n_supernodes());
        self.factor_supernodes(symbolic, h_values, l_values, 0, rest, worker, par)
    }

    /// Factors the supernodes of `range` but the deferred ones, on one thread, into
    /// `values`: the part of `L`'s values from `offset` that holds them and their descendants.
    fn factor_range(
        &self,
        symbolic: &SymbolicSupernodalCholesky<usize>,
        h_values: &[f64],
        values: &mut [f64],
        offset: usize,
        range: std::ops::Range<usize>,
        worker: &mut Worker,
    ) -> Result<(), usize> {
        let own = range.filter(|&s| !self.deferred[s]);
        self.factor_supernodes(symbolic, h_values, values, offset, own, worker, Par::Seq)
    }

    /// Factors `supernodes` in turn into `values` (`L`'s values from `offset`), each after
    /// the ones it reads.
    #[allow(clippy::too_many_arguments)]
    fn factor_supernodes(
        &self,
        symbolic: &SymbolicSupernodalCholesky<usize>,
        h_values: &[f64],
        values: &mut [f64],
        offset: usize,
        supernodes: impl Iterator<Item = usize>,
        worker: &mut Worker,
        par: Par,
    ) -> Result<(), usize> {
        let col_ptr_val = symbolic.col_ptr_for_val();
        for s in supernodes {
            let (head, tail) = values.split_at_mut(col_ptr_val[s] - offset);
            let own = &mut tail[..col_ptr_val[s + 1] - col_ptr_val[s]];
            let done = Shifted {
                values: head,
                offset,
            };
            self.factor_supernode(symbolic, h_values, done, own, s, worker, par)?;
        }
        Ok(())
    }

    /// Supernode `s`: zeroed, filled from `H`, updated by its descendants (whose values
    /// `done` holds), factored.
    #[allow(clippy::too_many_arguments)]
    fn factor_supernode(
        &self,
        symbolic: &SymbolicSupernodalCholesky<usize>,
        h_values: &[f64],
        done: Shifted<'_>,
        values: &mut [f64],
        s: usize,
        worker: &mut Worker,
        par: Par,
    ) -> Result<(), usize> {
        let (begin, end) = (symbolic.supernode_begin(), symbolic.supernode_end());
        let col_ptr_val = symbolic.col_ptr_for_val();
        let (s_start, s_end) = (begin[s], end[s]);
        let s_pattern = symbolic.supernode(s).pattern();
        let width = s_end - s_start;
        let rows = width + s_pattern.len();
        let global_to_local = &mut worker.global_to_local;
        for (i, &row) in s_pattern.iter().enumerate() {
            global_to_local[row] = width + i;
        }
        values.fill(0.0);
        for &(local, k) in &self.entries[self.entry_start[s]..self.entry_start[s + 1]] {
            values[local as usize] = h_values[k as usize];
        }
        for &d in self.descendants.list(s) {
            let d_width = end[d] - begin[d];
            let d_pattern = symbolic.supernode(d).pattern();
            let d_values = done.get(col_ptr_val[d], col_ptr_val[d + 1]);
            let l_d = MatRef::from_column_major_slice(d_values, d_width + d_pattern.len(), d_width);
            let first = d_pattern.partition_point(|&r| r < s_start);
            let mid = d_pattern[first..].partition_point(|&r| r < s_end);
            let m = d_pattern.len() - first;
            let below = l_d.subrows(d_width + first, m);
            // The whole m × mid product, the unused upper part of its top mid × mid block too.
            let product = &mut worker.product[..m * mid];
            let flops = m * mid * d_width;
            matmul(
                MatMut::from_column_major_slice_mut(product, m, mid),
                Accum::Replace,
                below,
                below.subrows(0, mid).transpose(),
                1.0,
                if flops >= PARALLEL_MIN_FLOPS {
                    par
                } else {
                    Par::Seq
                },
            );
            // The product's rows go to runs of consecutive rows of the supernode (a variable's
            // rows at least): (first product row, first row of the supernode, length).
            worker.runs.clear();
            for (i, &r) in d_pattern[first..].iter().enumerate() {
                let local = if r < s_end {
                    r - s_start
                } else {
                    global_to_local[r]
                };
                match worker.runs.last_mut() {
                    Some((i0, r0, len)) if *i0 + *len == i && *r0 + *len == local => *len += 1,
                    _ => worker.runs.push((i, local, 1)),
                }
            }
            for (jj, column) in product.chunks_exact(m).enumerate() {
                let c = d_pattern[first + jj] - s_start;
                let target = &mut values[c * rows..(c + 1) * rows];
                // The lower triangle only: rows from jj.
                for &(i0, r0, len) in &worker.runs {
                    if i0 + len <= jj {
                        continue;
                    }
                    let skip = jj.saturating_sub(i0);
                    let to = &mut target[r0 + skip..r0 + len];
                    for (t, &p) in to.iter_mut().zip(&column[i0 + skip..i0 + len]) {
                        *t -= p;
                    }
                }
            }
        }
        let flops = rows * width * width;
        let par = if flops >= PARALLEL_MIN_FLOPS {
            par
        } else {
            Par::Seq
        };
        let l_s = MatMut::from_column_major_slice_mut(values, rows, width);
        let (mut top, bottom) = l_s.split_at_row_mut(width);
        cholesky_in_place(
            top.rb_mut(),
            LltRegularization::default(),
            par,
            MemStack::new(&mut worker.mem),
            Spec::default(),
        )
        .map_err(|e| match e {
            LltError::NonPositivePivot { index } => s_start + index,
        })?;
        solve_lower_triangular_in_place(top.rb(), bottom.transpose_mut(), par);
        for &row in s_pattern {
            global_to_local[row] = NONE;
        }
        Ok(())
    }
}

/// The factored supernodes' values as a slice from `offset` of `L`'s values.
struct Shifted<'a> {
    values: &'a [f64],
    offset: usize,
}

impl Shifted<'_> {
    fn get(&self, from: usize, to: usize) -> &[f64] {
        &self.values[from - self.offset..to - self.offset]
    }
}

/// Two sets of whole subtrees, inside the supernode ranges `0..a` and `a..b` of a postordered
/// tree, balanced by their work, and the supernodes of those ranges left out of them
/// (`deferred`, factored after both). The subtrees start as the children of the first
/// supernode that branches (the roots of a forest); while one holds more than half their work,
/// it is replaced by its children and deferred itself. A supernode's work is `r² w` (`r`
/// rows, `w` columns): its factorisation and the updates it sends. `None` when the
/// supernodes are not in a postorder or the tree does not branch.
fn two_subtrees(
    symbolic: &SymbolicSupernodalCholesky<usize>,
    parent: &[usize],
) -> Option<([usize; 2], Vec<bool>)> {
    let n_super = parent.len();
    let (begin, end) = (symbolic.supernode_begin(), symbolic.supernode_end());
    // In a postorder every subtree is the range from its first descendant to itself.
    let mut first = (0..n_super).collect::<Vec<_>>();
    let mut size = vec![1usize; n_super];
    let mut work: Vec<f64> = (0..n_super)
        .map(|s| {
            let (w, rows) = (
                end[s] - begin[s],
                end[s] - begin[s] + symbolic.supernode(s).pattern().len(),
            );
            (rows * rows * w) as f64
        })
        .collect();
    let mut child_pairs = Vec::with_capacity(n_super);
    for s in 0..n_super {
        let p = parent[s];
        if p != NONE {
            first[p] = first[p].min(first[s]);
            size[p] += size[s];
            work[p] += work[s];
            child_pairs.push((p, s));
        }
    }
    // In increasing order, as the pairs are.
    let children = CompressedLists::from_pairs(n_super, &child_pairs);
    if (0..n_super).any(|s| s + 1 - first[s] != size[s]) {
        return None;
    }
    let mut deferred = vec![false; n_super];
    let mut tops: Vec<usize> = (0..n_super).filter(|&s| parent[s] == NONE).collect();
    while tops.len() == 1 {
        deferred[tops[0]] = true;
        tops = children.list(tops[0]).to_vec();
    }
    // The cut between two consecutive subtrees closest to half their work, and how far from
    // it: `(|left − right|, total, first subtree on the right)`.
    let best_cut = |tops: &[usize]| {
        let total: f64 = tops.iter().map(|&t| work[t]).sum();
        let mut left = 0.0;
        let mut best = (f64::INFINITY, total, 1);
        for (k, &t) in tops[..tops.len().saturating_sub(1)].iter().enumerate() {
            left += work[t];
            let imbalance = (2.0 * left - total).abs();
            if imbalance < best.0 {
                best = (imbalance, total, k + 1);
            }
        }
        best
    };
    let mut cut = best_cut(&tops);
    for _ in 0..MAX_REFINEMENTS {
        let (imbalance, total, _) = cut;
        let largest = tops
            .iter()
            .copied()
            .max_by(|&a, &b| work[a].total_cmp(&work[b]));
        let Some(largest) = largest.filter(|&l| !children.list(l).is_empty()) else {
            break;
        };
        if tops.len() >= 2 && imbalance <= BALANCE * total {
            break;
        }
        // Its children take its place, in order, and it waits for both threads.
        deferred[largest] = true;
        let at = tops.iter().position(|&t| t == largest).expect("in tops");
        tops.splice(at..=at, children.list(largest).iter().copied());
        cut = best_cut(&tops);
    }
    if tops.len() < 2 {
        return None;
    }
    let cut = cut.2;
    let stop = *tops.last().expect("two or more");
    Some(([first[tops[cut]], stop + 1], deferred))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::NormalEquations;
    use faer::Side;
    use faer::dyn_stack::StackReq;
    use faer::sparse::linalg::SupernodalThreshold;
    use faer::sparse::linalg::cholesky::{
        CholeskySymbolicParams, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
        factorize_symbolic_cholesky,
    };

    /// The normal equations of a `side × side` grid of 3-dimensional variables, each joined
    /// to its right and lower neighbours by a 3-row factor, with a prior on the first.
    fn grid(side: usize) -> NormalEquations {
        let index = |r: usize, c: usize| r * side + c;
        let mut factors = vec![vec![0]];
        for r in 0..side {
            for c in 0..side {
                if c + 1 < side {
                    factors.push(vec![index(r, c), index(r, c + 1)]);
                }
                if r + 1 < side {
                    factors.push(vec![index(r, c), index(r + 1, c)]);
                }
            }
        }
        let dims = vec![3; side * side];
        let free = vec![true; side * side];
        let (mut ne, plan) =
            NormalEquations::new(&dims, &free, factors.iter().map(|f| f.as_slice()));
        let omega = [2.0, 0.3, 0.1, 0.3, 1.5, 0.2, 0.1, 0.2, 1.0];
        for (k, f) in factors.iter().enumerate() {
            let cols = 3 * f.len();
            let jacobian: Vec<f64> = (0..3 * cols)
                .map(|x| {
                    let noise = ((x * 37 + k * 11) % 17) as f64 / 17.0 - 0.5;
                    // Opposite identities on the two variables, as a between factor's.
                    let (row, col) = (x % 3, x / 3);
                    let identity = if row == col % 3 { 2.0 } else { 0.0 };
                    noise + if col < 3 { -identity } else { identity }
                })
                .collect();
            let mut scratch = vec![0.0; NormalEquations::scratch_len(3, cols)];
            ne.accumulate(&plan, k, &[1.0, -2.0, 0.5], &jacobian, &omega, &mut scratch);
        }
        ne
    }

    /// faer's supernodal analysis of `ne`'s `H` under AMD (supernodal even where faer would
    /// choose its simplicial factorisation).
    fn analyse(ne: &NormalEquations) -> SymbolicCholesky<usize> {
        let symbolic = factorize_symbolic_cholesky(
            ne.hessian().symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(matches!(symbolic.raw(), SymbolicCholeskyRaw::Supernodal(_)));
        symbolic
    }

    fn supernodal(symbolic: &SymbolicCholesky<usize>) -> &SymbolicSupernodalCholesky<usize> {
        match symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(s) => s,
            SymbolicCholeskyRaw::Simplicial(_) => unreachable!("checked in analyse"),
        }
    }

    /// faer's own numeric factor of `ne`'s `H`, or its failing pivot.
    fn faer_factor(
        symbolic: &SymbolicCholesky<usize>,
        ne: &NormalEquations,
    ) -> Result<Vec<f64>, usize> {
        let mut values = vec![0.0; symbolic.len_val()];
        let mut mem = MemBuffer::new(StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Spec::default())
        ]));
        symbolic
            .factorize_numeric_llt::<f64>(
                &mut values,
                ne.hessian(),
                Side::Lower,
                LltRegularization::default(),
                Par::Seq,
                MemStack::new(&mut mem),
                Spec::default(),
            )
            .map_err(|LltError::NonPositivePivot { index }| index)?;
        Ok(values)
    }

    #[test]
    fn equals_faers_factor_on_one_and_two_threads() {
        let ne = grid(24);
        let symbolic = analyse(&ne);
        let expected = faer_factor(&symbolic, &ne).unwrap();
        let inverse = symbolic.perm().expect("AMD permutes").arrays().1.to_vec();
        let mut numeric =
            SupernodalNumeric::analyse(supernodal(&symbolic), ne.hessian().symbolic(), &inverse)
                .unwrap();
        assert!(numeric.split[0] > 0, "the grid's tree splits in two");
        let scale = expected.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for threads in [1, 2] {
            let mut values = vec![f64::NAN; expected.len()];
            numeric
                .factorize(
                    supernodal(&symbolic),
                    ne.hessian().val(),
                    &mut values,
                    threads,
                )
                .unwrap();
            let error = values
                .iter()
                .zip(&expected)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(error <= 1e-12 * scale, "{threads} threads: error {error:e}");
        }
    }

    #[test]
    fn reports_the_pivot_faer_reports() {
        let mut ne = grid(16);
        let mut diagonal = vec![0.0; ne.dim()];
        ne.diagonal(&mut diagonal);
        diagonal[100] = -1.0;
        ne.set_diagonal(&diagonal);
        let symbolic = analyse(&ne);
        let inverse = symbolic.perm().expect("AMD permutes").arrays().1.to_vec();
        let mut numeric =
            SupernodalNumeric::analyse(supernodal(&symbolic), ne.hessian().symbolic(), &inverse)
                .unwrap();
        let expected = faer_factor(&symbolic, &ne).unwrap_err();
        assert_eq!(expected, inverse[100], "faer fails at the negative entry");
        for threads in [1, 2] {
            let mut values = vec![0.0; symbolic.len_val()];
            let pivot = numeric.factorize(
                supernodal(&symbolic),
                ne.hessian().val(),
                &mut values,
                threads,
            );
            assert_eq!(pivot, Err(expected), "{threads} threads");
        }
    }

    #[test]
    fn the_two_threads_read_only_their_own_finished_supernodes() {
        let ne = grid(32);
        let symbolic = analyse(&ne);
        let inverse = symbolic.perm().expect("AMD permutes").arrays().1.to_vec();
        let numeric =
            SupernodalNumeric::analyse(supernodal(&symbolic), ne.hessian().symbolic(), &inverse)
                .unwrap();
        let [a, b] = numeric.split;
        assert!(0 < a && a < b);
        let n_super = supernodal(&symbolic).n_supernodes();
        let side = |s: usize| (s < a, s < b);
        for s in 0..n_super {
            if numeric.deferred[s] || s >= b {
                continue;
            }
            for &d in numeric.descendants.list(s) {
                assert!(d < s, "left-looking: {d} before {s}");
                assert!(
                    !numeric.deferred[d],
                    "{d} waits for both threads, {s} does not"
                );
                assert_eq!(side(d), side(s), "{d} and {s} on different threads");
            }
        }
    }
}
