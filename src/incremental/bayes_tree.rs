//! The Bayes tree: the square-root information matrix `R = Lᵀ` of the linearised problem,
//! stored clique by clique, with the cached marginal factor each clique passes to its parent.
//!
//! A clique `C` holds frontal variables `F` and separator variables `S` (variables eliminated
//! later, all in `C`'s ancestors) and the conditional density `p(F | S)` as the dense blocks of
//! the supernodal Cholesky factor:
//!
//! ```text
//!   [ H_FF  H_FS ]   [ L₁₁  0 ] [ L₁₁ᵀ  L₂₁ᵀ ]   [ 0  0 ]
//!   [ H_SF  H_SS ] = [ L₂₁  I ] [ 0     I    ] + [ 0  U ]      L₁₁ y = b_F,  u = b_S − L₂₁ y
//! ```
//!
//! where `H` is the clique's front (its own factors plus its children's `U`, extend-added) and
//! `U` (with its right-hand side `u`) is the marginal factor on `S` that goes to the parent.
//! Because a clique's factorisation depends only on its subtree, an update that changes the
//! factors of some variables recomputes only their cliques and their ancestors (the *top*); the
//! subtrees hanging off the top (the *orphans*) re-enter through their cached `U`, unchanged.
//! Back-substitution `L₁₁ᵀ δ_F = y − L₂₁ᵀ δ_S` runs from the roots down and stops in a subtree
//! once the change of its root's `δ` is below a threshold (wildfire).
//!
//! Every traversal is iterative (an explicit stack), so deep trees cannot overflow the stack.

use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{
    LltError, LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatRef, Par};

use crate::graph::FactorId;

/// The fraction of explicit zeros a relaxed supernode may hold.
const RELAXED_ZEROS: f64 = 0.1;

/// Relaxed supernodes only where the separator has at least this many scalar rows: there the
/// copy of marginal factors dominates; below, larger cliques would only enlarge the tops of
/// updates (measured on intel, M3500 and sphere2500: 24 suits both 3- and 6-dim poses).
const RELAXED_MIN_SEPARATOR_DIM: usize = 24;

/// "No clique" in [`BayesTree::clique_of`].
pub(super) const NONE: usize = usize::MAX;

/// A factor linearised at the linearisation point: `½ δᵀ H δ + gᵀ δ` over `vars`
/// (`H = w Jᵀ Ω J`, `g = w Jᵀ Ω r`, `w` the robust weight), `H` column-major.
#[derive(Clone, Debug)]
pub(super) struct LinearFactor {
    pub vars: Vec<usize>,
    pub hessian: Vec<f64>,
    pub gradient: Vec<f64>,
}

/// The variables' tangent layout: dimension and offset in the stacked `δ` of each variable.
pub(super) struct Layout<'a> {
    pub dims: &'a [usize],
    pub offsets: &'a [usize],
}

/// One clique: the conditional `p(F | S)` and the marginal factor `(U, u)` it passes up.
pub(super) struct Clique {
    pub frontal: Vec<usize>,
    pub separator: Vec<usize>,
    pub parent: Option<usize>,
    pub children: Vec<usize>,
    /// The factors whose first-eliminated variable is frontal here.
    pub factors: Vec<FactorId>,
    /// The factored front `[L₁₁ ·; L₂₁ U]` (the upper right block is not used).
    front: Mat<f64>,
    /// `[y; u]`.
    rhs: Mat<f64>,
    /// Frontal dimension.
    f: usize,
    /// The separator's `δ` this clique was last back-substituted with (for wildfire).
    solved_at: Vec<f64>,
}

impl Clique {
    fn frontal_dim(&self) -> usize {
        self.f
    }

    fn separator_dim(&self) -> usize {
        self.front.nrows() - self.f
    }

    fn l11(&self) -> MatRef<'_, f64> {
        self.front.as_ref().submatrix(0, 0, self.f, self.f)
    }

    fn l21(&self) -> MatRef<'_, f64> {
        self.front
            .as_ref()
            .submatrix(self.f, 0, self.separator_dim(), self.f)
    }

    fn update(&self) -> MatRef<'_, f64> {
        let s = self.separator_dim();
        self.front.as_ref().submatrix(self.f, self.f, s, s)
    }

    fn update_rhs(&self) -> MatRef<'_, f64> {
        self.rhs.as_ref().subrows(self.f, self.separator_dim())
    }

    /// Scalar entries of the factor `L` this clique holds (its lower triangle and `L₂₁`).
    pub fn factor_entries(&self) -> usize {
        let f = self.frontal_dim();
        f * (f + 1) / 2 + self.separator_dim() * f
    }

    /// Bytes of dense storage (the front and its right-hand side).
    pub fn bytes(&self) -> usize {
        let n = self.front.nrows();
        8 * (n * n + n)
    }
}

