//! SE-Sync's Riemannian staircase (Rosen et al. 2019, Algorithm 1): from a rank-d estimate
//! that the certificate refutes, climb to rank r + 1 along the eigenvector of `λ_min(S) < 0`,
//! re-optimise there ([`super::riemannian`]), and repeat until the rank-r point is certified
//! a global minimiser of the relaxation; then round it to rank d, polish, and certify again.
//!
//! - **Escape.** At a critical point `X` of rank r with `S v = λ v`, `λ < 0`, the lifted point
//!   `[X; 0]` is critical at rank r + 1 and `Ẋ = [0; vᵀ]` is tangent with second-order
//!   decrease `f(R(αẊ)) ≈ f + α² vᵀ S v` (`v`'s translations the optimal ones for its
//!   rotations, `vᵀ S v = λ ‖v_R‖²`); the step α is halved from `√n` until f decreases.
//!   When the factorisation test fails but Lanczos finds no negative eigenvalue (one within
//!   its resolution of zero), the climb starts from a small seeded random lift instead, and
//!   the trust region finds the descent.
//! - **Rounding.** With `Y` the rotation columns of X, the top-d left singular vectors `U` of
//!   `Y` give `Uᵀ X` (d rows); a reflection flips it if most blocks have `det < 0`; each
//!   block is projected to SO(d).
//! - **Bound.** The certificate's lower bound (`Σ tr Λᵢ − η n d`) at a certified rank-r point
//!   bounds F* from below whatever the rounding does: when the rounded estimate is not
//!   certified (the relaxation is not tight), `F(rounded) − bound` still bounds its
//!   suboptimality.

use std::time::Instant;

use nalgebra::{DMatrix, SymmetricEigen};
use serde::Serialize;

use super::riemannian::{RankProblem, TrustRegionOptions, TrustRegionSummary};
use super::{Certificate, CertifyError, CertifyOptions, Layout, certify_stacked};
use crate::graph::Values;
use crate::init::{PointSighting, RelativePose};

/// Settings of the staircase.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StaircaseOptions {
    /// The certificate's settings at each level.
    pub certify: CertifyOptions,
    /// Ranks climbed above d at most (SE-Sync's default r_max = 10 in 3D is d + 7).
    pub max_extra_rank: usize,
    /// The trust-region solve at each level.
    pub trust_region: TrustRegionOptions,
}

impl Default for StaircaseOptions {
    fn default() -> Self {
        Self {
            certify: CertifyOptions::default(),
            max_extra_rank: 7,
            trust_region: TrustRegionOptions::default(),
        }
    }
}

/// One step of the staircase: the trust-region solve at a rank and its certificate.
#[derive(Clone, Debug, Serialize)]
pub struct StaircaseLevel {
    /// The rank r of this level.
    pub rank: usize,
    /// The rank-r solve.
    pub solve: TrustRegionSummary,
    /// Whether its certificate held.
    pub certified: bool,
    /// `λ_min(S)` when the certificate failed.
    pub lambda_min: Option<f64>,
    /// The escape step α taken from this level (when not certified).
    pub escape_step: Option<f64>,
    /// The escape was a pseudo-random lift: the factorisation test failed but Lanczos found
    /// no negative eigenvalue to follow.
    pub random_escape: bool,
    /// Seconds for this level.
    pub seconds: f64,
}

/// What the staircase reached.
#[derive(Clone, Debug, Serialize)]
pub struct Staircase {
    /// The rounded, polished rank-d estimate (every pose and landmark of the measurements
    /// replaced).
    #[serde(skip)]
    pub values: Values,
    /// Its certificate.
    pub certificate: Certificate,
    /// The levels climbed, from rank d.
    pub levels: Vec<StaircaseLevel>,
    /// The certificate's lower bound on F* at the certified relaxation point.
    pub lower_bound: Option<f64>,
    /// `F(estimate) − lower_bound`, when both exist.
    pub suboptimality_bound: Option<f64>,
    /// Why the staircase stopped short of a certified relaxation point, if it did.
    pub stopped: Option<String>,
    /// Seconds in all.
    pub time_s: f64,
}

