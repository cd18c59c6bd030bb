//! SE-Sync's rank-r problem and a Riemannian trust region to solve it (Absil, Baker &
//! Gallivan 2007; the Steihaug–Toint inner solver as in Manopt).
//!
//! In the homogeneous layout of [`super::data_matrix`] the rank-r relaxation of F is
//!
//! `min tr(X M Xᵀ)` over `X = [Y₁ t₁ … Yₙ tₙ] ∈ (St(d, r) × ℝʳ)ⁿ`, `Yᵢ ∈ ℝ^{r×d}`, `YᵢᵀYᵢ = I`.
//!
//! With the Euclidean gradient `G = 2 X M`, on the product of Stiefel manifolds and
//! Euclidean spaces:
//!
//! - tangent projection: `Proj(Z)ᵢ = Zᵢ − Yᵢ Sym(Yᵢᵀ Zᵢ)` on rotation blocks, identity on
//!   translations;
//! - gradient: `grad f = Proj(G)` (its norm over `‖G‖` is the certificate's stationarity);
//! - Hessian: `Hess f[Ẋ] = Proj(2 Ẋ M − Ẏᵢ Sym(Yᵢᵀ Gᵢ))`, the correction on rotation blocks;
//! - retraction: the polar factor of `Yᵢ + Ẏᵢ`, `tᵢ + ṫᵢ`.
//!
//! The inner solves are preconditioned by `(M + μI)⁻¹` projected to the tangent space, with
//! μ = ‖M‖ / 10⁶ (SE-Sync's regularised Cholesky preconditioner); the factorisation is done
//! once per data matrix and serves every rank.

use faer::Mat;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::Llt;
use nalgebra::{DMatrix, SymmetricEigen};
use serde::Serialize;

use super::data_matrix::SymmetricSparse;

/// Settings of the trust-region solve.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct TrustRegionOptions {
    /// Outer iterations at most.
    pub max_iterations: usize,
    /// Truncated-CG iterations per outer iteration at most.
    pub max_inner_iterations: usize,
    /// Converged when `‖grad f‖ ≤ tolerance · ‖2 X M‖` (the certificate's stationarity).
    pub stationarity_tolerance: f64,
}

impl Default for TrustRegionOptions {
    fn default() -> Self {
        Self {
            max_iterations: 500,
            max_inner_iterations: 2000,
            stationarity_tolerance: 1e-9,
        }
    }
}

/// How a trust-region solve went.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct TrustRegionSummary {
    /// Outer (trust-region) iterations.
    pub iterations: usize,
    /// Inner (truncated conjugate-gradient) iterations, summed.
    pub inner_iterations: usize,
    /// `tr(X M Xᵀ)` at the end.
    pub f: f64,
    /// `‖grad f‖ / ‖2 X M‖` at the end.
    pub stationarity: f64,
    /// Whether the stationarity tolerance was met.
    pub converged: bool,
}

/// The rank-r objective over one data matrix: `M`, the pose dimension d, and the
/// preconditioner's factorisation.
pub(crate) struct RankProblem<'a> {
    m: &'a SymmetricSparse,
    d: usize,
    n: usize,
    preconditioner: Llt<usize, f64>,
}

fn inner(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    a.iter().zip(b.iter()).map(|(x, y)| x * y).sum()
}

/// Runs `$kernel!(D, R)` when `(d, r)` is one of the staircase's shapes (d = 2, 3 and the
/// ranks d to d + 3), with both sizes compiled in; evaluates to whether it ran.
macro_rules! staircase_shape {
    ($d:expr, $r:expr, $kernel:ident) => {
        match ($d, $r) {
            (2, 2) => Some($kernel!(2, 2)),
            (2, 3) => Some($kernel!(2, 3)),
            (2, 4) => Some($kernel!(2, 4)),
            (2, 5) => Some($kernel!(2, 5)),
            (3, 3) => Some($kernel!(3, 3)),
            (3, 4) => Some($kernel!(3, 4)),
            (3, 5) => Some($kernel!(3, 5)),
            (3, 6) => Some($kernel!(3, 6)),
            _ => None,
        }
        .is_some()
    };
}

