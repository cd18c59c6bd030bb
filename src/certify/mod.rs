//! SE-Sync's dual certificate of global optimality for pose graphs (Rosen et al., 2019).
//!
//! The chordal objective of a pose graph is a quadratic form `F(X) = tr(X M Xᵀ)` in the
//! stacked poses `X = [T₁ … Tₙ]`, `Tᵢ = [Rᵢ tᵢ]` ([`data_matrix`]). Its Lagrangian relaxation
//! over `Rᵢᵀ Rᵢ = I` has one symmetric multiplier `Λᵢ` per rotation; at a critical point the
//! first-order conditions give `Λᵢ = Sym(Rᵢᵀ (X M)_{Rᵢ})`, and with
//! `S = M − BlockDiag(Λ₁, 0, Λ₂, 0, …)` (zero on the translation columns):
//!
//! - if `S ⪰ 0`, the relaxation is tight and `X` is a **global** minimiser of `F`, and
//!   `F(X) − Σ tr Λᵢ ≥ F(X) − F*` bounds its suboptimality (zero up to the stationarity
//!   residual `‖X S‖`);
//! - if `λ_min(S) < 0`, its eigenvector is a direction of descent out of the saddle (SE-Sync's
//!   Riemannian staircase, [`staircase`], lifts to rank d + 1 along it).
//!
//! The test is SE-Sync's fast verification, about the cost of one factorisation: a sparse
//! Cholesky of `S′ + η D`, where `S′` is `S` without the first pose's translation row and column
//! (S's exact null vector, the common translation, lives there: `S ⪰ 0 ⇔ S′ ⪰ 0`) and `D`
//! is the identity on rotation coordinates only. It succeeds exactly when
//! `vᵀ S v > −η ‖v_R‖²` for all v, and then, for every feasible `X′` (`‖R′ᵢ‖² = d`),
//! `F(X′) = tr(X′ S X′ᵀ) + Σ tr Λᵢ ≥ Σ tr Λᵢ − η n d`: a lower bound on F* that does not
//! depend on the translations' scale. After the verdict at the requested η the test is
//! repeated at smaller η, down to η/10⁹, so that the bound is as tight as the factorisation allows.
//! When the minimum eigenpair is asked for or the test fails, `λ_min` is that of `S` with the
//! translations eliminated (SE-Sync's certificate matrix of the translation-marginalised
//! problem; same sign as `λ_min(S)`, and exactly what the test compares with `−η`), found by
//! Lanczos on the inverse of the shifted factorisation (`reduced_eigen`), orthogonally to the
//! null vectors `Xᵀ`'s columns; plain Lanczos on `S` ([`smallest_eigenpair`]) is the fallback
//! when no shift factors.

mod data_matrix;
mod lanczos;
mod reduced_eigen;
mod riemannian;
#[cfg(feature = "sdp")]
mod sdp;
#[cfg(feature = "sdp")]
mod sdp_refine;
mod staircase;

use std::time::Instant;

use faer::Side;
use faer::sparse::SparseColMat;
use faer::sparse::Triplet;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use nalgebra::{DMatrix, Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use serde::Serialize;
use thiserror::Error;

pub use data_matrix::{Measurement, PointMeasurement, SymmetricSparse, data_matrix};
pub use lanczos::{Eigenpair, smallest_eigenpair};
pub use riemannian::{TrustRegionOptions, TrustRegionSummary};
#[cfg(feature = "sdp")]
pub use sdp::{ClarabelSolution, MAX_SDP_WORK, RefinedBound, SdpBound, SdpError, sdp_dual_bound};
#[cfg(feature = "sdp")]
pub use sdp_refine::MAX_REFINE_SIDE;
pub use staircase::{Staircase, StaircaseLevel, StaircaseOptions, staircase};

use crate::geometry::{SE2, SE3};
use crate::graph::{Key, Values, Variable};
use crate::init::{PointSighting, RelativePose};

/// Settings of the certificate.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct CertifyOptions {
    /// Certified when `λ_min(S) > −η · max(κ, τ)`: SE-Sync's Cholesky test of `S + ηI`, with
    /// η relative to the largest weight so that rescaling the information does not change the
    /// verdict.
    pub eta: f64,
    /// Compute `λ_min(S)` by Lanczos even when the Cholesky test passes.
    pub lambda_min: bool,
    /// Lanczos steps at most.
    pub lanczos_iterations: usize,
    /// Lanczos on `S` itself (the fallback when no shift factors) stops when the Ritz
    /// residual is below this times the spectral bound.
    pub lanczos_tolerance: f64,
    /// … or, for a negative eigenvalue λ, when it is below this times |λ|; shift-and-invert
    /// Lanczos stops when its error bound on λ is below this times `max(|λ|, μ)`.
    pub lanczos_relative_tolerance: f64,
}

