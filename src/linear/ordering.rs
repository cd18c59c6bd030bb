//! Fill-reducing orderings of the *block* graph of the normal equations (one node per free
//! variable, an edge where a factor joins two), expanded to scalars so that each variable's
//! unknowns stay contiguous.
//!
//! - **AMD** (faer's approximate minimum degree): cheap, and the best on small and on
//!   tree-like graphs.
//! - **Nested dissection** (METIS's `METIS_NodeND`): recursively splits the graph by small
//!   vertex separators, numbered last. On a planar graph of n nodes its factor has
//!   `O(n log n)` entries and costs `O(n^{3/2})` to compute, against AMD's worse growth — what
//!   city-scale pose graphs need.
//! - **Auto**: AMD below [`ND_MIN_BLOCKS`] variables; above, both factors are estimated from
//!   the block graph's column counts and nested dissection is kept when it needs under
//!   [`ND_FLOP_RATIO`] of AMD's flops. Its supernodes are smaller, so a flop of it costs more:
//!   on city10000 it needs 0.77× AMD's flops and takes 2.4× as long; on a generated
//!   40000-pose Manhattan graph 0.15× and 0.32×.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::SymbolicSparseColMat;
use faer::sparse::linalg::amd;
use serde::{Deserialize, Serialize};

use super::error::LinearError;
use super::normal_equations::NormalEquations;

/// Which fill-reducing ordering the sparse Cholesky uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Ordering {
    /// AMD on small problems; on large ones the cheaper factor of AMD and nested dissection.
    #[default]
    Auto,
    /// Approximate minimum degree.
    Amd,
    /// METIS's nested dissection.
    #[cfg_attr(feature = "cli", value(name = "nd"))]
    NestedDissection,
}

/// One ordering analysed: its factor's entries and the flops of one numeric factorisation (from
/// the symbolic factor of the ordering kept; estimated from the block graph's column counts
/// for the others under [`Ordering::Auto`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrderingCandidate {
    /// The ordering.
    pub ordering: Ordering,
    /// Entries of its Cholesky factor.
    pub factor_entries: usize,
    /// `Σ_j c_j²` over the factor's column counts `c_j`.
    pub flops: f64,
}

/// Below this many free variables [`Ordering::Auto`] takes AMD without trying nested
/// dissection (METIS's own time, 3× AMD's there, would not be won back on the standard files
/// up to city10000).
pub const ND_MIN_BLOCKS: usize = 20_000;

/// [`Ordering::Auto`] keeps nested dissection when its factor's flops are below this fraction
/// of AMD's.
pub const ND_FLOP_RATIO: f64 = 0.5;

/// An elimination order of the block graph: `blocks[k]` is the variable eliminated `k`-th.
#[derive(Clone)]
pub(super) struct BlockOrder {
    ordering: Ordering,
    blocks: Vec<usize>,
    /// The mean dimension of the variables it was computed for.
    mean_dim: f64,
}

/// The block order of `ne`'s free variables by `ordering` (`Auto` is resolved by the caller;
/// here it means AMD).
pub(super) fn block_order(
    ne: &NormalEquations,
    ordering: Ordering,
) -> Result<BlockOrder, LinearError> {
    let dims = ne.dims();
    let mut block_of = vec![usize::MAX; dims.len()];
    let mut free_vars = Vec::new();
    for (v, _) in ne.block_neighbours() {
        block_of[v] = free_vars.len();
        free_vars.push(v);
    }
    let lower: Vec<&[usize]> = ne.block_neighbours().map(|(_, n)| n).collect();
    let perm = match ordering {
        Ordering::Auto | Ordering::Amd => {
            amd_order(free_vars.len(), lower.into_iter(), |i| block_of[i])
                .map_err(LinearError::Symbolic)?
        }
        Ordering::NestedDissection => nested_dissection(free_vars.len(), &lower, |i| block_of[i])?,
    };
    let order = BlockOrder {
        ordering: match ordering {
            Ordering::Auto => Ordering::Amd,
            other => other,
        },
        blocks: perm.into_iter().map(|b| free_vars[b]).collect(),
        mean_dim: mean_dim(ne),
    };
    // AMD's order is a postorder already.
    Ok(match order.ordering {
        Ordering::NestedDissection => order.postordered(ne),
        _ => order,
    })
}