/// The part of the tree an update re-eliminates.
pub(super) struct Top {
    /// The cliques removed (the affected ones and all their ancestors).
    pub cliques: Vec<usize>,
    /// Their frontal variables.
    pub variables: Vec<usize>,
    /// The factors they hold.
    pub factors: Vec<FactorId>,
    /// Children of removed cliques that stay: their cached `U` re-enters the new top.
    pub orphans: Vec<usize>,
}

/// The new top, eliminated and not yet part of the tree.
pub(super) struct Eliminated {
    /// The new cliques, children before parents; `parent` indexes this list.
    cliques: Vec<Clique>,
    /// `(orphan, index of its new parent in cliques)`.
    orphan_parents: Vec<(usize, usize)>,
}

impl Eliminated {
    /// Number of new cliques.
    pub fn len(&self) -> usize {
        self.cliques.len()
    }

    /// Scalar columns refactored.
    pub fn columns(&self) -> usize {
        self.cliques.iter().map(Clique::frontal_dim).sum()
    }
}

/// The Bayes tree over the smoother's variables (dense indices `0..n`).
#[derive(Default)]
pub(super) struct BayesTree {
    cliques: Vec<Option<Clique>>,
    free: Vec<usize>,
    roots: Vec<usize>,
    /// The clique where each variable is frontal ([`NONE`] before its first elimination).
    pub clique_of: Vec<usize>,
    /// Scalar entries of `L` over all cliques.
    pub entries: usize,
    /// Per clique: the epoch in which it was last marked (a set without clearing).
    mark: Vec<u64>,
    epoch: u64,
}

impl BayesTree {
    fn clique(&self, c: usize) -> &Clique {
        self.cliques[c].as_ref().expect("live clique")
    }

    /// The separator of clique `c`.
    pub fn separator(&self, c: usize) -> &[usize] {
        &self.clique(c).separator
    }

    /// Number of live cliques.
    pub fn len(&self) -> usize {
        self.cliques.len() - self.free.len()
    }

    /// The live cliques.
    pub fn iter(&self) -> impl Iterator<Item = &Clique> {
        self.cliques.iter().flatten()
    }

    fn next_epoch(&mut self) -> u64 {
        self.epoch += 1;
        if self.mark.len() < self.cliques.len() {
            self.mark.resize(self.cliques.len(), 0);
        }
        self.epoch
    }

    /// The top to re-eliminate when the factors on `affected` change and the variables
    /// `relinearized` move: every clique where an affected variable is frontal, every clique
    /// that holds a relinearised variable (frontal or separator: its conditional was taken in
    /// the old chart), and all their ancestors.
    pub fn mark_top(&mut self, affected: &[usize], relinearized: &[usize]) -> Top {
        let epoch = self.next_epoch();
        let mut cliques = Vec::new();
        let mark_up = |tree: &mut Self, start: usize, cliques: &mut Vec<usize>| {
            let mut c = start;
            while tree.mark[c] != epoch {
                tree.mark[c] = epoch;
                cliques.push(c);
                match tree.clique(c).parent {
                    Some(p) => c = p,
                    None => break,
                }
            }
        };
        for &v in affected {
            let c = self.clique_of[v];
            if c != NONE {
                mark_up(self, c, &mut cliques);
            }
        }
        // The cliques holding v form a connected subtree below v's clique (running
        // intersection): descend only into children whose separator holds v.
        let mut stack = Vec::new();
        for &v in relinearized {
            let c = self.clique_of[v];
            if c == NONE {
                continue;
            }
            stack.push(c);
            while let Some(c) = stack.pop() {
                mark_up(self, c, &mut cliques);
                for &child in &self.clique(c).children {
                    if self.clique(child).separator.contains(&v) {
                        stack.push(child);
                    }
                }
            }
        }
        let mut variables = Vec::new();
        let mut factors = Vec::new();
        let mut orphans = Vec::new();
        for &c in &cliques {
            let clique = self.clique(c);
            variables.extend_from_slice(&clique.frontal);
            factors.extend_from_slice(&clique.factors);
            orphans.extend(
                clique
                    .children
                    .iter()
                    .copied()
                    .filter(|&o| self.mark[o] != epoch),
            );
        }
        Top {
            cliques,
            variables,
            factors,
            orphans,
        }
    }