/// `Sym(Yᵢᵀ Zᵢ)` for every rotation block `i` (row-major `d × d`, block after block), with
/// `Yᵢ` and `Zᵢ` the columns `i(d+1) .. i(d+1)+d` of `y` and `z`.
fn block_sym_products(y: &DMatrix<f64>, z: &DMatrix<f64>, n: usize, d: usize) -> Vec<f64> {
    let (r, w) = (y.nrows(), d + 1);
    let mut out = vec![0.0; n * d * d];
    macro_rules! fixed {
        ($d:literal, $r:literal) => {
            block_sym_products_fixed::<$d, $r>(y.as_slice(), z.as_slice(), &mut out)
        };
    }
    if staircase_shape!(d, r, fixed) {
        return out;
    }
    // Pose k's rotation columns are contiguous: d columns of r rows from column k(d+1).
    let (ys, zs) = (
        y.as_slice().chunks_exact(w * r),
        z.as_slice().chunks_exact(w * r),
    );
    for ((s, yk), zk) in out.chunks_exact_mut(d * d).zip(ys).zip(zs) {
        for a in 0..d {
            let ya = &yk[a * r..(a + 1) * r];
            for b in 0..d {
                let zb = &zk[b * r..(b + 1) * r];
                s[a * d + b] = ya.iter().zip(zb).map(|(p, q)| p * q).sum();
            }
        }
        symmetrise(s, d);
    }
    out
}

/// `s ← (s + sᵀ) / 2` for a row-major `d × d` block.
fn symmetrise(s: &mut [f64], d: usize) {
    for a in 0..d {
        for b in a + 1..d {
            let m = 0.5 * (s[a * d + b] + s[b * d + a]);
            s[a * d + b] = m;
            s[b * d + a] = m;
        }
    }
}

/// `Zᵢ −= Uᵢ Cᵢ` for every rotation block, `Cᵢ` from [`block_sym_products`]'s layout.
fn subtract_block_products(z: &mut DMatrix<f64>, u: &DMatrix<f64>, c: &[f64], n: usize, d: usize) {
    let (r, w) = (z.nrows(), d + 1);
    macro_rules! fixed {
        ($d:literal, $r:literal) => {
            subtract_block_products_fixed::<$d, $r>(z.as_mut_slice(), u.as_slice(), &c[..n * d * d])
        };
    }
    if staircase_shape!(d, r, fixed) {
        return;
    }
    let blocks = z
        .as_mut_slice()
        .chunks_exact_mut(w * r)
        .zip(u.as_slice().chunks_exact(w * r))
        .zip(c.chunks_exact(d * d))
        .take(n);
    for ((zk, uk), ck) in blocks {
        for b in 0..d {
            let zb = &mut zk[b * r..(b + 1) * r];
            for a in 0..d {
                let coef = ck[a * d + b];
                for (t, s) in zb.iter_mut().zip(&uk[a * r..(a + 1) * r]) {
                    *t -= coef * s;
                }
            }
        }
    }
}

/// [`block_sym_products`] with `D` and the row count `R` compiled in, into `out` (one
/// `D × D` block per pose).
fn block_sym_products_fixed<const D: usize, const R: usize>(
    ys: &[f64],
    zs: &[f64],
    out: &mut [f64],
) {
    let (y_columns, _) = ys.as_chunks::<R>();
    let (z_columns, _) = zs.as_chunks::<R>();
    for (k, s) in out.chunks_exact_mut(D * D).enumerate() {
        let first = k * (D + 1);
        for a in 0..D {
            let ya = &y_columns[first + a];
            for b in 0..D {
                let zb = &z_columns[first + b];
                let mut t = 0.0;
                for i in 0..R {
                    t += ya[i] * zb[i];
                }
                s[a * D + b] = t;
            }
        }
        symmetrise(s, D);
    }
}

/// [`subtract_block_products`] with `D` and the row count `R` compiled in (`c` holds one
/// block per pose).
fn subtract_block_products_fixed<const D: usize, const R: usize>(
    zs: &mut [f64],
    us: &[f64],
    c: &[f64],
) {
    let (z_columns, _) = zs.as_chunks_mut::<R>();
    let (u_columns, _) = us.as_chunks::<R>();
    for (k, ck) in c.chunks_exact(D * D).enumerate() {
        let first = k * (D + 1);
        for b in 0..D {
            let mut zb = z_columns[first + b];
            for a in 0..D {
                let (coef, ua) = (ck[a * D + b], &u_columns[first + a]);
                for i in 0..R {
                    zb[i] -= coef * ua[i];
                }
            }
            z_columns[first + b] = zb;
        }
    }
}