/// AMD's and nested dissection's block orders of `ne`, each with its estimated cost. The two
/// are computed on two threads when the machine has two cores: they are independent, and
/// METIS takes most of the time, so the choice costs about one ordering instead of two.
pub(super) fn candidate_orders(
    ne: &NormalEquations,
) -> Result<[(BlockOrder, OrderingCandidate); 2], LinearError> {
    let costed = |ordering| {
        let order = block_order(ne, ordering)?;
        let cost = order.estimate(ne)?;
        Ok::<_, LinearError>((order, cost))
    };
    let (nd, amd) = super::join(
        true,
        || costed(Ordering::NestedDissection),
        || costed(Ordering::Amd),
    );
    Ok([amd?, nd?])
}

/// A block order and the candidates weighed for it.
type Choice = (BlockOrder, Vec<OrderingCandidate>);

/// The orderings chosen for the last graphs analysed with it, by a hash of their block
/// adjacency and the ordering asked for. Whoever analyses one graph several times holds one and
/// hands it to each analysis: a [`Problem`](crate::pipeline::Problem) does, so that the chordal
/// initialisation's two systems and the solve after it, which share one block graph, choose
/// once (AMD, METIS and both estimates: seconds on a million poses). The choice is a pure
/// function of the graph, so a remembered one is the one that would be made again. No
/// process-wide state: an analysis without a memory chooses afresh.
#[derive(Default)]
pub struct OrderingMemory {
    choices: std::sync::Mutex<Vec<(u64, Ordering, Choice)>>,
}

impl OrderingMemory {
    /// An empty memory.
    pub fn new() -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for OrderingMemory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let remembered = self.choices.lock().map_or(0, |c| c.len());
        write!(f, "OrderingMemory {{ {remembered} graph(s) remembered }}")
    }
}

/// How many graphs' choices an [`OrderingMemory`] keeps.
const REMEMBERED_GRAPHS: usize = 2;

/// The mean dimension of `ne`'s free variables.
fn mean_dim(ne: &NormalEquations) -> f64 {
    ne.dim() as f64 / ne.block_neighbours().count().max(1) as f64
}

/// A hash of `ne`'s free variables, block adjacency and, unless every variable has the same
/// dimension (the choice does not depend on a common one: the 2-dimensional systems of the
/// chordal initialisation choose as the 3-dimensional solve), the dimensions.
fn graph_key(ne: &NormalEquations) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut hasher = rustc_hash::FxHasher::default();
    let dims = ne.dims();
    let mut free_dims = ne.block_neighbours().map(|(v, _)| dims[v]);
    let first = free_dims.next();
    if free_dims.any(|d| Some(d) != first) {
        dims.hash(&mut hasher);
    }
    for (v, neighbours) in ne.block_neighbours() {
        v.hash(&mut hasher);
        neighbours.hash(&mut hasher);
    }
    hasher.finish()
}

/// The block order `ordering` gives `ne` and the candidates weighed for it, computed by
/// `choose` unless `memory` remembers the graph (and then remembered there).
pub(super) fn remembered_choice(
    ne: &NormalEquations,
    ordering: Ordering,
    memory: Option<&OrderingMemory>,
    choose: impl FnOnce() -> Result<Choice, LinearError>,
) -> Result<Choice, LinearError> {
    let Some(memory) = memory else {
        return choose();
    };
    let key = graph_key(ne);
    let blocks = ne.block_neighbours().count();
    let remembered = memory.choices.lock().ok().and_then(|choices| {
        choices
            .iter()
            .find(|(k, o, (order, _))| *k == key && *o == ordering && order.blocks.len() == blocks)
            .map(|(_, _, choice)| choice.clone())
    });
    if let Some((order, mut candidates)) = remembered {
        // Remembered from a graph with another common dimension: entries scale with its
        // square, flops with its cube.
        let ratio = mean_dim(ne) / order.mean_dim;
        for c in &mut candidates {
            c.factor_entries = (c.factor_entries as f64 * ratio * ratio).round() as usize;
            c.flops *= ratio.powi(3);
        }
        return Ok((order, candidates));
    }
    let choice = choose()?;
    if let Ok(mut choices) = memory.choices.lock() {
        if choices.len() == REMEMBERED_GRAPHS {
            choices.remove(0);
        }
        choices.push((key, ordering, choice.clone()));
    }
    Ok(choice)
}

impl BlockOrder {
    /// The ordering it came from.
    pub(super) fn ordering(&self) -> Ordering {
        self.ordering
    }