    /// The top covering every variable (a full reorder and refactor).
    pub fn whole(&self) -> Top {
        let cliques: Vec<usize> = (0..self.cliques.len())
            .filter(|&c| self.cliques[c].is_some())
            .collect();
        let variables = cliques
            .iter()
            .flat_map(|&c| self.clique(c).frontal.iter().copied())
            .collect();
        let factors = cliques
            .iter()
            .flat_map(|&c| self.clique(c).factors.iter().copied())
            .collect();
        Top {
            cliques,
            variables,
            factors,
            orphans: Vec::new(),
        }
    }

    /// Eliminates the variables `order` (in that order) from the factors `factors` (each over
    /// variables of `order` only) and the orphans' marginal factors. On a pivot that is not
    /// positive, returns the variable where it failed; the tree is not changed either way.
    pub fn eliminate(
        &self,
        order: &[usize],
        factors: &[(FactorId, &LinearFactor)],
        orphans: &[usize],
        layout: &Layout,
    ) -> Result<Eliminated, usize> {
        let m = order.len();
        let pos: HashMap<usize, usize> = order.iter().enumerate().map(|(p, &v)| (v, p)).collect();
        // Symbolic: each factor and orphan goes to its first-eliminated variable.
        let mut own_factors: Vec<Vec<usize>> = vec![Vec::new(); m];
        let mut own_orphans: Vec<Vec<usize>> = vec![Vec::new(); m];
        let first = |vars: &[usize]| vars.iter().map(|v| pos[v]).min().expect("non-empty");
        for (k, (_, f)) in factors.iter().enumerate() {
            own_factors[first(&f.vars)].push(k);
        }
        for (k, &o) in orphans.iter().enumerate() {
            own_orphans[first(&self.clique(o).separator)].push(k);
        }
        // Row structure of each column of L (positions after it) and the elimination tree.
        let mut structure: Vec<Vec<usize>> = Vec::with_capacity(m);
        let mut etree_children: Vec<Vec<usize>> = vec![Vec::new(); m];
        for p in 0..m {
            let mut s: Vec<usize> = Vec::new();
            for &k in &own_factors[p] {
                s.extend(factors[k].1.vars.iter().map(|v| pos[v]));
            }
            for &k in &own_orphans[p] {
                s.extend(self.clique(orphans[k]).separator.iter().map(|v| pos[v]));
            }
            for &c in &etree_children[p] {
                s.extend_from_slice(&structure[c]);
            }
            s.retain(|&q| q > p);
            s.sort_unstable();
            s.dedup();
            if let Some(&parent) = s.first() {
                etree_children[parent].push(p);
            }
            structure.push(s);
        }
        // Supernodes: p joins the clique K of a child c (c last in K) when the rows this adds to
        // K's columns, ({p} ∪ structure(p)) ∖ structure(c), are none (a fundamental supernode)
        // or, for large separators, at most RELAXED_ZEROS of the merged front. Fewer, larger fronts save the copy of
        // each one's marginal factor into the next.
        let mut clique_at: Vec<usize> = vec![NONE; m];
        let mut members: Vec<Vec<usize>> = Vec::new();
        for p in 0..m {
            let target = etree_children[p]
                .iter()
                .copied()
                .filter(|&c| *members[clique_at[c]].last().expect("non-empty") == c)
                .map(|c| (structure[p].len() + 1 - structure[c].len(), c))
                .min()
                .filter(|&(extra, c)| {
                    let k = members[clique_at[c]].len();
                    let (cols, rows) = (k + 1, k + 1 + structure[p].len());
                    extra == 0
                        || (structure[p]
                            .iter()
                            .map(|&q| layout.dims[order[q]])
                            .sum::<usize>()
                            >= RELAXED_MIN_SEPARATOR_DIM
                            && (extra * k) as f64 <= RELAXED_ZEROS * (cols * rows) as f64)
                })
                .map(|(_, c)| c);
            match target {
                Some(c) => {
                    let k = clique_at[c];
                    members[k].push(p);
                    clique_at[p] = k;
                }
                None => {
                    clique_at[p] = members.len();
                    members.push(vec![p]);
                }
            }
        }
        // Children before parents: order the cliques by their last frontal position.
        let mut by_last: Vec<usize> = (0..members.len()).collect();
        by_last.sort_unstable_by_key(|&k| *members[k].last().expect("non-empty"));
        let mut rank = vec![0; members.len()];
        for (r, &k) in by_last.iter().enumerate() {
            rank[k] = r;
        }
        let parent_of = |k: usize| {
            let last = *members[k].last().expect("non-empty");
            structure[last].first().map(|&q| rank[clique_at[q]])
        };
        let mut new_children: Vec<Vec<usize>> = vec![Vec::new(); members.len()];
        let mut orphan_children: Vec<Vec<usize>> = vec![Vec::new(); members.len()];
        let mut orphan_parents = Vec::with_capacity(orphans.len());
        for (r, &k) in by_last.iter().enumerate() {
            if let Some(parent) = parent_of(k) {
                new_children[parent].push(r);
            }
        }
        for (p, list) in own_orphans.iter().enumerate() {
            for &k in list {
                let r = rank[clique_at[p]];
                orphan_children[r].push(orphans[k]);
                orphan_parents.push((orphans[k], r));
            }
        }
        // Numeric: factor each front, children first.
        let mut local = HashMap::default();
        let mut cliques: Vec<Clique> = Vec::with_capacity(members.len());
        for (r, &k) in by_last.iter().enumerate() {
            let frontal: Vec<usize> = members[k].iter().map(|&p| order[p]).collect();
            let last = *members[k].last().expect("non-empty");
            let separator: Vec<usize> = structure[last].iter().map(|&q| order[q]).collect();
            let mut own: Vec<usize> = members[k]
                .iter()
                .flat_map(|&p| own_factors[p].iter().copied())
                .collect();
            own.sort_unstable();
            let front = Front::assemble(
                &frontal,
                &separator,
                own.iter().map(|&i| factors[i].1),
                new_children[r]
                    .iter()
                    .map(|&c| &cliques[c])
                    .chain(orphan_children[r].iter().map(|&o| self.clique(o))),
                layout,
                &mut local,
            );
            let mut clique = front.factor(layout)?;
            clique.parent = parent_of(k);
            clique.children = new_children[r].clone();
            clique.factors = own.iter().map(|&i| factors[i].0).collect();
            cliques.push(clique);
        }
        Ok(Eliminated {
            cliques,
            orphan_parents,
        })
    }

