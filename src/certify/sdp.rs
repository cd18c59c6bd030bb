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
//!
//! Clarabel's last digits follow the machine's BLAS (5e-4 to 7e-6 relative on 300-pose
//! prefixes here), so a dense barrier path (`sdp_refine.rs`) continues from its multipliers,
//! or starts from scratch where clarabel's chordal extension would cost too much. Each bound
//! reported is then verified the same way: the smallest shift η at which faer factors
//! `S′ + ηD` turns `Σ tr Λᵢ − η n d` into a lower bound on F*.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::Serialize;
use thiserror::Error;

use super::sdp_refine::{MAX_REFINE_SIDE, Multiplier, refine};
use super::{CertifyError, Layout, SymmetricSparse};
use crate::graph::Values;
use crate::init::{PointSighting, RelativePose};

/// The largest problem clarabel is given, as `nnz(L)² / side` with `nnz(L)` the stored
/// entries of the Cholesky factor of `M′` under AMD (clarabel's cliques come from that chordal
/// extension; the measure is `Σ cⱼ²` with every column count replaced by the mean).
/// Measured here: intel's first 400 poses (92 900) solve in about 10 s and gtsam's w100
/// (97 400) in 28 s; smallGrid3D (1.1 million) did not finish in a minute.
pub const MAX_SDP_WORK: usize = 150_000;

/// The central path's duality gap `μm`, relative to the dual value, at which the dense path
/// stops (rounding usually stops it first, near μ = 10⁻¹¹ of M's scale).
const REFINED_GAP: f64 = 1e-9;

/// The dense path's budget of Newton steps.
const MAX_NEWTON_STEPS: usize = 300;

/// What the dual SDP gave: clarabel's solution where its chordal extension is affordable, the
/// dense barrier path where the matrix is small enough, or both (the path then starts at
/// clarabel's multipliers).
#[derive(Clone, Debug, Serialize)]
pub struct SdpBound {
    /// Side of the PSD matrix.
    pub side: usize,
    /// Clarabel's interior point; None beyond [`MAX_SDP_WORK`].
    pub clarabel: Option<ClarabelSolution>,
    /// The dense barrier path (`certify/sdp_refine.rs`), from clarabel's Λ or, without it,
    /// from Λ = 0 lowered into the cone; None beyond a side of [`MAX_REFINE_SIDE`].
    pub refined: Option<RefinedBound>,
}

impl SdpBound {
    /// The best proved lower bound on F*: the dense path's, else the one verified at
    /// clarabel's multipliers.
    pub fn lower_bound(&self) -> Option<f64> {
        self.refined
            .as_ref()
            .and_then(|r| r.lower)
            .or_else(|| self.clarabel.as_ref().and_then(|c| c.verified_lower_bound))
    }
}

/// Clarabel's interior point on the dual SDP.
#[derive(Clone, Debug, Serialize)]
pub struct ClarabelSolution {
    /// `max Σ tr Λᵢ` (clarabel's primal objective, negated): F*'s lower bound if exact.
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
    /// Seconds in clarabel.
    pub solve_s: f64,
}

/// Where the dense barrier path stopped.
#[derive(Clone, Debug, Serialize)]
pub struct RefinedBound {
    /// `Σ tr Λᵢ` at the path's last point, whose slack factored densely.
    pub dual_value: f64,
    /// That point's bound verified as clarabel's is (`Σ tr Λᵢ − η n d`, η within 1 % of the
    /// smallest shift from max(κ, τ)·10⁻¹² up at which `S′ + ηD` factors): a lower bound on
    /// F* with a margin above rounding, where the path's last point lies within it of the
    /// cone's boundary.
    pub lower: Option<f64>,
    /// That η.
    pub verified_eta: Option<f64>,
    /// The central path's duality gap `μm` at the last centre, less what the objective gained
    /// after it: `d* ≤ lower + gap` up to the centring's residual (a decrement below 0.1).
    pub gap: f64,
    /// Newton steps along the path.
    pub newton_steps: usize,
    /// Seconds on the path.
    pub seconds: f64,
}