/// Runs the staircase from `values` (the poses of `relative` and the landmarks of
/// `sightings`): optimises F at rank d from them, certifies, and escapes to higher ranks
/// until certified.
pub fn staircase(
    relative: &[RelativePose],
    sightings: &[PointSighting],
    values: &Values,
    options: &StaircaseOptions,
) -> Result<Staircase, CertifyError> {
    let start = Instant::now();
    let layout = Layout::new(relative, sightings, values)?;
    let (n, d) = (layout.poses, layout.dimension);
    let problem = RankProblem::new(&layout.data, n, d).ok_or(CertifyError::NonFiniteData)?;
    let mut x = layout.x.clone();
    let mut levels = Vec::new();
    let mut lower_bound = None;
    let mut stopped = None;
    loop {
        let t0 = Instant::now();
        let rank = x.nrows();
        let (optimum, solve) = problem.minimise(x, &options.trust_region);
        let c = certify_stacked(&layout, &optimum, &options.certify);
        levels.push(StaircaseLevel {
            rank,
            solve,
            certified: c.certified,
            lambda_min: c.lambda_min,
            escape_step: None,
            random_escape: false,
            seconds: t0.elapsed().as_secs_f64(),
        });
        x = optimum;
        if c.certified {
            lower_bound = c.lower_bound;
            break;
        }
        if rank >= d + options.max_extra_rank {
            stopped = Some(format!(
                "rank {rank} reached (the limit d + {}) without a certified point",
                options.max_extra_rank
            ));
            break;
        }
        // Lanczos may miss a negative direction the factorisation saw (within its resolution
        // of zero): then climb from a small pseudo-random lift instead.
        let negative = c.direction.as_deref().filter(|_| c.lambda_min < Some(0.0));
        let level = levels.last_mut().expect("pushed above");
        match negative {
            Some(direction) => match escape(&problem, &x, solve.f, direction) {
                Some((lifted, alpha)) => {
                    level.escape_step = Some(alpha);
                    x = lifted;
                }
                None => {
                    stopped = Some(format!(
                        "no escape step from rank {rank} decreased F along the negative eigenvector"
                    ));
                    break;
                }
            },
            None => {
                let (lifted, alpha) = random_lift(&problem, &x, rank as u64);
                level.escape_step = Some(alpha);
                level.random_escape = true;
                x = lifted;
            }
        }
    }
    if x.nrows() > d {
        let t0 = Instant::now();
        let (polished, solve) = problem.minimise(round(&x, n, d), &options.trust_region);
        x = polished;
        levels.push(StaircaseLevel {
            rank: d,
            solve,
            certified: false,
            lambda_min: None,
            escape_step: None,
            random_escape: false,
            seconds: t0.elapsed().as_secs_f64(),
        });
    }
    let certificate = certify_stacked(&layout, &x, &options.certify);
    if let Some(last) = levels.last_mut().filter(|l| l.rank == d) {
        last.certified = certificate.certified;
        last.lambda_min = certificate.lambda_min;
    }
    Ok(Staircase {
        values: layout.values(&x, values),
        suboptimality_bound: lower_bound.map(|b| (certificate.sesync_f - b).max(0.0)),
        lower_bound,
        certificate,
        levels,
        stopped,
        time_s: start.elapsed().as_secs_f64(),
    })
}

/// The lifted point `R([X; 0] + α [0; vᵀ])` for the largest `α = √n / 2ᵏ` that decreases F,
/// with that α; `None` when no step down to 10⁻¹² does.
fn escape(
    problem: &RankProblem,
    x: &DMatrix<f64>,
    f: f64,
    direction: &[f64],
) -> Option<(DMatrix<f64>, f64)> {
    let lifted = lift(x);
    let mut alpha = (x.ncols() as f64).sqrt();
    while alpha > 1e-12 {
        let candidate = problem.retract(&lifted, &lift_direction(x, direction, alpha));
        let (f_new, _) = problem.cost_and_gradient(&candidate);
        if f_new < f {
            return Some((candidate, alpha));
        }
        alpha /= 2.0;
    }
    None
}

/// `R([X; 0] + α [0; uᵀ])` for a pseudo-random unit `u` (seeded by `seed`) and
/// `α = 10⁻² √n`, with that α: a start at rank r + 1 off the embedded rank-r point, from
/// which the trust region finds any descent the eigenvector search missed.
fn random_lift(problem: &RankProblem, x: &DMatrix<f64>, seed: u64) -> (DMatrix<f64>, f64) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let u: Vec<f64> = (0..x.ncols())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let norm = u.iter().map(|v| v * v).sum::<f64>().sqrt();
    let direction: Vec<f64> = u.iter().map(|v| v / norm).collect();
    let alpha = 1e-2 * (x.ncols() as f64).sqrt();
    (
        problem.retract(&lift(x), &lift_direction(x, &direction, alpha)),
        alpha,
    )
}