    /// Replaces `top` by `new`; returns the ids of the new cliques.
    pub fn replace_top(&mut self, top: &Top, new: Eliminated) -> Vec<usize> {
        for &c in &top.cliques {
            self.entries -= self.clique(c).factor_entries();
            self.cliques[c] = None;
            self.free.push(c);
        }
        let removed: HashSet<usize> = top.cliques.iter().copied().collect();
        self.roots.retain(|r| !removed.contains(r));
        let ids: Vec<usize> = (0..new.cliques.len())
            .map(|_| match self.free.pop() {
                Some(c) => c,
                None => {
                    self.cliques.push(None);
                    self.cliques.len() - 1
                }
            })
            .collect();
        let mut orphans_of: Vec<Vec<usize>> = vec![Vec::new(); ids.len()];
        for &(o, r) in &new.orphan_parents {
            orphans_of[r].push(o);
            self.cliques[o].as_mut().expect("live orphan").parent = Some(ids[r]);
        }
        for (r, mut clique) in new.cliques.into_iter().enumerate() {
            clique.parent = clique.parent.map(|p| ids[p]);
            for child in &mut clique.children {
                *child = ids[*child];
            }
            clique.children.append(&mut orphans_of[r]);
            if clique.parent.is_none() {
                self.roots.push(ids[r]);
            }
            for &v in &clique.frontal {
                self.clique_of[v] = ids[r];
            }
            self.entries += clique.factor_entries();
            self.cliques[ids[r]] = Some(clique);
        }
        ids
    }