/// Why the oracle gave no bound.
#[derive(Debug, Error)]
pub enum SdpError {
    /// The graph does not fit the certificate's form.
    #[error(transparent)]
    Layout(#[from] CertifyError),
    /// Beyond both [`MAX_SDP_WORK`] and [`MAX_REFINE_SIDE`].
    #[error(
        "the SDP oracle takes graphs whose chordal extension costs at most {limit} (nnz(L)²/side, for clarabel) or whose PSD matrix has a side of at most {max_side} (for the dense path); this one costs {work} ({poses} poses, a {side}×{side} PSD matrix, {fill} factor entries): use the certificate (tether certify), which scales"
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
        /// [`MAX_REFINE_SIDE`].
        max_side: usize,
    },
    /// Clarabel refused the problem data (its message).
    #[error("clarabel refused the problem: {0}")]
    Solver(String),
    /// Clarabel stopped without a solution (its status).
    #[error("clarabel stopped without a solution: {0}")]
    NotSolved(String),
    /// The dense path found no strictly feasible start (S′ did not factor with the diagonal
    /// multipliers lowered by up to 10 times M′'s largest diagonal entry).
    #[error("the dense barrier path could not start: no strictly feasible multipliers")]
    NoInterior,
}

/// Index of entry `(i, j)`, `i ≤ j`, in the column-major upper-triangle vectorisation.
fn svec_index(i: usize, j: usize) -> usize {
    j * (j + 1) / 2 + i
}

/// The SDP in the solvers' coordinates: `M′` without the first pose's translation, its
/// translation and landmark columns rescaled to the rotations' diagonal and the whole divided
/// by the largest weight; one multiplier per upper-triangle entry of each Λₖ.
struct ScaledDual {
    side: usize,
    /// Upper-triangle entries `(i, j, v)`, `i ≤ j`, of the scaled `M′`.
    upper: Vec<(usize, usize, f64)>,
    /// In `M′`'s indices.
    multipliers: Vec<Multiplier>,
}

impl ScaledDual {
    fn new(layout: &Layout) -> Self {
        let (n, d) = (layout.poses, layout.dimension);
        let w = d + 1;
        // M′: drop column d (the first pose's translation).
        let anchored = |k: usize| if k > d { k - 1 } else { k };
        // With t = s t′ the SDP over D M D (D = 1 on rotations) has the same optimum and
        // multipliers, and metres no longer dwarf radians in the interior point's conditioning.
        let mut diagonal = vec![0.0; layout.data.dim()];
        for (r, c, v) in layout.data.entries() {
            if r == c {
                diagonal[r] = v;
            }
        }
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
        let upper = layout
            .data
            .entries()
            .filter(|&(r, c, _)| r <= c && r != d && c != d)
            .map(|(r, c, v)| {
                let v = v * column_scale[r] * column_scale[c] / layout.scale;
                (anchored(r), anchored(c), v)
            })
            .collect();
        let multipliers = (0..n)
            .flat_map(|k| {
                (0..d).flat_map(move |j| {
                    (0..=j).map(move |i| Multiplier {
                        i: anchored(k * w + i),
                        j: anchored(k * w + j),
                    })
                })
            })
            .collect();
        Self {
            side: layout.data.dim() - 1,
            upper,
            multipliers,
        }
    }

    /// Clarabel's solution (its `x` the scaled multipliers).
    fn clarabel(&self) -> Result<clarabel::solver::DefaultSolution<f64>, SdpError> {
        // `min qᵀλ, Aλ + s = b, s ∈ 𝕊₊` with `s = svec(M′ − BlockDiag(Λ))`: column-major A
        // with one entry per multiplier.
        let sqrt2 = std::f64::consts::SQRT_2;
        let mut b = vec![0.0; self.side * (self.side + 1) / 2];
        for &(i, j, v) in &self.upper {
            b[svec_index(i, j)] = if i == j { v } else { sqrt2 * v };
        }
        let unknowns = self.multipliers.len();
        let q: Vec<f64> = self.multipliers.iter().map(|u| -u.cost()).collect();
        let row = self
            .multipliers
            .iter()
            .map(|u| svec_index(u.i, u.j))
            .collect();
        let value = self
            .multipliers
            .iter()
            .map(|u| if u.i == u.j { 1.0 } else { sqrt2 })
            .collect();
        let a = CscMatrix::new(b.len(), unknowns, (0..=unknowns).collect(), row, value);
        let p = CscMatrix::zeros((unknowns, unknowns));
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .chordal_decomposition_enable(true)
            .build()
            .map_err(|e| SdpError::Solver(e.to_string()))?;
        let cones = [SupportedConeT::PSDTriangleConeT(self.side)];
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| SdpError::Solver(e.to_string()))?;
        solver.solve();
        let solution = solver.solution;
        if !matches!(
            solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            return Err(SdpError::NotSolved(format!("{:?}", solution.status)));
        }
        Ok(solution)
    }

    /// The dense scaled `M′`.
    fn dense(&self) -> faer::Mat<f64> {
        let mut dense = faer::Mat::<f64>::zeros(self.side, self.side);
        for &(i, j, v) in &self.upper {
            dense[(i, j)] = v;
            dense[(j, i)] = v;
        }
        dense
    }
}