/// `[X; 0]`.
fn lift(x: &DMatrix<f64>) -> DMatrix<f64> {
    let (r, cols) = (x.nrows(), x.ncols());
    let mut lifted = DMatrix::zeros(r + 1, cols);
    lifted.view_mut((0, 0), (r, cols)).copy_from(x);
    lifted
}

/// `α [0; vᵀ]` with the shape of `[X; 0]`.
fn lift_direction(x: &DMatrix<f64>, v: &[f64], alpha: f64) -> DMatrix<f64> {
    let mut tangent = DMatrix::zeros(x.nrows() + 1, x.ncols());
    for (c, &value) in v.iter().enumerate() {
        tangent[(x.nrows(), c)] = alpha * value;
    }
    tangent
}

/// Rounds a rank-r stacked point to rank d: project onto the top-d left singular vectors of
/// its rotation columns, reflect if most blocks have `det < 0`, project each block to SO(d).
fn round(x: &DMatrix<f64>, n: usize, d: usize) -> DMatrix<f64> {
    let (r, w) = (x.nrows(), d + 1);
    let mut gram = DMatrix::<f64>::zeros(r, r);
    for k in 0..n {
        let y = x.view((0, k * w), (r, d));
        gram += y * y.transpose();
    }
    let eig = SymmetricEigen::new(gram);
    let mut order: Vec<usize> = (0..r).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let u = DMatrix::from_fn(r, d, |i, j| eig.eigenvectors[(i, order[j])]);
    let mut rounded = u.transpose() * x;
    let negative = (0..n)
        .filter(|&k| rounded.view((0, k * w), (d, d)).determinant() < 0.0)
        .count();
    if 2 * negative > n {
        rounded.row_mut(0).neg_mut();
    }
    for k in 0..n {
        let q = nearest_rotation(&rounded.view((0, k * w), (d, d)).into_owned());
        rounded.view_mut((0, k * w), (d, d)).copy_from(&q);
    }
    rounded
}

/// The rotation nearest to `a` in the Frobenius norm: `U diag(1, …, 1, det(U Vᵀ)) Vᵀ`.
fn nearest_rotation(a: &DMatrix<f64>) -> DMatrix<f64> {
    let svd = a.clone().svd(true, true);
    let (u, v_t) = (svd.u.expect("computed"), svd.v_t.expect("computed"));
    let mut u = u;
    if (&u * &v_t).determinant() < 0.0 {
        let last = u.ncols() - 1;
        u.column_mut(last).neg_mut();
    }
    u * v_t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_rotation_of_a_reflection_is_proper() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let q = nearest_rotation(&(a * 0.9));
        assert!((q.determinant() - 1.0).abs() < 1e-12);
        let scaled = DMatrix::from_row_slice(3, 3, &[2.0, 0.1, 0.0, -0.1, 2.0, 0.0, 0.0, 0.0, 2.0]);
        let q = nearest_rotation(&scaled);
        assert!((&q.transpose() * &q - DMatrix::<f64>::identity(3, 3)).norm() < 1e-12);
        assert!(q[(0, 1)] > 0.0 && (q.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rounding_keeps_a_rank_d_point_embedded_in_rank_r() {
        // Two planar poses embedded in ℝ⁴ by an orthonormal U: rounding recovers them up to
        // a global rotation (the gauge).
        let (n, d) = (2, 2);
        let mut x = DMatrix::zeros(2, n * 3);
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        x.view_mut((0, 0), (2, 2))
            .copy_from(&DMatrix::identity(2, 2));
        x.view_mut((0, 3), (2, 2))
            .copy_from(&DMatrix::from_row_slice(2, 2, &[c, -s, s, c]));
        x[(0, 2)] = 1.0;
        x[(1, 5)] = 2.0;
        let u = super::super::riemannian::polar(&DMatrix::from_row_slice(
            4,
            2,
            &[1.0, 0.2, 0.3, 1.0, -0.5, 0.1, 0.2, 0.4],
        ));
        let rounded = round(&(&u * &x), n, d);
        // Relative geometry is what F sees: R₁ᵀR₂ and R₁ᵀ(t₂ − t₁).
        let r1 = rounded.view((0, 0), (2, 2)).into_owned();
        let r2 = rounded.view((0, 3), (2, 2)).into_owned();
        let relative = r1.transpose() * &r2;
        assert!((relative[(1, 0)].atan2(relative[(0, 0)]) - 0.3).abs() < 1e-12);
        let dt = r1.transpose() * (rounded.column(5) - rounded.column(2));
        assert!((dt[0] + 1.0).abs() < 1e-12 && (dt[1] - 2.0).abs() < 1e-12);
    }
}
