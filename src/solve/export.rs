//! The linear system of a graph at some values, exported as `sprs` matrices for other tools
//! (SciPy, MATLAB, Julia) or to diagnose a singular system — GTSAM's `sparseJacobian_`,
//! g2o's `saveHessian`.
//!
//! **Ordering**: columns (and `H`'s rows) are the scalar unknowns of the free variables in
//! the order of the [`Values`], each variable's tangent coordinates in their own order (see
//! [`super::Marginals`] for the convention); the variables held fixed (the given ones and the
//! gauge's) have no columns; [`LinearSystem::columns`] names the variable of every column.
//! `J`'s rows are the factors' residual rows, factor after factor in the order of
//! [`FactorGraph::factors`]; `Ω` is block diagonal with each factor's information matrix, so
//! `H = Jᵀ Ω J` and `g = Jᵀ Ω r` (half the chi2's gradient). A factor with a robust kernel
//! enters `Ω` scaled by its weight `ρ′(s)`, as in the solver's iteratively reweighted step.
//! A partial gauge's pinned coordinates are not applied here: they are the solver's device.

use std::io::{self, Write};

use sprs::{CsMat, TriMat};

use super::Gauge;
use super::error::SolveError;
use super::gauge::{GaugeChoice, choose_gauge};
use super::workspace::Workspace;
use crate::graph::{FactorGraph, Key, Values, Variable};

/// `J`, `Ω`, `r`, `H` and `g` at some values.
pub struct LinearSystem {
    /// `∂r/∂δ`, residual rows × free scalar unknowns.
    pub jacobian: CsMat<f64>,
    /// Block-diagonal `Ω` of the residual rows.
    pub information: CsMat<f64>,
    /// The residuals `r`, factor after factor.
    pub residuals: Vec<f64>,
    /// `H = JᵀΩJ`, both triangles stored.
    pub hessian: CsMat<f64>,
    /// `g = JᵀΩr`.
    pub gradient: Vec<f64>,
    /// The variable and tangent coordinate of every column.
    pub columns: Vec<(Key, usize)>,
}

impl LinearSystem {
    /// Linearises `graph` at `values` with `fixed` and the gauge `gauge` removed.
    pub fn at(
        graph: &FactorGraph,
        values: &Values,
        fixed: &[Key],
        gauge: &Gauge,
    ) -> Result<Self, SolveError> {
        let choice = GaugeChoice {
            pinned: Vec::new(),
            ..choose_gauge(graph, values, fixed, gauge)
        };
        let mut ws = Workspace::new(graph, values, &choice, &[])?;
        ws.linearize(graph, values.variables())?;
        ws.assemble(graph, false)?;
        let dims: Vec<usize> = values.variables().iter().map(Variable::dim).collect();
        let n = ws.normal.dim();
        let mut columns = vec![(Key(0), 0); n];
        for (v, &key) in values.keys().iter().enumerate() {
            if let Some(o) = ws.normal.offset(v) {
                for c in 0..dims[v] {
                    columns[o + c] = (key, c);
                }
            }
        }
        let rows = ws.residuals().len();
        let mut j = TriMat::new((rows, n));
        for (r, c, v) in ws.jacobian_entries(&dims) {
            j.add_triplet(r, c, v);
        }
        let mut omega = TriMat::new((rows, rows));
        let mut first = 0;
        for (k, f) in graph.factors().enumerate() {
            let d = f.residual_dim();
            let weight = ws.robust_weight(k, f.information());
            for (e, &w) in f.information().iter().enumerate() {
                if w != 0.0 {
                    omega.add_triplet(first + e % d, first + e / d, weight * w);
                }
            }
            first += d;
        }
        // H from the solver's assembly (its lower triangle), mirrored.
        let h = ws.normal.hessian();
        let (col_ptr, row_idx, val) = (h.symbolic().col_ptr(), h.symbolic().row_idx(), h.val());
        let mut full = TriMat::new((n, n));
        for col in 0..n {
            for p in col_ptr[col]..col_ptr[col + 1] {
                full.add_triplet(row_idx[p], col, val[p]);
                if row_idx[p] != col {
                    full.add_triplet(col, row_idx[p], val[p]);
                }
            }
        }
        Ok(Self {
            jacobian: j.to_csc(),
            information: omega.to_csc(),
            residuals: ws.residuals().to_vec(),
            hessian: full.to_csc(),
            gradient: ws.normal.gradient().to_vec(),
            columns,
        })
    }
}

/// Writes `m` in Matrix Market coordinate form, general (both triangles of a symmetric matrix).
pub fn write_matrix_market(out: &mut dyn Write, m: &CsMat<f64>) -> io::Result<()> {
    let mut buffer = io::BufWriter::new(out);
    sprs::io::write_matrix_market_to_bufwrite(&mut buffer, m)?;
    buffer.flush()
}

/// A vector as a Matrix Market `n × 1` matrix (every entry stored).
pub fn column_matrix(v: &[f64]) -> CsMat<f64> {
    let mut t = TriMat::new((v.len(), 1));
    for (i, &x) in v.iter().enumerate() {
        t.add_triplet(i, 0, x);
    }
    t.to_csc()
}
