//! The last digits of the dual SDP: a dense log-barrier path, from an interior-point
//! solution or from scratch.
//!
//! For `maximise cᵀλ subject to S(λ) = M − Σ_α λ_α E_α ⪰ 0` (the multipliers of
//! [`super::sdp`], with `E_α` the symmetric unit matrix of entry `(i, j)` and `c_α = [i = j]`),
//! the barrier `f_μ(λ) = cᵀλ/μ + log det S(λ)` is self-concordant, with
//!
//! `∇f = c/μ − (tr W E_α)_α`, `−∇²f = H`, `H_αβ = tr(W E_α W E_β)`, `W = S⁻¹`.
//!
//! At its maximiser (the central point of μ) `Z = μW` is feasible for the primal SDP
//! (`Zᵢᵢ = I` on every rotation block, `Z ⪰ 0`) and the duality gap is exactly `tr SZ = μm`,
//! so `cᵀλ ≤ d* ≤ cᵀλ + μm`. Damped Newton steps (`t = 1/(1 + δ)`, δ the Newton decrement,
//! which keeps S positive definite) centre each μ to δ < 0.1; μ then falls tenfold. The path
//! ends when `μm` is small against `cᵀλ` or, in practice first, where rounding stops a step
//! from increasing `f_μ` (near μ = 10⁻¹¹ of M's scale: S's smallest eigenvalues are then about
//! μ/n). The last point is close to the cone's boundary, so the caller verifies its bound with
//! a shift (see `sdp.rs`). Dense, so for the oracle's sizes only (side ≤ [`MAX_REFINE_SIDE`]).

use faer::linalg::solvers::{DenseSolveCore, Llt, Solve};
use faer::{Mat, Side};

/// The largest PSD side the dense refinement takes (a 2000 × 2000 inverse per Newton step).
pub const MAX_REFINE_SIDE: usize = 2000;

/// One multiplier: the symmetric unit matrix of entry `(i, j)` (`i ≤ j`), cost 1 when `i = j`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Multiplier {
    pub i: usize,
    pub j: usize,
}

impl Multiplier {
    /// The ordered entries `(r, c)` with `E = Σ e_r e_cᵀ`.
    fn entries(self) -> impl Iterator<Item = (usize, usize)> {
        let mirror = (self.i != self.j).then_some((self.j, self.i));
        std::iter::once((self.i, self.j)).chain(mirror)
    }

    /// `c_α`: 1 on a diagonal entry (its share of `tr Λ`), 0 off it.
    pub(super) fn cost(self) -> f64 {
        if self.i == self.j { 1.0 } else { 0.0 }
    }
}

/// Where the path stopped.
#[derive(Clone, Debug)]
pub(super) struct Refined {
    /// `cᵀλ` at the last point, whose S factored: a lower bound on d*.
    pub lower: f64,
    /// `μm` at the last centre: the duality gap of the central path there, so that
    /// `d* ≤ lower + gap` up to the centring's residual.
    pub gap: f64,
    /// The multipliers of `lower`.
    pub lambda: Vec<f64>,
    /// Newton steps taken.
    pub newton_steps: usize,
}

/// A point of the central path: `d* ≤ lower + gap`.
struct Centre {
    lower: f64,
    gap: f64,
}

impl Centre {
    /// The result at a later feasible point whose objective is `lower`: the gap shrinks by
    /// what the objective gained since this centre.
    fn stopped_at(&self, lambda: Vec<f64>, lower: f64, newton_steps: usize) -> Refined {
        Refined {
            lambda,
            lower,
            gap: if self.gap.is_finite() {
                self.lower + self.gap - lower
            } else {
                f64::INFINITY
            },
            newton_steps,
        }
    }
}

/// `S(λ) = M − Σ λ_α E_α`.
fn slack(m: &Mat<f64>, multipliers: &[Multiplier], lambda: &[f64]) -> Mat<f64> {
    let mut s = m.clone();
    for (u, &l) in multipliers.iter().zip(lambda) {
        for (r, c) in u.entries() {
            s[(r, c)] -= l;
        }
    }
    s
}

/// `cᵀλ`.
fn objective(multipliers: &[Multiplier], lambda: &[f64]) -> f64 {
    multipliers
        .iter()
        .zip(lambda)
        .map(|(u, l)| u.cost() * l)
        .sum()
}

/// The Cholesky factor of S(λ), or None outside the cone.
fn factor(m: &Mat<f64>, multipliers: &[Multiplier], lambda: &[f64]) -> Option<Llt<f64>> {
    slack(m, multipliers, lambda).llt(Side::Lower).ok()
}

/// `f_μ(λ) = cᵀλ/μ + log det S(λ)` from the factor of S(λ).
fn barrier(llt: &Llt<f64>, multipliers: &[Multiplier], lambda: &[f64], mu: f64) -> f64 {
    let l = llt.L();
    let log_det: f64 = (0..l.nrows()).map(|k| 2.0 * l[(k, k)].ln()).sum();
    objective(multipliers, lambda) / mu + log_det
}

