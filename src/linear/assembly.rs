//! Assembling `H` and `g` from the factors: the plan of where each factor's dense
//! `Jᵀ Ω J` and `Jᵀ Ω r` entries go (computed once per pattern) and the scatter through it.

use super::dense_normal::factor_normal;
use super::normal_equations::{NOT_ELIMINATED, NormalEquations};

/// Where each factor's `Jᵀ Ω J` and `Jᵀ Ω r` entries go, computed once per pattern.
#[derive(Default)]
pub struct AssemblyPlan {
    /// The blocks of `H` each factor adds to, factor after factor.
    blocks: Vec<BlockRuns>,
    /// Per factor (and one past the last), its first block in `blocks` / run in `gradient`.
    factor_blocks: Vec<u32>,
    factor_gradient: Vec<u32>,
    /// The runs of `g` each factor adds to: one per free variable of the factor, its rows of
    /// `g` from the factor's first Jacobian column of it.
    gradient: Vec<Run>,
}

/// One block of a factor's dense column-major `C×C` product, added to `H` as `runs` runs of
/// consecutive entries: run `t` adds `len − f` entries from `entry + t·entry_step + f` to
/// as many consecutive values of `H` from `slot + t·slot_step − s·t(t−1)/2 + f`, where
/// `f = t` in a `diagonal` block (its lower triangle) and 0 otherwise, and `s` is 1 where
/// the block's columns `shrink` (the CSC columns of a variable: each holds one entry fewer
/// than the one before) and 0 in the dense landmark blocks. A run is a column of the block,
/// or, where the block is stored by rows, a row, read from the product's symmetric
/// counterpart.
#[derive(Clone, Copy)]
struct BlockRuns {
    slot: u32,
    slot_step: u32,
    entry: u32,
    entry_step: u16,
    runs: u16,
    len: u16,
    diagonal: bool,
    shrink: bool,
}

impl BlockRuns {
    /// Adds the block's runs of the product `h` to `H`'s values `val`, for `LEN`, `RUNS` and
    /// `DIAGONAL` equal to the block's `len`, `runs` and `diagonal`.
    #[inline(always)]
    fn add<const LEN: usize, const RUNS: usize, const DIAGONAL: bool>(
        &self,
        val: &mut [f64],
        h: &[f64],
    ) {
        let (mut slot, mut entry) = (self.slot as usize, self.entry as usize);
        for t in 0..RUNS {
            let to: &mut [f64; LEN] = (&mut val[slot..slot + LEN]).try_into().expect("LEN");
            let from: &[f64; LEN] = h[entry..entry + LEN].try_into().expect("LEN");
            // In a diagonal block, rows above `t` of this window belong to the column before.
            for r in 0..LEN {
                if !DIAGONAL || r >= t {
                    to[r] += from[r];
                }
            }
            slot += self.slot_step as usize - if self.shrink { t } else { 0 };
            entry += self.entry_step as usize;
        }
    }

    /// [`BlockRuns::add`] for any shape.
    fn add_any(&self, val: &mut [f64], h: &[f64]) {
        let (mut slot, mut entry) = (self.slot as usize, self.entry as usize);
        let len = self.len as usize;
        for t in 0..self.runs as usize {
            let f = if self.diagonal { t } else { 0 };
            for (v, x) in val[slot + f..slot + len]
                .iter_mut()
                .zip(&h[entry + f..entry + len])
            {
                *v += x;
            }
            slot += self.slot_step as usize - if self.shrink { t } else { 0 };
            entry += self.entry_step as usize;
        }
    }
}

/// `len` rows of `g` from `slot`, receiving as many entries of a factor's `Jᵀ Ω r` from its
/// row `entry`.
#[derive(Clone, Copy)]
struct Run {
    slot: u32,
    entry: u32,
    len: u32,
}

