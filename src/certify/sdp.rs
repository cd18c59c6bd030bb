//! An independent oracle for small graphs: SE-Sync's dual semidefinite program solved by
//! clarabel's interior-point method (feature `sdp`, which needs a system BLAS/LAPACK).
//!
//! `maximise Σᵢ tr Λᵢ  subject to  M′ − BlockDiag(Λ₁, 0, Λ₂, 0, …) ⪰ 0`
//!
//! over symmetric `Λᵢ` (d × d, one per rotation), with `M′` the data matrix without the first
//! pose's translation row and column: the common translation is an exact null vector of every
//! `M − BlockDiag(Λ)`, and anchoring it makes a strictly feasible point exist. By weak duality
//! the optimum d* is a lower bound on F*, equal to it when the relaxation is tight; it owes
//! nothing to the staircase or the certificate, which makes it a check of both.
//!
//! In clarabel's form `min qᵀλ, A λ + s = b, s ∈ 𝕊₊`: `s = svec(M′ − BlockDiag(Λ))` with
//! `svec` the upper triangle column by column, off-diagonals scaled by √2; `b = svec(M′)`,
//! and `A` has one entry per multiplier. The PSD slack has M's sparsity, so clarabel's
//! chordal decomposition keeps the interior-point steps sparse. M is divided by its largest
//! weight first (the interior point's tolerances are absolute as well as relative), and the
//! optimum multiplied back.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::Serialize;
use thiserror::Error;

use super::{CertifyError, Layout, SymmetricSparse};
use crate::graph::Values;
use crate::init::{PointSighting, RelativePose};

/// The largest problem the oracle accepts, as `nnz(L)² / side` with `nnz(L)` the stored
/// entries of the Cholesky factor of `M′` under AMD (clarabel's cliques come from that chordal
/// extension; the measure is `Σ cⱼ²` with every column count replaced by the mean).
/// Measured here: intel's first 400 poses (92 900) solve in about 10 s and gtsam's w100
/// (97 400) in 28 s; smallGrid3D (1.1 million) did not finish in a minute.
pub const MAX_SDP_WORK: usize = 150_000;

/// What the dual SDP gave.
#[derive(Clone, Debug, Serialize)]
pub struct SdpBound {
    /// `max Σ tr Λᵢ` (clarabel's primal objective, negated): a lower bound on F*.
    pub dual_value: f64,
    /// `Σ tr Λᵢ − η n d` at clarabel's multipliers, with η within 1 % of the smallest shift
    /// (from max(κ, τ)·10⁻¹² up) at which `S′ + ηD` factors: a lower bound on F* checked by
    /// faer.
    pub verified_lower_bound: Option<f64>,
    /// That η.
    pub verified_eta: Option<f64>,
    /// Clarabel's dual objective (negated), equal to `dual_value` at an exact solution.
    pub dual_gap_check: f64,
    /// Clarabel's status, as it names it.
    pub status: String,
    /// Clarabel's interior-point iterations.
    pub iterations: u32,
    /// Side of the PSD matrix.
    pub side: usize,
    /// Seconds in clarabel.
    pub solve_s: f64,
}

/// Why the oracle gave no bound.
#[derive(Debug, Error)]
pub enum SdpError {
    /// The graph does not fit the certificate's form.
    #[error(transparent)]
    Layout(#[from] CertifyError),
    /// Beyond [`MAX_SDP_WORK`].
    #[error(
        "the SDP oracle takes graphs whose chordal extension costs at most {limit} (nnz(L)²/side); this one costs {work} ({poses} poses, a {side}×{side} PSD matrix, {fill} factor entries): use the certificate (tether certify), which scales"
    )]
    TooLarge {
        /// Side of the PSD matrix.
        side: usize,
        /// Entries of the Cholesky factor of `M′` under AMD.
        fill: usize,
        /// `fill² / side`.
        work: usize,
        /// Poses in the graph.
        poses: usize,
        /// [`MAX_SDP_WORK`].
        limit: usize,
    },
    /// Clarabel refused the problem data (its message).
    #[error("clarabel refused the problem: {0}")]
    Solver(String),
    /// Clarabel stopped without a solution (its status).
    #[error("clarabel stopped without a solution: {0}")]
    NotSolved(String),
}

/// Index of entry `(i, j)`, `i ≤ j`, in the column-major upper-triangle vectorisation.
fn svec_index(i: usize, j: usize) -> usize {
    j * (j + 1) / 2 + i
}