impl Default for CertifyOptions {
    fn default() -> Self {
        Self {
            eta: 1e-5,
            lambda_min: false,
            lanczos_iterations: 1000,
            lanczos_tolerance: 1e-10,
            lanczos_relative_tolerance: 1e-4,
        }
    }
}

/// The verdict and the numbers behind it.
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    /// `λ_min(S) > −η_abs`: the estimate is a global minimiser of SE-Sync's F.
    pub certified: bool,
    /// Poses in the graph.
    pub poses: usize,
    /// Their dimension d (2 or 3).
    pub dimension: usize,
    /// The rank r of the stacked estimate tested (r = d for an estimate of poses; r > d for
    /// a point of the staircase's relaxation).
    pub rank: usize,
    /// The absolute tolerance used: `eta × max(κ, τ)`.
    pub eta_abs: f64,
    /// `F(X)` at the estimate.
    pub sesync_f: f64,
    /// `Σ tr Λᵢ`, the dual value: a lower bound on F* when `S ⪰ 0` exactly.
    pub dual_value: f64,
    /// `F(X) − Σ tr Λᵢ`, signed: at an exact critical point it is zero; a negative value is
    /// the size of the stationarity error.
    pub duality_gap: f64,
    /// The smallest η (of η/10⁹, …, η/10, η) at which `S′ + η D` factored, when certified.
    pub certified_eta: Option<f64>,
    /// `Σ tr Λᵢ − η n d` with that η, when certified: a lower bound on F*.
    pub lower_bound: Option<f64>,
    /// `max(0, F(X) − lower_bound)` when certified.
    pub suboptimality_bound: Option<f64>,
    /// `‖X S‖_F / ‖X M‖_F`: how far the estimate is from a critical point of F.
    pub stationarity: f64,
    /// The smallest eigenvalue of `S` with the translations eliminated (the Schur complement
    /// onto the rotation coordinates), off its known null space, when computed: negative
    /// exactly when `S` is indefinite, and below `−η` exactly when the test fails.
    pub lambda_min: Option<f64>,
    /// `‖S v − λ D v‖ / ‖v_R‖` of that eigenpair (`D` the identity on rotation coordinates,
    /// `v_R` the vector's rotation part).
    pub lambda_min_residual: Option<f64>,
    /// Whether Lanczos converged (residual below the tolerance); when not, `lambda_min` is
    /// an upper bound (a Ritz value).
    pub lambda_min_converged: bool,
    /// Lanczos steps taken (0 when not run).
    pub lanczos_iterations: usize,
    /// Seconds for the test (data matrix, multipliers, factorisation) and for Lanczos.
    pub verification_s: f64,
    /// Seconds for Lanczos.
    pub eigen_s: f64,
    /// The eigenvector of `λ_min`, its translations the optimal ones for its rotations (a
    /// descent direction when `λ_min` is negative), unit norm, in the layout of
    /// [`data_matrix`]; `None` unless computed.
    #[serde(skip)]
    pub direction: Option<Vec<f64>>,
}