/// The polar factor `A (AᵀA)^{-1/2}` of a full-column-rank `A`: the nearest matrix with
/// orthonormal columns.
pub(crate) fn polar(a: &DMatrix<f64>) -> DMatrix<f64> {
    let eig = SymmetricEigen::new(a.transpose() * a);
    let inv_sqrt = DMatrix::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l.max(1e-300).sqrt()));
    a * (&eig.eigenvectors * inv_sqrt * eig.eigenvectors.transpose())
}

impl<'a> RankProblem<'a> {
    /// The problem over `m` for `n` poses of dimension `d`; `None` when `M + μI` cannot be
    /// factored (it always can for a finite M ⪰ 0).
    pub(crate) fn new(m: &'a SymmetricSparse, n: usize, d: usize) -> Option<Self> {
        let mu = m.gershgorin_bound().max(f64::MIN_POSITIVE) * 1e-6;
        let preconditioner = super::ShiftedCholesky::new(m, None)?.factor(|_| mu)?;
        Some(Self {
            m,
            d,
            n,
            preconditioner,
        })
    }

    fn width(&self) -> usize {
        self.d + 1
    }

    /// `tr(X M Xᵀ)` and the Euclidean gradient `2 X M`.
    pub(crate) fn cost_and_gradient(&self, x: &DMatrix<f64>) -> (f64, DMatrix<f64>) {
        let xm = self.m.left_mul(x);
        (inner(x, &xm), xm * 2.0)
    }

    fn cost(&self, x: &DMatrix<f64>) -> f64 {
        inner(x, &self.m.left_mul(x))
    }

    /// Projects `z` onto the tangent space at `x` in place.
    fn project(&self, x: &DMatrix<f64>, z: &mut DMatrix<f64>) {
        let c = block_sym_products(x, z, self.n, self.d);
        subtract_block_products(z, x, &c, self.n, self.d);
    }

    /// `Hess f[ẋ]` at `x`, with `lambda` = [`block_sym_products`] of `x` and the Euclidean
    /// gradient.
    fn hessian(&self, x: &DMatrix<f64>, lambda: &[f64], xdot: &DMatrix<f64>) -> DMatrix<f64> {
        let mut h = self.m.left_mul(xdot) * 2.0;
        subtract_block_products(&mut h, xdot, lambda, self.n, self.d);
        self.project(x, &mut h);
        h
    }

    /// `Proj((M + μI)⁻¹ z)` applied to the rows of `z`.
    fn precondition(&self, x: &DMatrix<f64>, z: &DMatrix<f64>) -> DMatrix<f64> {
        let (r, cols) = (z.nrows(), z.ncols());
        let mut rhs = Mat::<f64>::from_fn(cols, r, |i, j| z[(j, i)]);
        self.preconditioner.solve_in_place(rhs.as_mut());
        let mut out = DMatrix::from_fn(r, cols, |i, j| rhs[(j, i)]);
        self.project(x, &mut out);
        out
    }

    /// The retraction `R_x(ẋ)`: polar factors on rotation blocks, sums on translations.
    pub(crate) fn retract(&self, x: &DMatrix<f64>, xdot: &DMatrix<f64>) -> DMatrix<f64> {
        let (r, d, w) = (x.nrows(), self.d, self.width());
        let mut out = x + xdot;
        for k in 0..self.n {
            let q = polar(&out.view((0, k * w), (r, d)).into_owned());
            out.view_mut((0, k * w), (r, d)).copy_from(&q);
        }
        out
    }