    /// The variables in elimination order.
    pub(super) fn blocks(&self) -> &[usize] {
        &self.blocks
    }

    /// The scalar order `(forward, inverse)`: pivot `k` eliminates unknown `forward[k]`, each
    /// variable's unknowns in a row.
    pub(super) fn scalar(&self, ne: &NormalEquations) -> (Vec<usize>, Vec<usize>) {
        let dims = ne.dims();
        let mut forward = Vec::with_capacity(ne.dim());
        for &v in &self.blocks {
            let o = ne.offset(v).expect("free");
            forward.extend(o..o + dims[v]);
        }
        let mut inverse = vec![0usize; forward.len()];
        for (k, &s) in forward.iter().enumerate() {
            inverse[s] = k;
        }
        (forward, inverse)
    }

    /// The factor's size and flops estimated from the block graph's column counts (faer's
    /// elimination tree and column counts, nearly linear in the graph): block column `j` with
    /// `c_j` blocks stands for `d_j` scalar columns of about `d̄ c_j` entries each (`d̄` the
    /// mean variable dimension), so entries `≈ Σ d_j d̄ c_j` and flops `≈ Σ d_j (d̄ c_j)²`.
    pub(super) fn estimate(&self, ne: &NormalEquations) -> Result<OrderingCandidate, LinearError> {
        let dims = ne.dims();
        let (_, counts) = self.elimination_tree(ne);
        let mean_dim = mean_dim(ne);
        let (mut entries, mut flops) = (0.0, 0.0);
        for (&v, &c) in self.blocks.iter().zip(&counts) {
            let column = mean_dim * c as f64;
            entries += dims[v] as f64 * column;
            flops += dims[v] as f64 * column * column;
        }
        Ok(OrderingCandidate {
            ordering: self.ordering,
            factor_entries: entries.round() as usize,
            flops,
        })
    }

    /// The elimination tree of the block graph in this order (`parent[k]` of position `k`,
    /// −1 at a root) and the block column counts of its factor (faer's, nearly linear in the
    /// graph).
    fn elimination_tree(&self, ne: &NormalEquations) -> (Vec<isize>, Vec<usize>) {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::sparse::SymbolicSparseColMat;
        use faer::sparse::linalg::cholesky::simplicial;
        let dims = ne.dims();
        let n = self.blocks.len();
        let mut position = vec![usize::MAX; dims.len()];
        for (k, &v) in self.blocks.iter().enumerate() {
            position[v] = k;
        }
        // The upper triangle of the permuted block pattern, diagonal included.
        let mut columns: Vec<Vec<usize>> = (0..n).map(|k| vec![k]).collect();
        for (v, neighbours) in ne.block_neighbours() {
            for &a in neighbours {
                let (p, q) = (position[v], position[a]);
                columns[p.max(q)].push(p.min(q));
            }
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0usize);
        for column in &mut columns {
            column.sort_unstable();
            column.dedup();
            row_idx.extend_from_slice(column);
            col_ptr.push(row_idx.len());
        }
        drop(columns);
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let mut etree = vec![0isize; n];
        let mut counts = vec![0usize; n];
        let mut mem = MemBuffer::new(simplicial::prefactorize_symbolic_cholesky_scratch::<usize>(
            n, nnz,
        ));
        simplicial::prefactorize_symbolic_cholesky(
            &mut etree,
            &mut counts,
            pattern.as_ref(),
            MemStack::new(&mut mem),
        );
        (etree, counts)
    }

    /// The same elimination, renumbered in a postorder of its elimination tree (children in
    /// increasing order before their parent): every subtree becomes a range of consecutive
    /// positions, as the supernodal factorisation's two threads need, with the same factor
    /// and flops. METIS's nested dissection is not one where a part it bisects is
    /// disconnected.
    fn postordered(self, ne: &NormalEquations) -> Self {
        let (etree, _) = self.elimination_tree(ne);
        let n = etree.len();
        // Children lists: first child and next sibling, built from the last node down so that
        // each list is increasing.
        let (mut first_child, mut next_sibling) = (vec![usize::MAX; n], vec![usize::MAX; n]);
        for k in (0..n).rev() {
            if let Ok(p) = usize::try_from(etree[k]) {
                next_sibling[k] = first_child[p];
                first_child[p] = k;
            }
        }
        let mut order = Vec::with_capacity(n);
        let mut stack = Vec::new();
        for root in (0..n).filter(|&k| etree[k] < 0) {
            stack.push(root);
            while let Some(&top) = stack.last() {
                let child = first_child[top];
                if child == usize::MAX {
                    order.push(top);
                    stack.pop();
                } else {
                    // Descend into the next unvisited child, unlinking it.
                    first_child[top] = next_sibling[child];
                    stack.push(child);
                }
            }
        }
        Self {
            blocks: order.into_iter().map(|k| self.blocks[k]).collect(),
            ..self
        }
    }
}