/// Why a graph cannot be certified.
#[derive(Debug, Error, PartialEq)]
pub enum CertifyError {
    /// No relative-pose measurement.
    #[error("the graph has no relative-pose measurements: the certificate needs a pose graph")]
    NoMeasurements,
    /// A variable the measurements treat as a pose is not one.
    #[error(
        "variable {0} is not a pose: the certificate covers pose graphs (SE-Sync's F) with landmarks seen as relative positions"
    )]
    NotAPose(u64),
    /// A landmark's value is not a point of the poses' dimension.
    #[error("variable {0} is seen as a landmark but its value is not a point of dimension {1}")]
    NotAPoint(u64, usize),
    /// A variable has no value.
    #[error("variable {0} has no value")]
    Missing(u64),
    /// 2D and 3D mixed.
    #[error("the graph mixes 2D and 3D poses, or 2D and 3D landmark sightings")]
    MixedDimensions,
    /// `M + μI` did not factor: non-finite data.
    #[error(
        "the data matrix M + μI could not be factored: a measurement has a non-finite rotation, translation or weight"
    )]
    NonFiniteData,
}

/// `(R, t)` of a pose variable as a dense `d × d` matrix and a vector.
fn rotation_translation(v: &Variable) -> Option<(DMatrix<f64>, Vec<f64>)> {
    match v {
        Variable::Pose2(p) => {
            let r = p.rotation();
            Some((DMatrix::from_fn(2, 2, |a, b| r[(a, b)]), vec![p.t.x, p.t.y]))
        }
        Variable::Pose3(p) => {
            let r = p.rotation_matrix();
            Some((
                DMatrix::from_fn(3, 3, |a, b| r[(a, b)]),
                p.translation.iter().copied().collect(),
            ))
        }
        _ => None,
    }
}

/// A pose graph in the certificate's layout (poses in key order, then landmarks in key
/// order): the number of poses, the dimension, the data matrix and the stacked estimate
/// `X` (d × (n(d+1) + landmarks)).
struct Layout {
    /// The pose keys in column order.
    keys: Vec<Key>,
    /// The landmark keys in column order (after the poses').
    point_keys: Vec<Key>,
    poses: usize,
    dimension: usize,
    data: SymmetricSparse,
    x: DMatrix<f64>,
    /// The largest weight, `max(κ, τ)`, that scales η.
    scale: f64,
}

impl Layout {
    /// The layout of the `relative` measurements and the landmark `sightings` at `values`.
    fn new(
        relative: &[RelativePose],
        sightings: &[PointSighting],
        values: &Values,
    ) -> Result<Self, CertifyError> {
        if relative.is_empty() {
            return Err(CertifyError::NoMeasurements);
        }
        let sorted = |mut keys: Vec<Key>| {
            keys.sort_unstable();
            keys.dedup();
            keys
        };
        let keys = sorted(
            relative
                .iter()
                .flat_map(|r| [r.from, r.to])
                .chain(sightings.iter().map(|s| s.pose))
                .collect(),
        );
        let point_keys = sorted(sightings.iter().map(|s| s.point).collect());
        let index = |k: Key| keys.binary_search(&k).expect("collected above");
        let mut poses = Vec::with_capacity(keys.len());
        for &k in &keys {
            let v = values.get(k).ok_or(CertifyError::Missing(k.0))?;
            poses.push(rotation_translation(v).ok_or(CertifyError::NotAPose(k.0))?);
        }
        let d = poses[0].0.nrows();
        if poses.iter().any(|(r, _)| r.nrows() != d) {
            return Err(CertifyError::MixedDimensions);
        }
        let coordinates = |v: &Variable| match (v, d) {
            (Variable::Point2(p), 2) => Some(vec![p.x, p.y]),
            (Variable::Point3(p), 3) => Some(vec![p.x, p.y, p.z]),
            _ => None,
        };
        let mut points = Vec::with_capacity(point_keys.len());
        for &k in &point_keys {
            let v = values.get(k).ok_or(CertifyError::Missing(k.0))?;
            points.push(coordinates(v).ok_or(CertifyError::NotAPoint(k.0, d))?);
        }
        let measurements: Vec<Measurement> = relative
            .iter()
            .map(|r| {
                let (rotation, translation) =
                    rotation_translation(&r.measurement).ok_or(CertifyError::MixedDimensions)?;
                if rotation.nrows() != d {
                    return Err(CertifyError::MixedDimensions);
                }
                Ok(Measurement {
                    i: index(r.from),
                    j: index(r.to),
                    rotation,
                    translation,
                    kappa: r.kappa,
                    tau: r.tau,
                })
            })
            .collect::<Result<_, _>>()?;
        let point_measurements: Vec<PointMeasurement> = sightings
            .iter()
            .map(|s| {
                Ok(PointMeasurement {
                    pose: index(s.pose),
                    point: point_keys.binary_search(&s.point).expect("collected above"),
                    position: coordinates(&s.position).ok_or(CertifyError::MixedDimensions)?,
                    tau: s.weight,
                })
            })
            .collect::<Result<_, _>>()?;
        let n = keys.len();
        let w = d + 1;
        let mut x = DMatrix::zeros(d, n * w + points.len());
        for (k, (r, t)) in poses.iter().enumerate() {
            x.view_mut((0, k * w), (d, d)).copy_from(r);
            for a in 0..d {
                x[(a, k * w + d)] = t[a];
            }
        }
        for (j, p) in points.iter().enumerate() {
            for (a, &coordinate) in p.iter().enumerate() {
                x[(a, n * w + j)] = coordinate;
            }
        }
        let scale = measurements
            .iter()
            .map(|m| m.kappa.max(m.tau))
            .chain(point_measurements.iter().map(|p| p.tau))
            .fold(0.0, f64::max);
        Ok(Layout {
            data: data_matrix(n, d, &measurements, points.len(), &point_measurements),
            keys,
            point_keys,
            poses: n,
            dimension: d,
            x,
            scale,
        })
    }
}