    /// Minimises f from `x` (a point of the manifold) by the Riemannian trust region.
    pub(crate) fn minimise(
        &self,
        mut x: DMatrix<f64>,
        options: &TrustRegionOptions,
    ) -> (DMatrix<f64>, TrustRegionSummary) {
        let (mut f, mut g) = self.cost_and_gradient(&x);
        let mut grad = g.clone();
        self.project(&x, &mut grad);
        let mut lambda = block_sym_products(&x, &g, self.n, self.d);
        // The first radius: the preconditioned gradient's length (a Newton-sized step).
        let pg = self.precondition(&x, &grad);
        let mut radius = inner(&pg, &grad).max(0.0).sqrt().max(1e-12);
        let max_radius = radius * 1e6;
        let mut summary = TrustRegionSummary {
            iterations: 0,
            inner_iterations: 0,
            f,
            stationarity: grad.norm() / g.norm().max(f64::MIN_POSITIVE),
            converged: false,
        };
        let mut small_decreases = 0;
        while summary.iterations < options.max_iterations {
            summary.stationarity = grad.norm() / g.norm().max(f64::MIN_POSITIVE);
            if summary.stationarity <= options.stationarity_tolerance {
                summary.converged = true;
                break;
            }
            summary.iterations += 1;
            let (eta, inner_steps, on_boundary) =
                self.truncated_cg(&x, &lambda, &grad, radius, options.max_inner_iterations);
            summary.inner_iterations += inner_steps;
            let h_eta = self.hessian(&x, &lambda, &eta);
            let model_decrease = -inner(&grad, &eta) - 0.5 * inner(&eta, &h_eta);
            let candidate = self.retract(&x, &eta);
            let f_new = self.cost(&candidate);
            // Manopt's regularisation of ρ against round-off near convergence.
            let reg = 1e3 * f64::EPSILON * f.abs().max(1.0);
            let rho = (f - f_new + reg) / (model_decrease + reg);
            if rho < 0.25 {
                radius /= 4.0;
            } else if rho > 0.75 && on_boundary {
                radius = (2.0 * radius).min(max_radius);
            }
            if rho > 0.1 && f_new <= f + reg {
                small_decreases = if f - f_new < 1e-15 * f.abs().max(1.0) {
                    small_decreases + 1
                } else {
                    0
                };
                x = candidate;
                (f, g) = self.cost_and_gradient(&x);
                grad = g.clone();
                self.project(&x, &mut grad);
                lambda = block_sym_products(&x, &g, self.n, self.d);
            }
            // Nothing left to gain in double precision.
            if small_decreases >= 5 || radius < 1e-14 * max_radius {
                break;
            }
        }
        summary.f = f;
        summary.stationarity = grad.norm() / g.norm().max(f64::MIN_POSITIVE);
        summary.converged |= summary.stationarity <= options.stationarity_tolerance;
        (x, summary)
    }

