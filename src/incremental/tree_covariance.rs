//! Covariance blocks from the Bayes tree: columns of `Σ = (L Lᵀ)⁻¹` by forward and back
//! substitution along the paths between the cliques asked for and their roots, touching no
//! other clique.

use rustc_hash::FxHashMap as HashMap;

use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};

use faer::{Accum, Mat, MatRef, Par};

use super::bayes_tree::{BayesTree, Layout};

impl BayesTree {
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