impl Layout {
    /// `template` with every pose replaced by its block of the rank-d stacked `x`.
    fn values(&self, x: &DMatrix<f64>, template: &Values) -> Values {
        let (d, w) = (self.dimension, self.dimension + 1);
        let mut values = template.clone();
        for (k, &key) in self.keys.iter().enumerate() {
            let r = x.view((0, k * w), (d, d));
            let t = x.view((0, k * w + d), (d, 1));
            let pose = if d == 2 {
                Variable::Pose2(SE2::new(t[0], t[1], r[(1, 0)].atan2(r[(0, 0)])))
            } else {
                let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_fn(|a, b| r[(a, b)]));
                Variable::Pose3(SE3::new(
                    UnitQuaternion::from_rotation_matrix(&rotation),
                    Vector3::new(t[0], t[1], t[2]),
                ))
            };
            values.insert(key, pose);
        }
        let first_point = self.poses * w;
        for (j, &key) in self.point_keys.iter().enumerate() {
            let c = x.column(first_point + j);
            let point = if d == 2 {
                Variable::Point2(Vector2::new(c[0], c[1]))
            } else {
                Variable::Point3(Vector3::new(c[0], c[1], c[2]))
            };
            values.insert(key, point);
        }
        values
    }

    /// `S′`, `S` without the first pose's translation row and column: its pattern and
    /// symbolic analysis, done once for every shift tested (`None` if faer refuses it).
    fn reduced(&self, s: &SymmetricSparse) -> Option<ShiftedCholesky> {
        ShiftedCholesky::new(s, Some(self.dimension))
    }

    /// Whether `S′ + η D` factors (η on the rotation coordinates), `S′` from
    /// [`Layout::reduced`].
    fn factors_shifted(&self, reduced: &mut Option<ShiftedCholesky>, eta: f64) -> bool {
        let rotation = self.rotation_coordinates();
        reduced
            .as_mut()
            .is_some_and(|f| f.factor(|c| if rotation(c) { eta } else { 0.0 }).is_some())
    }

    /// Whether coordinate `c` of the data matrix is a rotation's (`D`'s support).
    fn rotation_coordinates(&self) -> impl Fn(usize) -> bool + use<> {
        let (n, d, w) = (self.poses, self.dimension, self.dimension + 1);
        move |c| c < n * w && c % w < d
    }

    /// The absolute tolerance `η · max(κ, τ)`.
    fn eta_abs(&self, options: &CertifyOptions) -> f64 {
        options.eta * self.scale
    }
}