    /// Steihaug–Toint truncated CG on the trust-region model in the preconditioner's norm
    /// `‖η‖²_P = ⟨η, P⁻¹η⟩`; returns the step, the inner iterations and whether the step
    /// reached the boundary (or met negative curvature).
    fn truncated_cg(
        &self,
        x: &DMatrix<f64>,
        lambda: &[f64],
        grad: &DMatrix<f64>,
        radius: f64,
        max_inner: usize,
    ) -> (DMatrix<f64>, usize, bool) {
        let radius2 = radius * radius;
        let mut eta = DMatrix::zeros(x.nrows(), x.ncols());
        let mut r = grad.clone();
        let r0_norm = r.norm();
        let mut z = self.precondition(x, &r);
        let mut z_r = inner(&z, &r);
        let mut delta = -&z;
        let (mut e_pe, mut e_pd, mut d_pd) = (0.0, 0.0, z_r);
        // Superlinear stopping rule: ‖r‖ ≤ ‖r₀‖ min(‖r₀‖, κ), κ = 0.1.
        let target = r0_norm * r0_norm.min(0.1);
        for j in 0..max_inner {
            let h_delta = self.hessian(x, lambda, &delta);
            let d_hd = inner(&delta, &h_delta);
            let alpha = z_r / d_hd;
            let e_pe_new = e_pe + 2.0 * alpha * e_pd + alpha * alpha * d_pd;
            if d_hd <= 0.0 || e_pe_new >= radius2 {
                // To the boundary along delta: ‖η + τ δ‖_P = Δ.
                let tau = (-e_pd + (e_pd * e_pd + d_pd * (radius2 - e_pe)).max(0.0).sqrt())
                    / d_pd.max(f64::MIN_POSITIVE);
                eta += &delta * tau;
                return (eta, j + 1, true);
            }
            e_pe = e_pe_new;
            eta += &delta * alpha;
            r += &h_delta * alpha;
            self.project(x, &mut r);
            if r.norm() <= target {
                return (eta, j + 1, false);
            }
            z = self.precondition(x, &r);
            let z_r_old = z_r;
            z_r = inner(&z, &r);
            let beta = z_r / z_r_old;
            delta = &delta * beta - &z;
            e_pd = beta * (e_pd + alpha * d_pd);
            d_pd = z_r + beta * beta * d_pd;
        }
        (eta, max_inner, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::certify::data_matrix::{Measurement, data_matrix};

    /// A triangle of planar poses with a loop, and a point of (St(2, 3) × ℝ³)³ with a
    /// tangent vector there, from fixed pseudo-random numbers.
    fn problem_point_tangent() -> (SymmetricSparse, DMatrix<f64>, DMatrix<f64>) {
        let rotation =
            |a: f64| DMatrix::from_row_slice(2, 2, &[a.cos(), -a.sin(), a.sin(), a.cos()]);
        let edge = |i, j, a: f64, t: [f64; 2]| Measurement {
            i,
            j,
            rotation: rotation(a),
            translation: t.to_vec(),
            kappa: 3.0,
            tau: 2.0,
        };
        let m = data_matrix(
            3,
            2,
            &[
                edge(0, 1, 0.4, [1.0, 0.2]),
                edge(1, 2, 1.1, [0.8, -0.3]),
                edge(2, 0, 0.9, [-1.2, 0.5]),
            ],
            0,
            &[],
        );
        let numbers = |k: usize| ((k * 7919 % 101) as f64 / 101.0) - 0.5;
        let raw = DMatrix::from_fn(3, 9, |i, j| numbers(i * 9 + j + 1));
        let problem = RankProblem::new(&m, 3, 2).unwrap();
        let x = problem.retract(&DMatrix::zeros(3, 9), &raw);
        let mut xi = DMatrix::from_fn(3, 9, |i, j| numbers(i * 9 + j + 40));
        problem.project(&x, &mut xi);
        (m, x, xi)
    }

    #[test]
    fn the_gradient_and_hessian_match_finite_differences_along_the_retraction() {
        let (m, x, xi) = problem_point_tangent();
        let problem = RankProblem::new(&m, 3, 2).unwrap();
        let (f0, g) = problem.cost_and_gradient(&x);
        let mut grad = g.clone();
        problem.project(&x, &mut grad);
        let lambda = block_sym_products(&x, &g, 3, 2);
        let hess = problem.hessian(&x, &lambda, &xi);
        let f = |t: f64| problem.cost(&problem.retract(&x, &(&xi * t)));
        let h = 1e-4;
        let first = (f(h) - f(-h)) / (2.0 * h);
        let second = (f(h) - 2.0 * f0 + f(-h)) / (h * h);
        // The polar retraction is second order, so d²/dt² f(R(tξ)) at 0 is ⟨ξ, Hess ξ⟩.
        assert!(
            (first - inner(&grad, &xi)).abs() < 1e-6,
            "{first} against {}",
            inner(&grad, &xi)
        );
        assert!(
            (second - inner(&xi, &hess)).abs() < 1e-4,
            "{second} against {}",
            inner(&xi, &hess)
        );
    }

    #[test]
    fn the_retraction_stays_on_the_manifold_and_the_trust_region_reaches_a_critical_point() {
        let (m, x, xi) = problem_point_tangent();
        let problem = RankProblem::new(&m, 3, 2).unwrap();
        let y = problem.retract(&x, &(&xi * 3.0));
        for k in 0..3 {
            let block = y.view((0, k * 3), (3, 2));
            assert!((block.transpose() * block - DMatrix::<f64>::identity(2, 2)).norm() < 1e-12);
        }
        let (optimum, summary) = problem.minimise(y, &TrustRegionOptions::default());
        assert!(summary.converged, "{summary:?}");
        let (_, g) = problem.cost_and_gradient(&optimum);
        let mut grad = g.clone();
        problem.project(&optimum, &mut grad);
        assert!(grad.norm() <= 1e-9 * g.norm().max(1.0));
    }
}