    /// Back-substitution `L₁₁ᵀ δ_F = y − L₂₁ᵀ δ_S` from the roots down into `delta`, with
    /// wildfire pruning. The cliques in `fresh` are always solved; below a solved clique, a child
    /// is solved again only when its separator's `δ` has moved by more than `threshold` since
    /// the child was last solved (every clique with `threshold` 0); otherwise its subtree is
    /// skipped. Comparing with the child's own last solve, rather than with this pass's change
    /// alone, keeps changes too small to propagate in one update from piling up over many.
    /// Returns the number of cliques solved.
    pub fn back_substitute(
        &mut self,
        delta: &mut [f64],
        fresh: &[usize],
        threshold: f64,
        layout: &Layout,
    ) -> usize {
        let mut is_fresh: HashSet<usize> = fresh.iter().copied().collect();
        let mut solved = 0;
        let mut stack: Vec<usize> = self.roots.clone();
        let mut x_s = Mat::<f64>::zeros(0, 1);
        let mut x = Vec::new();
        while let Some(c) = stack.pop() {
            let clique = self.cliques[c].as_mut().expect("live clique");
            gather(&clique.separator, delta, layout, &mut x_s);
            let must = is_fresh.remove(&c)
                || threshold == 0.0
                || clique.solved_at.len() != x_s.nrows()
                || clique
                    .solved_at
                    .iter()
                    .enumerate()
                    .any(|(i, old)| (x_s[(i, 0)] - old).abs() > threshold);
            if !must {
                continue;
            }
            solved += 1;
            // x = L₁₁⁻ᵀ (y − L₂₁ᵀ δ_S), by dot products over the front's contiguous columns.
            let f = clique.f;
            x.clear();
            x.extend_from_slice(&clique.rhs.col_as_slice(0)[..f]);
            for (j, xj) in x.iter_mut().enumerate() {
                let l21 = &clique.front.col_as_slice(j)[f..];
                *xj -= l21
                    .iter()
                    .zip(x_s.col_as_slice(0))
                    .map(|(l, v)| l * v)
                    .sum::<f64>();
            }
            for j in (0..f).rev() {
                let col = &clique.front.col_as_slice(j)[..f];
                let tail: f64 = col[j + 1..]
                    .iter()
                    .zip(&x[j + 1..])
                    .map(|(l, v)| l * v)
                    .sum();
                x[j] = (x[j] - tail) / col[j];
            }
            let mut row = 0;
            for &v in &clique.frontal {
                let (o, d) = (layout.offsets[v], layout.dims[v]);
                delta[o..o + d].copy_from_slice(&x[row..row + d]);
                row += d;
            }
            clique.solved_at.clear();
            clique
                .solved_at
                .extend((0..x_s.nrows()).map(|i| x_s[(i, 0)]));
            stack.extend_from_slice(&clique.children);
        }
        solved
    }

    /// Columns `Σ E` of the covariance `Σ = (L Lᵀ)⁻¹` restricted to the rows of `wanted`, for
    /// the unit columns `E` of the variables `columns`: forward substitution along the path from
    /// each column's clique to the root, then back-substitution along the paths to `wanted`.
    /// Only those paths are touched. Returns a `Σdims(wanted) × Σdims(columns)` matrix.
    pub fn covariance_block(
        &self,
        wanted: &[usize],
        columns: &[usize],
        layout: &Layout,
    ) -> Mat<f64> {
        let ncols: usize = columns.iter().map(|&v| layout.dims[v]).sum();
        let mut z: HashMap<usize, Mat<f64>> = HashMap::default();
        let zero = |v: usize| Mat::<f64>::zeros(layout.dims[v], ncols);
        let mut col = 0;
        for &v in columns {
            let e = z.entry(v).or_insert_with(|| zero(v));
            for i in 0..layout.dims[v] {
                e[(i, col + i)] = 1.0;
            }
            col += layout.dims[v];
        }
        // Forward: L z = e, clique by clique up every path (children before parents).
        let up = self.paths_bottom_up(columns);
        for &c in &up {
            let clique = self.clique(c);
            let f = clique.frontal_dim();
            let mut zf = Mat::<f64>::zeros(f, ncols);
            stack_rows(&clique.frontal, &mut z, layout, ncols, &mut zf);
            solve_lower_triangular_in_place(clique.l11(), zf.as_mut(), Par::Seq);
            unstack_rows(&clique.frontal, zf.as_ref(), layout, &mut z);
            if !clique.separator.is_empty() {
                let s = clique.l21().nrows();
                let mut zs = Mat::<f64>::zeros(s, ncols);
                matmul(
                    zs.as_mut(),
                    Accum::Replace,
                    clique.l21(),
                    zf.as_ref(),
                    1.0,
                    Par::Seq,
                );
                let mut row = 0;
                for &v in &clique.separator {
                    let d = layout.dims[v];
                    let e = z.entry(v).or_insert_with(|| zero(v));
                    for j in 0..ncols {
                        for i in 0..d {
                            e[(i, j)] -= zs[(row + i, j)];
                        }
                    }
                    row += d;
                }
            }
        }
        // Backward: Lᵀ x = z along the paths to the wanted variables, parents first.
        let mut down = self.paths_bottom_up(wanted);
        down.reverse();
        let mut x: HashMap<usize, Mat<f64>> = HashMap::default();
        for &c in &down {
            let clique = self.clique(c);
            let f = clique.frontal_dim();
            let mut xf = Mat::<f64>::zeros(f, ncols);
            stack_rows(&clique.frontal, &mut z, layout, ncols, &mut xf);
            if !clique.separator.is_empty() {
                let s = clique.l21().nrows();
                let mut xs = Mat::<f64>::zeros(s, ncols);
                stack_rows(&clique.separator, &mut x, layout, ncols, &mut xs);
                matmul(
                    xf.as_mut(),
                    Accum::Add,
                    clique.l21().transpose(),
                    xs.as_ref(),
                    -1.0,
                    Par::Seq,
                );
            }
            solve_upper_triangular_in_place(clique.l11().transpose(), xf.as_mut(), Par::Seq);
            unstack_rows(&clique.frontal, xf.as_ref(), layout, &mut x);
        }
        let nrows: usize = wanted.iter().map(|&v| layout.dims[v]).sum();
        let mut out = Mat::<f64>::zeros(nrows, ncols);
        stack_rows(wanted, &mut x, layout, ncols, &mut out);
        out
    }