/// Certifies `values` as a global minimiser of SE-Sync's F over the `relative` measurements
/// and the landmark `sightings` (empty for a pose graph).
pub fn certify(
    relative: &[RelativePose],
    sightings: &[PointSighting],
    values: &Values,
    options: &CertifyOptions,
) -> Result<Certificate, CertifyError> {
    let start = Instant::now();
    let layout = Layout::new(relative, sightings, values)?;
    let mut certificate = certify_stacked(&layout, &layout.x, options);
    // The layout's construction counts as verification time.
    certificate.verification_s = start.elapsed().as_secs_f64() - certificate.eigen_s;
    Ok(certificate)
}

/// The certificate of the stacked estimate `x` (any number r ≥ d of rows: SE-Sync's rank-r
/// relaxation) over `layout`'s data matrix.
fn certify_stacked(layout: &Layout, x: &DMatrix<f64>, options: &CertifyOptions) -> Certificate {
    let start = Instant::now();
    let (m, d) = (&layout.data, layout.dimension);
    let n = layout.poses;
    let w = d + 1;
    let xm = m.left_mul(x);
    let sesync_f = x.component_mul(&xm).sum();
    // Λᵢ = Sym(Rᵢᵀ (XM)_{Rᵢ}) and S = M − BlockDiag(Λ).
    let mut entries: Vec<(usize, usize, f64)> = m.entries().collect();
    let mut dual_value = 0.0;
    for k in 0..n {
        let r = x.view((0, k * w), (x.nrows(), d));
        let g = r.transpose() * xm.view((0, k * w), (x.nrows(), d));
        let lambda = (&g + g.transpose()) * 0.5;
        dual_value += lambda.trace();
        for a in 0..d {
            for b in 0..d {
                entries.push((k * w + a, k * w + b, -lambda[(a, b)]));
            }
        }
    }
    let s = SymmetricSparse::from_triplets(m.dim(), entries);
    let xs = s.left_mul(x);
    let stationarity = xs.norm() / xm.norm().max(f64::MIN_POSITIVE);
    let eta_abs = layout.eta_abs(options);
    let mut reduced = layout.reduced(&s);
    let mut passes = |eta| layout.factors_shifted(&mut reduced, eta);
    let certified = passes(eta_abs);
    // The tightest η/10ᵏ, k ≤ 9, that still factors: η/10⁹ first (it usually does), else
    // a bisection on k (passing is monotone in η).
    let certified_eta = certified.then(|| {
        let tightest = 9;
        if passes(eta_abs / 10f64.powi(tightest)) {
            return eta_abs / 10f64.powi(tightest);
        }
        let (mut pass, mut fail) = (0, tightest);
        while fail - pass > 1 {
            let mid = (pass + fail) / 2;
            if passes(eta_abs / 10f64.powi(mid)) {
                pass = mid;
            } else {
                fail = mid;
            }
        }
        eta_abs / 10f64.powi(pass)
    });
    let lower_bound = certified_eta.map(|eta| dual_value - eta * (n * d) as f64);
    let verification_s = start.elapsed().as_secs_f64();
    let mut certificate = Certificate {
        certified,
        poses: n,
        dimension: d,
        rank: x.nrows(),
        eta_abs,
        sesync_f,
        dual_value,
        duality_gap: sesync_f - dual_value,
        certified_eta,
        lower_bound,
        suboptimality_bound: lower_bound.map(|b| (sesync_f - b).max(0.0)),
        stationarity,
        lambda_min: None,
        lambda_min_residual: None,
        lambda_min_converged: false,
        lanczos_iterations: 0,
        verification_s,
        eigen_s: 0.0,
        direction: None,
    };
    if options.lambda_min || !certified {
        let t0 = Instant::now();
        let null = null_space(x, n, d);
        // Shift-and-invert on S′'s factorisation (the translations eliminated, as SE-Sync's
        // certificate matrix); Lanczos on S itself only when no shift factors.
        let pair = reduced.as_mut().and_then(|shifted| {
            reduced_eigen::smallest_reduced_eigenpair(
                &s,
                shifted,
                &layout.rotation_coordinates(),
                &null,
                eta_abs,
                options.lanczos_iterations,
                options.lanczos_relative_tolerance,
            )
        });
        let pair = pair.unwrap_or_else(|| {
            smallest_eigenpair(
                &s,
                &null,
                options.lanczos_iterations,
                options.lanczos_tolerance,
                options.lanczos_relative_tolerance,
            )
        });
        certificate.lambda_min = Some(pair.value);
        certificate.lambda_min_residual = Some(pair.residual);
        certificate.lambda_min_converged = pair.converged;
        certificate.lanczos_iterations = pair.iterations;
        certificate.direction = Some(pair.vector);
        certificate.eigen_s = t0.elapsed().as_secs_f64();
    }
    certificate
}

