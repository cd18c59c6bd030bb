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

use faer::{Mat, MatRef};

use super::front::Front;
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
    pub(super) front: Mat<f64>,
    /// `[y; u]`.
    pub(super) rhs: Mat<f64>,
    /// Frontal dimension.
    pub(super) f: usize,
    /// The separator's `δ` this clique was last back-substituted with (for wildfire).
    pub(super) solved_at: Vec<f64>,
}

impl Clique {
    pub(super) fn frontal_dim(&self) -> usize {
        self.f
    }

    pub(super) fn separator_dim(&self) -> usize {
        self.front.nrows() - self.f
    }

    pub(super) fn l11(&self) -> MatRef<'_, f64> {
        self.front.as_ref().submatrix(0, 0, self.f, self.f)
    }

    pub(super) fn l21(&self) -> MatRef<'_, f64> {
        self.front
            .as_ref()
            .submatrix(self.f, 0, self.separator_dim(), self.f)
    }

    pub(super) fn update(&self) -> MatRef<'_, f64> {
        let s = self.separator_dim();
        self.front.as_ref().submatrix(self.f, self.f, s, s)
    }

    pub(super) fn update_rhs(&self) -> MatRef<'_, f64> {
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
    pub(super) fn clique(&self, c: usize) -> &Clique {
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
        let symbolic = self.symbolic(order, factors, orphans);
        let (clique_at, members) = supernodes(&symbolic, order, layout);
        let Symbolic {
            own_factors,
            own_orphans,
            structure,
            ..
        } = symbolic;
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

    /// The symbolic elimination of `order`: each factor and orphan goes to its
    /// first-eliminated variable; the row structure of each column of `L` (positions after
    /// it) and the elimination tree follow.
    fn symbolic(
        &self,
        order: &[usize],
        factors: &[(FactorId, &LinearFactor)],
        orphans: &[usize],
    ) -> Symbolic {
        let m = order.len();
        let pos: HashMap<usize, usize> = order.iter().enumerate().map(|(p, &v)| (v, p)).collect();
        let mut own_factors: Vec<Vec<usize>> = vec![Vec::new(); m];
        let mut own_orphans: Vec<Vec<usize>> = vec![Vec::new(); m];
        let first = |vars: &[usize]| vars.iter().map(|v| pos[v]).min().expect("non-empty");
        for (k, (_, f)) in factors.iter().enumerate() {
            own_factors[first(&f.vars)].push(k);
        }
        for (k, &o) in orphans.iter().enumerate() {
            own_orphans[first(&self.clique(o).separator)].push(k);
        }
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
        Symbolic {
            own_factors,
            own_orphans,
            structure,
            etree_children,
        }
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

/// The symbolic elimination of an ordered set of variables (positions in the order).
struct Symbolic {
    /// Per position, the factors and orphans that go to it (first eliminated of theirs).
    own_factors: Vec<Vec<usize>>,
    own_orphans: Vec<Vec<usize>>,
    /// Per position, the positions after it in its column of `L`.
    structure: Vec<Vec<usize>>,
    /// The elimination tree's children of each position.
    etree_children: Vec<Vec<usize>>,
}

/// The cliques of the elimination: `(clique of each position, each clique's positions)`.
/// Position `p` joins the clique K of a child c (c last in K) when the rows this adds to K's
/// columns, ({p} ∪ structure(p)) ∖ structure(c), are none (a fundamental supernode) or, for
/// large separators, at most [`RELAXED_ZEROS`] of the merged front. Fewer, larger fronts save
/// the copy of each one's marginal factor into the next.
fn supernodes(
    symbolic: &Symbolic,
    order: &[usize],
    layout: &Layout,
) -> (Vec<usize>, Vec<Vec<usize>>) {
    let (structure, etree_children) = (&symbolic.structure, &symbolic.etree_children);
    let m = order.len();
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
    (clique_at, members)
}