/// Verifies (unscaled) multipliers `lambda` of `multipliers` (in `M′`'s indices) with faer: the
/// smallest η at which `S′ + ηD` factors makes `Σ tr Λᵢ − η n d` a lower bound on F* whatever
/// the solver's tolerances were. Returns the bound and η.
fn verify(
    layout: &Layout,
    multipliers: &[Multiplier],
    lambda: impl Iterator<Item = f64>,
) -> Option<(f64, f64)> {
    let (n, d) = (layout.poses, layout.dimension);
    // Back from M′ to M: index d, the first pose's translation, was dropped.
    let full = |k: usize| if k >= d { k + 1 } else { k };
    let mut entries: Vec<(usize, usize, f64)> = layout.data.entries().collect();
    let mut trace = 0.0;
    for (u, l) in multipliers.iter().zip(lambda) {
        let (i, j) = (full(u.i), full(u.j));
        entries.push((i, j, -l));
        if i == j {
            trace += l;
        } else {
            entries.push((j, i, -l));
        }
    }
    let slack = SymmetricSparse::from_triplets(layout.data.dim(), entries);
    let mut reduced = layout.reduced(&slack);
    let mut passes = |eta| layout.factors_shifted(&mut reduced, eta);
    // The first decade that passes, then a geometric bisection down to 1 % of η between it
    // and the decade below (each step one factorisation).
    let eta = (-12..=3)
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
        })?;
    Some((trace - eta * (n * d) as f64, eta))
}

/// Solves the dual SDP of SE-Sync's relaxation for the `relative` measurements and landmark
/// `sightings` (whose keys must have values in `values`, for the layout only): clarabel where
/// the chordal extension of `M′` is within [`MAX_SDP_WORK`], then the dense barrier path from
/// its multipliers where the side is within [`MAX_REFINE_SIDE`] (from Λ = 0 lowered into the
/// cone when clarabel was not run).
pub fn sdp_dual_bound(
    relative: &[RelativePose],
    sightings: &[PointSighting],
    values: &Values,
) -> Result<SdpBound, SdpError> {
    let layout = Layout::new(relative, sightings, values)?;
    let side = layout.data.dim() - 1;
    let fill = chordal_fill(&layout.data, layout.dimension)?;
    let work = fill * fill / side.max(1);
    if work > MAX_SDP_WORK && side > MAX_REFINE_SIDE {
        return Err(SdpError::TooLarge {
            side,
            fill,
            work,
            poses: layout.poses,
            limit: MAX_SDP_WORK,
            max_side: MAX_REFINE_SIDE,
        });
    }
    let dual = ScaledDual::new(&layout);
    let (start, clarabel) = if work <= MAX_SDP_WORK {
        let solution = dual.clarabel()?;
        let verified = verify(
            &layout,
            &dual.multipliers,
            solution.x.iter().map(|v| v * layout.scale),
        );
        let clarabel = ClarabelSolution {
            dual_value: -solution.obj_val * layout.scale,
            verified_lower_bound: verified.map(|v| v.0),
            verified_eta: verified.map(|v| v.1),
            dual_gap_check: -solution.obj_val_dual * layout.scale,
            status: format!("{:?}", solution.status),
            iterations: solution.iterations,
            solve_s: solution.solve_time,
        };
        (solution.x, Some(clarabel))
    } else {
        (vec![0.0; dual.multipliers.len()], None)
    };
    let refined = if side <= MAX_REFINE_SIDE {
        let started = std::time::Instant::now();
        let r = refine(
            &dual.dense(),
            &dual.multipliers,
            &start,
            REFINED_GAP,
            MAX_NEWTON_STEPS,
        )
        .ok_or(SdpError::NoInterior)?;
        let verified = verify(
            &layout,
            &dual.multipliers,
            r.lambda.iter().map(|v| v * layout.scale),
        );
        Some(RefinedBound {
            dual_value: r.lower * layout.scale,
            lower: verified.map(|v| v.0),
            verified_eta: verified.map(|v| v.1),
            gap: r.gap * layout.scale,
            newton_steps: r.newton_steps,
            seconds: started.elapsed().as_secs_f64(),
        })
    } else {
        None
    };
    Ok(SdpBound {
        side,
        clarabel,
        refined,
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