/// METIS's nested dissection of the graph of `n` nodes whose lower adjacency lists are `lower`
/// (entries mapped to nodes by `node`): the elimination order, `perm[k]` = the node eliminated
/// `k`-th.
#[allow(unsafe_code)] // The one FFI call of the crate (SAFETY below).
fn nested_dissection(
    n: usize,
    lower: &[&[usize]],
    node: impl Fn(usize) -> usize,
) -> Result<Vec<usize>, LinearError> {
    use metis_sys::idx_t;
    if n == 0 {
        return Ok(Vec::new());
    }
    let too_large = || LinearError::TooLargeForMetis { nodes: n };
    // METIS wants both directions of every edge, without self loops.
    let mut degree = vec![0usize; n];
    for (j, list) in lower.iter().enumerate() {
        for &i in *list {
            let i = node(i);
            if i != j {
                degree[i] += 1;
                degree[j] += 1;
            }
        }
    }
    let mut xadj: Vec<idx_t> = Vec::with_capacity(n + 1);
    let mut total = 0usize;
    xadj.push(0);
    for d in &degree {
        total += d;
        xadj.push(idx_t::try_from(total).map_err(|_| too_large())?);
    }
    let mut fill: Vec<usize> = xadj[..n].iter().map(|&x| x as usize).collect();
    let mut adjncy: Vec<idx_t> = vec![0; total];
    for (j, list) in lower.iter().enumerate() {
        for &i in *list {
            let i = node(i);
            if i != j {
                adjncy[fill[i]] = j as idx_t;
                fill[i] += 1;
                adjncy[fill[j]] = i as idx_t;
                fill[j] += 1;
            }
        }
    }
    let mut nvtxs = idx_t::try_from(n).map_err(|_| too_large())?;
    let mut options = [0 as idx_t; metis_sys::METIS_NOPTIONS as usize];
    let mut perm: Vec<idx_t> = vec![0; n];
    let mut iperm: Vec<idx_t> = vec![0; n];
    // SAFETY: the pointers are to live buffers of the sizes METIS_NodeND reads and writes
    // (`xadj` n + 1, `adjncy` xadj[n], `perm` and `iperm` n, `options` METIS_NOPTIONS); a null
    // `vwgt` means unit weights.
    let status = unsafe {
        metis_sys::METIS_SetDefaultOptions(options.as_mut_ptr());
        metis_sys::METIS_NodeND(
            &mut nvtxs,
            xadj.as_mut_ptr(),
            adjncy.as_mut_ptr(),
            std::ptr::null_mut(),
            options.as_mut_ptr(),
            perm.as_mut_ptr(),
            iperm.as_mut_ptr(),
        )
    };
    if status != metis_sys::rstatus_et_METIS_OK {
        return Err(LinearError::Metis { status });
    }
    // METIS's manual: row k of the permuted matrix is row perm[k] of the original.
    Ok(perm.into_iter().map(|p| p as usize).collect())
}

/// faer's AMD on a graph of `n` nodes given as adjacency lists (node `k`'s list is the
/// `k`-th item, its entries mapped to node numbers by `node`); returns the elimination order
/// (`perm[k]` = the node eliminated `k`-th).
pub(crate) fn amd_order<'a>(
    n: usize,
    adjacency: impl Iterator<Item = &'a [usize]>,
    node: impl Fn(usize) -> usize,
) -> Result<Vec<usize>, faer::sparse::FaerError> {
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0usize);
    for list in adjacency {
        row_idx.extend(list.iter().map(|&i| node(i)));
        col_ptr.push(row_idx.len());
    }
    let nnz = row_idx.len();
    let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
    let mut perm = vec![0usize; n];
    let mut perm_inv = vec![0usize; n];
    let mut mem = MemBuffer::new(amd::order_scratch::<usize>(n, nnz));
    amd::order(
        &mut perm,
        &mut perm_inv,
        pattern.as_ref(),
        amd::Control::default(),
        MemStack::new(&mut mem),
    )?;
    Ok(perm)
}