/// faer's sparse Cholesky (AMD ordering) of `S + diag(shift)` with row and column `drop`
/// removed, for many shifts of one matrix: the pattern and the symbolic analysis are built
/// once, each [`ShiftedCholesky::factor`] only rewrites the diagonal and refactors.
pub(crate) struct ShiftedCholesky {
    matrix: SparseColMat<usize, f64>,
    /// The values of `S` (lower triangle, `drop` removed, explicit diagonal).
    base: Vec<f64>,
    /// For every kept column, its original index and the value slot of its diagonal.
    diagonal: Vec<(usize, usize)>,
    symbolic: SymbolicLlt<usize>,
    drop: Option<usize>,
}

impl ShiftedCholesky {
    /// The pattern and symbolic analysis of `S` without `drop`; `None` if faer refuses it.
    pub(crate) fn new(s: &SymmetricSparse, drop: Option<usize>) -> Option<Self> {
        let index = |k: usize| match drop {
            Some(dropped) if k > dropped => k - 1,
            _ => k,
        };
        let kept = |k: usize| Some(k) != drop;
        let mut lower: Vec<Triplet<usize, usize, f64>> = s
            .entries()
            .filter(|&(r, c, _)| r >= c && kept(r) && kept(c))
            .map(|(r, c, v)| Triplet::new(index(r), index(c), v))
            .collect();
        // Explicit zeros so that every diagonal entry has a slot to shift.
        lower.extend(
            (0..s.dim())
                .filter(|&k| kept(k))
                .map(|k| Triplet::new(index(k), index(k), 0.0)),
        );
        let dim = s.dim() - usize::from(drop.is_some());
        let matrix = SparseColMat::<usize, f64>::try_new_from_triplets(dim, dim, &lower).ok()?;
        let (col_ptr, row_idx) = (matrix.symbolic().col_ptr(), matrix.symbolic().row_idx());
        let diagonal = (0..s.dim())
            .filter(|&k| kept(k))
            .map(|k| {
                let c = index(k);
                let slot = (col_ptr[c]..col_ptr[c + 1])
                    .find(|&p| row_idx[p] == c)
                    .expect("an explicit diagonal entry");
                (k, slot)
            })
            .collect();
        let symbolic = SymbolicLlt::try_new(matrix.symbolic(), Side::Lower).ok()?;
        Some(Self {
            base: matrix.val().to_vec(),
            matrix,
            diagonal,
            symbolic,
            drop,
        })
    }

    /// The row and column of `S` left out.
    pub(crate) fn dropped(&self) -> Option<usize> {
        self.drop
    }

    /// The factorisation of `S + diag(shift(k))` (k the original index), or `None` when that
    /// matrix is not positive definite.
    pub(crate) fn factor(&mut self, shift: impl Fn(usize) -> f64) -> Option<Llt<usize, f64>> {
        let values = self.matrix.val_mut();
        values.copy_from_slice(&self.base);
        for &(k, slot) in &self.diagonal {
            values[slot] += shift(k);
        }
        Llt::try_new_with_symbolic(self.symbolic.clone(), self.matrix.as_ref(), Side::Lower).ok()
    }
}

/// An orthonormal basis of `S`'s known null space: the rows of `X` and the common
/// translation (ones on every translation and landmark column), by Gram-Schmidt.
fn null_space(x: &DMatrix<f64>, n: usize, d: usize) -> Vec<Vec<f64>> {
    let w = d + 1;
    let mut vectors: Vec<Vec<f64>> = (0..x.nrows())
        .map(|a| x.row(a).iter().copied().collect())
        .collect();
    let ones: Vec<f64> = (0..x.ncols())
        .map(|c| if c >= n * w || c % w == d { 1.0 } else { 0.0 })
        .collect();
    vectors.push(ones);
    lanczos::orthonormal(vectors)
}