    /// The cliques on the paths from the cliques of `vars` to their roots, each once, ordered
    /// so that every clique comes before its parent.
    fn paths_bottom_up(&self, vars: &[usize]) -> Vec<usize> {
        let mut depth: HashMap<usize, usize> = HashMap::default();
        for &v in vars {
            let mut path = Vec::new();
            let mut c = self.clique_of[v];
            let base = loop {
                if let Some(&d) = depth.get(&c) {
                    break d + 1;
                }
                path.push(c);
                match self.clique(c).parent {
                    Some(p) => c = p,
                    None => break 0,
                }
            };
            for (k, &q) in path.iter().rev().enumerate() {
                depth.insert(q, base + k);
            }
        }
        let mut out: Vec<(usize, usize)> = depth.into_iter().map(|(c, d)| (d, c)).collect();
        out.sort_unstable_by(|a, b| b.cmp(a));
        out.into_iter().map(|(_, c)| c).collect()
    }
}

/// A clique's front before factorisation: `[H_FF H_FS; H_SF H_SS]` and `[b_F; b_S]`.
struct Front {
    frontal: Vec<usize>,
    separator: Vec<usize>,
    frontal_dim: usize,
    matrix: Mat<f64>,
    rhs: Mat<f64>,
}

impl Front {
    /// Sums the clique's own factors (`b = −g`) and its children's marginal factors.
    fn assemble<'a>(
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
    fn factor(mut self, layout: &Layout) -> Result<Clique, usize> {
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

    fn into_clique(self) -> Clique {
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

/// `out` ← the stacked `δ` of `vars` (one column).
fn gather(vars: &[usize], delta: &[f64], layout: &Layout, out: &mut Mat<f64>) {
    let n: usize = vars.iter().map(|&v| layout.dims[v]).sum();
    out.resize_with(n, 1, |_, _| 0.0);
    let mut row = 0;
    for &v in vars {
        let o = layout.offsets[v];
        for i in 0..layout.dims[v] {
            out[(row + i, 0)] = delta[o + i];
        }
        row += layout.dims[v];
    }
}

/// `out` ← the rows of `vars` in `rows` (zero where a variable has none).
fn stack_rows(
    vars: &[usize],
    rows: &mut HashMap<usize, Mat<f64>>,
    layout: &Layout,
    ncols: usize,
    out: &mut Mat<f64>,
) {
    let mut row = 0;
    for &v in vars {
        let d = layout.dims[v];
        if let Some(m) = rows.get(&v) {
            for j in 0..ncols {
                for i in 0..d {
                    out[(row + i, j)] = m[(i, j)];
                }
            }
        }
        row += d;
    }
}

/// The inverse of [`stack_rows`]: stores the row blocks of `m` under `vars`.
fn unstack_rows(
    vars: &[usize],
    m: MatRef<'_, f64>,
    layout: &Layout,
    rows: &mut HashMap<usize, Mat<f64>>,
) {
    let mut row = 0;
    for &v in vars {
        let d = layout.dims[v];
        rows.insert(v, m.subrows(row, d).to_owned());
        row += d;
    }
}
