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
//!   Riemannian staircase lifts to rank d + 1 along it).
//!
//! The test is SE-Sync's fast verification: a sparse Cholesky of `S + ηI` succeeds exactly
//! when `λ_min(S) > −η` (about the cost of one factorisation). `S` always has the null vectors
//! `Xᵀ`'s columns and the translation direction; Lanczos ([`smallest_eigenpair`]) works orthogonally to
//! them when the minimum eigenpair is asked for or the test fails.

mod data_matrix;
mod lanczos;

use std::time::Instant;

use faer::Side;
use faer::sparse::SparseColMat;
use faer::sparse::Triplet;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use nalgebra::DMatrix;
use serde::Serialize;
use thiserror::Error;

pub use data_matrix::{Measurement, SymmetricSparse, data_matrix};
pub use lanczos::{Eigenpair, smallest_eigenpair};

use crate::graph::{Key, Values, Variable};
use crate::init::RelativePose;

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
    /// Lanczos stops when the Ritz residual is below this times the spectral bound.
    pub lanczos_tolerance: f64,
}

impl Default for CertifyOptions {
    fn default() -> Self {
        Self {
            eta: 1e-5,
            lambda_min: false,
            lanczos_iterations: 1000,
            lanczos_tolerance: 1e-10,
        }
    }
}

/// The verdict and the numbers behind it.
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    /// `λ_min(S) > −η_abs`: the estimate is a global minimiser of SE-Sync's F.
    pub certified: bool,
    pub poses: usize,
    pub dimension: usize,
    /// The absolute tolerance used: `eta × max(κ, τ)`.
    pub eta_abs: f64,
    /// `F(X)` at the estimate.
    pub sesync_f: f64,
    /// `Σ tr Λᵢ`: a lower bound on the optimum of F when certified.
    pub dual_value: f64,
    /// `F(X) − Σ tr Λᵢ`, signed: at an exact critical point it is zero; a negative value is
    /// the size of the stationarity error.
    pub duality_gap: f64,
    /// `max(0, F(X) − Σ tr Λᵢ)` when certified: with `S ⪰ 0`, `Σ tr Λᵢ ≤ F*`.
    pub suboptimality_bound: Option<f64>,
    /// `‖X S‖_F / ‖X M‖_F`: how far the estimate is from a critical point of F.
    pub stationarity: f64,
    /// The smallest eigenvalue of `S` off its known null space (when computed).
    pub lambda_min: Option<f64>,
    /// `‖S v − λ v‖` of that eigenpair.
    pub lambda_min_residual: Option<f64>,
    /// Whether Lanczos converged (residual below the tolerance); when not, `lambda_min` is
    /// an upper bound (a Ritz value).
    pub lambda_min_converged: bool,
    pub lanczos_iterations: usize,
    /// Seconds for the test (data matrix, multipliers, factorisation) and for Lanczos.
    pub verification_s: f64,
    pub eigen_s: f64,
    /// The eigenvector of `λ_min` (a descent direction when negative), in the layout of
    /// [`data_matrix`]; `None` unless computed.
    #[serde(skip)]
    pub direction: Option<Vec<f64>>,
}

/// Why a graph cannot be certified.
#[derive(Debug, Error, PartialEq)]
pub enum CertifyError {
    #[error("the graph has no relative-pose measurements: the certificate needs a pose graph")]
    NoMeasurements,
    #[error(
        "variable {0} is not a pose: the certificate covers pose graphs (SE-Sync's F); landmarks are not supported yet"
    )]
    NotAPose(u64),
    #[error("variable {0} has no value")]
    Missing(u64),
    #[error("the graph mixes 2D and 3D poses")]
    MixedDimensions,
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

/// A pose graph in the certificate's layout (poses in key order): the number of poses, the
/// dimension, the data matrix and the stacked estimate `X` (d × n(d+1)).
struct Layout {
    poses: usize,
    dimension: usize,
    data: SymmetricSparse,
    x: DMatrix<f64>,
    /// The largest weight, `max(κ, τ)`, that scales η.
    scale: f64,
}

impl Layout {
    /// The layout of the `relative` measurements at `values`.
    fn new(relative: &[RelativePose], values: &Values) -> Result<Self, CertifyError> {
        if relative.is_empty() {
            return Err(CertifyError::NoMeasurements);
        }
        let mut keys: Vec<Key> = relative.iter().flat_map(|r| [r.from, r.to]).collect();
        keys.sort_unstable();
        keys.dedup();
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
        let n = keys.len();
        let w = d + 1;
        let mut x = DMatrix::zeros(d, n * w);
        for (k, (r, t)) in poses.iter().enumerate() {
            x.view_mut((0, k * w), (d, d)).copy_from(r);
            for a in 0..d {
                x[(a, k * w + d)] = t[a];
            }
        }
        let scale = measurements
            .iter()
            .map(|m| m.kappa.max(m.tau))
            .fold(0.0, f64::max);
        Ok(Layout {
            data: data_matrix(n, d, &measurements),
            poses: n,
            dimension: d,
            x,
            scale,
        })
    }
}