impl NormalEquations {
    pub(super) fn plan<'a>(
        &self,
        factor_vars: impl Iterator<Item = &'a [usize]> + Clone,
    ) -> AssemblyPlan {
        // Sized exactly in a first pass: the plan is the largest structure built per pattern.
        let (mut factors, mut blocks, mut gradient, mut widest) = (0, 0, 0, 0);
        for vars in factor_vars.clone() {
            factors += 1;
            widest = widest.max(vars.iter().map(|&v| self.dims[v]).sum::<usize>());
            let mut free = 0;
            for &a in vars {
                if self.offsets[a].is_some() {
                    free += 1;
                    blocks += free;
                }
            }
            gradient += free;
        }
        // The plan stores its indices as u32 to shrink it: into H's values and into a factor's
        // dense C×C product.
        assert!(
            self.values.len().max(widest * widest) <= u32::MAX as usize,
            "H has fewer than 2³² stored entries (checked against memory first)"
        );
        let index =
            |i: usize| u32::try_from(i).expect("under 2³² values, product entries and blocks");
        let small = |i: usize| u16::try_from(i).expect("a factor has under 2¹⁶ columns");
        let mut plan = AssemblyPlan {
            blocks: Vec::with_capacity(blocks),
            factor_blocks: Vec::with_capacity(factors + 1),
            factor_gradient: Vec::with_capacity(factors + 1),
            gradient: Vec::with_capacity(gradient),
        };
        let col_ptr = self.symbolic.col_ptr();
        let mut jcols = Vec::new();
        for vars in factor_vars {
            plan.factor_blocks.push(index(plan.blocks.len()));
            plan.factor_gradient.push(index(plan.gradient.len()));
            jcols.clear();
            let mut columns = 0;
            for &v in vars {
                jcols.push(columns);
                columns += self.dims[v];
            }
            for (p, &a) in vars.iter().enumerate() {
                let Some(oa) = self.offsets[a] else { continue };
                let da = self.dims[a];
                plan.gradient.push(Run {
                    slot: index(oa),
                    entry: index(jcols[p]),
                    len: index(da),
                });
                for (q, &b) in vars.iter().enumerate() {
                    // Each unordered pair once, as the lower block (row variable ≥ column one).
                    let Some(ob) = self.offsets[b] else { continue };
                    if a < b || (a == b && p != q) {
                        continue;
                    }
                    let db = self.dims[b];
                    // A run per column of the block: entry (jcols[p] + r, jcols[q] + c) of the
                    // product is at `(jcols[q] + c)·columns + jcols[p] + r`.
                    let mut block = BlockRuns {
                        slot: 0,
                        slot_step: 0,
                        entry: index(jcols[q] * columns + jcols[p]),
                        entry_step: small(columns),
                        runs: small(db),
                        len: small(da),
                        diagonal: a == b,
                        shrink: false,
                    };
                    if self.eliminated_index[a] == NOT_ELIMINATED
                        && self.eliminated_index[b] == NOT_ELIMINATED
                    {
                        // Column c of `b` holds `L₀ − c` entries, `L₀` its first's.
                        block.slot = index(col_ptr[ob] + self.below_diagonal(a, b));
                        block.slot_step = index(col_ptr[ob + 1] - col_ptr[ob] - 1);
                        block.shrink = true;
                    } else {
                        let (base, rs, cs) = self.block_layout(a, b);
                        block.slot = index(base);
                        if rs == 1 {
                            block.slot_step = index(cs);
                        } else {
                            // Stored by rows (a kept row variable, an eliminated column one):
                            // a run per row, read from the product's row, its transposed
                            // counterpart.
                            block.slot_step = index(rs);
                            block.entry = index(jcols[p] * columns + jcols[q]);
                            (block.runs, block.len) = (small(da), small(db));
                        }
                    }
                    plan.blocks.push(block);
                }
            }
        }
        plan.factor_blocks.push(index(plan.blocks.len()));
        plan.factor_gradient.push(index(plan.gradient.len()));
        debug_assert_eq!((plan.blocks.len(), plan.gradient.len()), (blocks, gradient));
        plan
    }

    /// Length of the scratch [`NormalEquations::accumulate`] needs for a factor of `rows`
    /// residual rows and `columns` Jacobian columns: `Ω J`, the dense `Jᵀ Ω J` and `Jᵀ Ω r`.
    pub fn scratch_len(rows: usize, columns: usize) -> usize {
        rows * columns + columns * columns + columns
    }

    /// Adds factor `k`'s `Jᵀ Ω J` and `Jᵀ Ω r`. `jacobian` is D×C column-major, `information`
    /// D×D column-major, `scratch` at least [`NormalEquations::scratch_len`]`(D, C)` long.
    ///
    /// The factor's whole `C×C` product is formed densely first ([`factor_normal`]) and then
    /// added entry by entry through the plan.
    pub fn accumulate(
        &mut self,
        plan: &AssemblyPlan,
        k: usize,
        residual: &[f64],
        jacobian: &[f64],
        information: &[f64],
        scratch: &mut [f64],
    ) {
        factor_normal(residual, jacobian, information, scratch, |h, g| {
            self.scatter(plan, k, h, g)
        })
    }

    /// Adds factor `k`'s dense `h = Jᵀ Ω J` (C×C column-major) and `g = Jᵀ Ω r` at the
    /// entries of its plan.
    fn scatter(&mut self, plan: &AssemblyPlan, k: usize, h: &[f64], g: &[f64]) {
        let val = &mut self.values;
        let (first, end) = (plan.factor_blocks[k], plan.factor_blocks[k + 1]);
        for block in &plan.blocks[first as usize..end as usize] {
            // The common shapes with their sizes known, so that the runs unroll.
            match (block.len, block.runs, block.diagonal) {
                (3, 3, true) => block.add::<3, 3, true>(val, h),
                (3, 3, false) => block.add::<3, 3, false>(val, h),
                (6, 6, true) => block.add::<6, 6, true>(val, h),
                (6, 6, false) => block.add::<6, 6, false>(val, h),
                (2, 2, true) => block.add::<2, 2, true>(val, h),
                (2, 3, false) => block.add::<2, 3, false>(val, h),
                (3, 6, false) => block.add::<3, 6, false>(val, h),
                _ => block.add_any(val, h),
            }
        }
        let (first, end) = (plan.factor_gradient[k], plan.factor_gradient[k + 1]);
        for run in &plan.gradient[first as usize..end as usize] {
            let (row, column, len) = (run.slot as usize, run.entry as usize, run.len as usize);
            for (v, x) in self.g[row..row + len]
                .iter_mut()
                .zip(&g[column..column + len])
            {
                *v += x;
            }
        }
    }
}