/// Solves the dual SDP of SE-Sync's relaxation for the `relative` measurements and landmark
/// `sightings` (whose keys must have values in `values`, for the layout only).
pub fn sdp_dual_bound(
    relative: &[RelativePose],
    sightings: &[PointSighting],
    values: &Values,
) -> Result<SdpBound, SdpError> {
    let layout = Layout::new(relative, sightings, values)?;
    let (n, d) = (layout.poses, layout.dimension);
    let w = d + 1;
    // M′: drop column d (the first pose's translation).
    let anchored = |k: usize| if k > d { k - 1 } else { k };
    let side = layout.data.dim() - 1;
    let fill = chordal_fill(&layout.data, d)?;
    let work = fill * fill / side.max(1);
    if work > MAX_SDP_WORK {
        return Err(SdpError::TooLarge {
            side,
            fill,
            work,
            poses: n,
            limit: MAX_SDP_WORK,
        });
    }
    // Translation and landmark columns rescaled to the rotations' diagonal: with t = s t′ the
    // SDP over D M D (D = 1 on rotations) has the same optimum and multipliers, and metres
    // no longer dwarf radians in the interior point's conditioning.
    let diagonal: Vec<f64> = (0..layout.data.dim())
        .map(|c| {
            layout
                .data
                .entries()
                .find(|&(r, cc, _)| r == c && cc == c)
                .map_or(0.0, |e| e.2)
        })
        .collect();
    let is_rotation = |c: usize| c < n * w && c % w < d;
    let rotation_mean = (0..diagonal.len())
        .filter(|&c| is_rotation(c))
        .map(|c| diagonal[c])
        .sum::<f64>()
        / (n * d) as f64;
    let column_scale: Vec<f64> = (0..diagonal.len())
        .map(|c| {
            if is_rotation(c) || diagonal[c] <= 0.0 {
                1.0
            } else {
                (rotation_mean / diagonal[c]).sqrt()
            }
        })
        .collect();
    let sqrt2 = std::f64::consts::SQRT_2;
    let mut b = vec![0.0; side * (side + 1) / 2];
    for (r, c, v) in layout.data.entries() {
        if r > c || r == d || c == d {
            continue;
        }
        let (i, j) = (anchored(r), anchored(c));
        let v = v * column_scale[r] * column_scale[c] / layout.scale;
        b[svec_index(i, j)] = if i == j { v } else { sqrt2 * v };
    }
    // One variable per upper-triangle entry of each Λₖ; column-major A with one entry each.
    let per_pose = d * (d + 1) / 2;
    let unknowns = n * per_pose;
    let mut q = Vec::with_capacity(unknowns);
    let mut row = Vec::with_capacity(unknowns);
    let mut value = Vec::with_capacity(unknowns);
    for k in 0..n {
        for bcol in 0..d {
            for a in 0..=bcol {
                let (i, j) = (anchored(k * w + a), anchored(k * w + bcol));
                row.push(svec_index(i, j));
                value.push(if a == bcol { 1.0 } else { sqrt2 });
                q.push(if a == bcol { -1.0 } else { 0.0 });
            }
        }
    }
    let a = CscMatrix::new(b.len(), unknowns, (0..=unknowns).collect(), row, value);
    let p = CscMatrix::zeros((unknowns, unknowns));
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .chordal_decomposition_enable(true)
        .build()
        .map_err(|e| SdpError::Solver(e.to_string()))?;
    let cones = [SupportedConeT::PSDTriangleConeT(side)];
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
        .map_err(|e| SdpError::Solver(e.to_string()))?;
    solver.solve();
    let solution = &solver.solution;
    let status = format!("{:?}", solution.status);
    if !matches!(
        solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return Err(SdpError::NotSolved(status));
    }
    // Verify clarabel's multipliers with faer: the smallest η at which S′ + ηD factors makes
    // Σ tr Λᵢ − η n d a lower bound on F* whatever the interior point's tolerances were.
    let mut entries: Vec<(usize, usize, f64)> = layout.data.entries().collect();
    let mut trace = 0.0;
    let mut x = solution.x.iter().map(|v| v * layout.scale);
    for k in 0..n {
        for bcol in 0..d {
            for a in 0..=bcol {
                let lambda = x.next().expect("one unknown per entry");
                entries.push((k * w + a, k * w + bcol, -lambda));
                if a == bcol {
                    trace += lambda;
                } else {
                    entries.push((k * w + bcol, k * w + a, -lambda));
                }
            }
        }
    }
    let slack = SymmetricSparse::from_triplets(layout.data.dim(), entries);
    let mut reduced = layout.reduced(&slack);
    let mut passes = |eta| layout.factors_shifted(&mut reduced, eta);
    // The first decade that passes, then a geometric bisection down to 1 % of η between it
    // and the decade below (each step one factorisation), so that the bound loses η n d with
    // η within 1 % of the smallest shift that factors.
    let verified_eta = (-12..=3)
        .map(|k| layout.scale * 10f64.powi(k))
        .find(|&eta| passes(eta))
        .map(|mut high| {
            let mut low = high / 10.0;
            while high > 1.01 * low {
                let middle = (low * high).sqrt();
                if passes(middle) {
                    high = middle;
                } else {
                    low = middle;
                }
            }
            high
        });
    Ok(SdpBound {
        dual_value: -solution.obj_val * layout.scale,
        verified_lower_bound: verified_eta.map(|eta| trace - eta * (n * d) as f64),
        verified_eta,
        dual_gap_check: -solution.obj_val_dual * layout.scale,
        status,
        iterations: solution.iterations,
        side,
        solve_s: solution.solve_time,
    })
}

/// Stored entries of the Cholesky factor of `M′` under AMD (faer's symbolic analysis): the
/// size of the chordal extension clarabel's decomposition works on.
fn chordal_fill(m: &SymmetricSparse, drop: usize) -> Result<usize, SdpError> {
    use faer::sparse::linalg::cholesky::{
        CholeskySymbolicParams, SymmetricOrdering, factorize_symbolic_cholesky,
    };
    use faer::sparse::{Pair, SymbolicSparseColMat};
    let index = |k: usize| if k > drop { k - 1 } else { k };
    let pairs: Vec<Pair<usize, usize>> = m
        .entries()
        .filter(|&(r, c, _)| r >= c && r != drop && c != drop)
        .map(|(r, c, _)| Pair::new(index(r), index(c)))
        .collect();
    let side = m.dim() - 1;
    let (pattern, _) = SymbolicSparseColMat::<usize>::try_new_from_indices(side, side, &pairs)
        .map_err(|e| SdpError::Solver(format!("{e:?}")))?;
    let symbolic = factorize_symbolic_cholesky(
        pattern.as_ref(),
        faer::Side::Lower,
        SymmetricOrdering::Amd,
        CholeskySymbolicParams::default(),
    )
    .map_err(|e| SdpError::Solver(format!("{e:?}")))?;
    Ok(symbolic.len_val())
}