/// The Newton step of `f_μ` at a point with `W = S⁻¹`: `H⁻¹∇f` and the decrement
/// `√(∇fᵀH⁻¹∇f)`.
fn newton_step(multipliers: &[Multiplier], w: &Mat<f64>, mu: f64) -> Option<(Mat<f64>, f64)> {
    let count = multipliers.len();
    let gradient = Mat::from_fn(count, 1, |a, _| {
        let u = multipliers[a];
        u.cost() / mu - u.entries().map(|(r, c)| w[(c, r)]).sum::<f64>()
    });
    // tr(W e_i e_jᵀ W e_k e_lᵀ) = W_li W_jk, summed over the unit entries of E_α and E_β.
    let hessian = Mat::from_fn(count, count, |a, b| {
        let mut h = 0.0;
        for (i, j) in multipliers[a].entries() {
            for (k, l) in multipliers[b].entries() {
                h += w[(l, i)] * w[(j, k)];
            }
        }
        h
    });
    let step = hessian.llt(Side::Lower).ok()?.solve(&gradient);
    let decrement = (0..count)
        .map(|a| gradient[(a, 0)] * step[(a, 0)])
        .sum::<f64>()
        .max(0.0)
        .sqrt();
    Some((step, decrement))
}

/// Follows the central path from `start` until its duality gap `μm` is below
/// `rel_gap·|cᵀλ|`, rounding stops the barrier from increasing, or `max_newton` steps were
/// taken. None when no small lowering of `start` is strictly feasible.
pub(super) fn refine(
    m: &Mat<f64>,
    multipliers: &[Multiplier],
    start: &[f64],
    rel_gap: f64,
    max_newton: usize,
) -> Option<Refined> {
    let side = m.nrows();
    // An interior point's last iterate may sit on the cone's boundary: lower the diagonal
    // multipliers by 10⁻¹⁶, 10⁻¹⁵, … 10 times M's largest diagonal entry until S factors.
    let largest = (0..side).map(|k| m[(k, k)].abs()).fold(0.0, f64::max);
    let (mut lambda, mut llt) = (0..=18).find_map(|k| {
        let shift = if k == 0 {
            0.0
        } else {
            largest * 10f64.powi(k - 17)
        };
        let lambda: Vec<f64> = start
            .iter()
            .zip(multipliers)
            .map(|(l, u)| l - shift * u.cost())
            .collect();
        factor(m, multipliers, &lambda).map(|llt| (lambda, llt))
    })?;
    let mut w = llt.inverse();
    // The μ whose centre this point is closest to: at a centre μ Wᵢᵢ = 1 on the diagonal of
    // every rotation block, which is where the diagonal multipliers sit.
    let (rotations, trace_w) = multipliers
        .iter()
        .filter(|u| u.i == u.j)
        .fold((0usize, 0.0), |(n, t), u| (n + 1, t + w[(u.i, u.i)]));
    let mut mu = rotations as f64 / trace_w;
    let mut newton_steps = 0;
    let mut last_centre = Centre {
        lower: f64::NEG_INFINITY,
        gap: f64::INFINITY,
    };
    loop {
        // Centre μ: damped Newton on f_μ until the decrement is below 0.1.
        loop {
            let lower = objective(multipliers, &lambda);
            // A Newton system that rounding made indefinite ends the path like a stalled step.
            let Some((step, decrement)) = newton_step(multipliers, &w, mu) else {
                return Some(last_centre.stopped_at(lambda, lower, newton_steps));
            };
            if decrement < 0.1 {
                break;
            }
            if newton_steps >= max_newton {
                return Some(last_centre.stopped_at(lambda, lower, newton_steps));
            }
            newton_steps += 1;
            // 1/(1 + δ) stays inside the Dikin ellipsoid and increases f_μ by at least
            // δ − ln(1 + δ) in exact arithmetic; halving is the guard against rounding, and a
            // step that rounding stops from increasing f_μ ends the path.
            let current = barrier(&llt, multipliers, &lambda, mu);
            let mut t = 1.0 / (1.0 + decrement);
            let accepted = loop {
                let trial: Vec<f64> = (0..lambda.len())
                    .map(|a| lambda[a] + t * step[(a, 0)])
                    .collect();
                match factor(m, multipliers, &trial) {
                    Some(f) if barrier(&f, multipliers, &trial, mu) > current => {
                        break Some((trial, f));
                    }
                    _ if t < 1e-3 => break None,
                    _ => t *= 0.5,
                }
            };
            let Some(trial) = accepted else {
                return Some(last_centre.stopped_at(lambda, lower, newton_steps));
            };
            (lambda, llt) = trial;
            w = llt.inverse();
        }
        last_centre = Centre {
            lower: objective(multipliers, &lambda),
            gap: mu * side as f64,
        };
        if last_centre.gap <= rel_gap * last_centre.lower.abs() {
            return Some(last_centre.stopped_at(lambda, last_centre.lower, newton_steps));
        }
        mu *= 0.1;
    }
}