/// Certifies `values` as a global minimiser of SE-Sync's F over the `relative` measurements.
pub fn certify(
    relative: &[RelativePose],
    values: &Values,
    options: &CertifyOptions,
) -> Result<Certificate, CertifyError> {
    let start = Instant::now();
    let layout = Layout::new(relative, values)?;
    let (m, x, d) = (&layout.data, &layout.x, layout.dimension);
    let n = layout.poses;
    let w = d + 1;
    let xm = m.left_mul(x);
    let sesync_f = x.component_mul(&xm).sum();
    // Λᵢ = Sym(Rᵢᵀ (XM)_{Rᵢ}) and S = M − BlockDiag(Λ).
    let mut entries: Vec<(usize, usize, f64)> = m.entries().collect();
    let mut dual_value = 0.0;
    for k in 0..n {
        let r = x.view((0, k * w), (d, d));
        let g = r.transpose() * xm.view((0, k * w), (d, d));
        let lambda = (&g + g.transpose()) * 0.5;
        dual_value += lambda.trace();
        for a in 0..d {
            for b in 0..d {
                entries.push((k * w + a, k * w + b, -lambda[(a, b)]));
            }
        }
    }
    let s = SymmetricSparse::from_triplets(n * w, entries);
    let xs = s.left_mul(x);
    let stationarity = xs.norm() / xm.norm().max(f64::MIN_POSITIVE);
    let eta_abs = options.eta * layout.scale;
    let certified = positive_definite_shifted(&s, eta_abs);
    let verification_s = start.elapsed().as_secs_f64();
    let mut certificate = Certificate {
        certified,
        poses: n,
        dimension: d,
        eta_abs,
        sesync_f,
        dual_value,
        duality_gap: sesync_f - dual_value,
        suboptimality_bound: certified.then_some((sesync_f - dual_value).max(0.0)),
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
        let pair = smallest_eigenpair(
            &s,
            &null_space(x, n, d),
            options.lanczos_iterations,
            options.lanczos_tolerance,
        );
        certificate.lambda_min = Some(pair.value);
        certificate.lambda_min_residual = Some(pair.residual);
        certificate.lambda_min_converged = pair.converged;
        certificate.lanczos_iterations = pair.iterations;
        certificate.direction = Some(pair.vector);
        certificate.eigen_s = t0.elapsed().as_secs_f64();
    }
    Ok(certificate)
}

/// Whether `S + η I` has a Cholesky factorisation (faer, AMD ordering).
fn positive_definite_shifted(s: &SymmetricSparse, eta: f64) -> bool {
    let mut lower: Vec<Triplet<usize, usize, f64>> = s
        .entries()
        .filter(|(r, c, _)| r >= c)
        .map(|(r, c, v)| Triplet::new(r, c, v))
        .collect();
    lower.extend((0..s.dim()).map(|k| Triplet::new(k, k, eta)));
    let Ok(a) = SparseColMat::<usize, f64>::try_new_from_triplets(s.dim(), s.dim(), &lower) else {
        return false;
    };
    let Ok(symbolic) = SymbolicLlt::try_new(a.symbolic(), Side::Lower) else {
        return false;
    };
    Llt::try_new_with_symbolic(symbolic, a.as_ref(), Side::Lower).is_ok()
}

/// An orthonormal basis of `S`'s known null space: the rows of `X` and the common
/// translation `Σₖ eₖ` (orthonormalised by Gram-Schmidt).
fn null_space(x: &DMatrix<f64>, n: usize, d: usize) -> Vec<Vec<f64>> {
    let w = d + 1;
    let mut vectors: Vec<Vec<f64>> = (0..d).map(|a| x.row(a).iter().copied().collect()).collect();
    let mut ones = vec![0.0; n * w];
    for k in 0..n {
        ones[k * w + d] = 1.0;
    }
    vectors.push(ones);
    let mut basis: Vec<Vec<f64>> = Vec::new();
    for mut v in vectors {
        for q in &basis {
            let c: f64 = v.iter().zip(q).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(q).for_each(|(a, b)| *a -= c * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-12 {
            v.iter_mut().for_each(|a| *a /= norm);
            basis.push(v);
        }
    }
    basis
}
