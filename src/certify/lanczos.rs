//! The smallest eigenpair of a sparse symmetric matrix by Lanczos with full
//! reorthogonalisation, run on `σI − S` (σ ≥ λ_max by Gershgorin) so that the wanted
//! eigenvalue is the largest, and orthogonal to known null vectors.

use super::data_matrix::SymmetricSparse;

/// What Lanczos found.
#[derive(Clone, Debug)]
pub struct Eigenpair {
    /// The Ritz value.
    pub value: f64,
    /// Unit norm.
    pub vector: Vec<f64>,
    /// Lanczos steps taken.
    pub iterations: usize,
    /// `‖S v − λ v‖`.
    pub residual: f64,
    /// The residual is below `tolerance · σ`, or below `relative_tolerance · |λ|` for a
    /// negative λ (or the Krylov space became invariant).
    pub converged: bool,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn orthogonalise(v: &mut [f64], against: &[Vec<f64>]) {
    // Twice, for numerical orthogonality.
    for _ in 0..2 {
        for q in against {
            let c = dot(v, q);
            v.iter_mut().zip(q).for_each(|(x, y)| *x -= c * y);
        }
    }
}

/// An orthonormal basis of the span of `vectors`, by Gram-Schmidt (dropping vectors of norm
/// under 10⁻¹² once the basis is taken out).
pub(super) fn orthonormal(vectors: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    let mut basis: Vec<Vec<f64>> = Vec::new();
    for mut v in vectors {
        for q in &basis {
            let c = dot(&v, q);
            v.iter_mut().zip(q).for_each(|(a, b)| *a -= c * b);
        }
        let norm = dot(&v, &v).sqrt();
        if norm > 1e-12 {
            v.iter_mut().for_each(|a| *a /= norm);
            basis.push(v);
        }
    }
    basis
}

/// The smallest eigenpair of `s` in the complement of `deflate` (orthonormal vectors), from
/// at most `max_iterations` Lanczos steps; stops when the Ritz residual is below
/// `tolerance · σ`, or, for a negative Ritz value θ, below `relative_tolerance · |θ|` (the
/// Rayleigh quotient is then accurate to about its square, and a negative one is a descent
/// direction whatever λ_min is, since θ ≥ λ_min).
pub fn smallest_eigenpair(
    s: &SymmetricSparse,
    deflate: &[Vec<f64>],
    max_iterations: usize,
    tolerance: f64,
    relative_tolerance: f64,
) -> Eigenpair {
    let n = s.dim();
    let sigma = s.gershgorin_bound().max(1e-300);
    let mut apply = |x: &[f64], y: &mut [f64]| {
        s.mul_vec(x, y);
        y.iter_mut()
            .zip(x)
            .for_each(|(yi, xi)| *yi = sigma * xi - *yi);
    };
    let top = top_eigenpair(
        &mut apply,
        n,
        deflate,
        max_iterations,
        &|theta, ritz_residual, beta| {
            let value = sigma - theta;
            ritz_residual < tolerance * sigma
                || (value < 0.0 && ritz_residual < relative_tolerance * value.abs())
                || beta < 1e-14 * sigma
        },
    );
    let value = sigma - top.theta;
    let mut sv = vec![0.0; n];
    s.mul_vec(&top.vector, &mut sv);
    let residual = sv
        .iter()
        .zip(&top.vector)
        .map(|(a, b)| (a - value * b).powi(2))
        .sum::<f64>()
        .sqrt();
    Eigenpair {
        value,
        vector: top.vector,
        iterations: top.iterations,
        residual,
        converged: top.converged,
    }
}

/// The largest Ritz pair [`top_eigenpair`] found.
pub(super) struct Ritz {
    /// The Ritz value.
    pub theta: f64,
    /// Its unit Ritz vector.
    pub vector: Vec<f64>,
    /// Lanczos steps taken.
    pub iterations: usize,
    /// `stop` accepted it.
    pub converged: bool,
}

/// The largest eigenpair of the symmetric operator `apply` (`y ← B x` on vectors of length
/// `n`) in the complement of `deflate` (orthonormal vectors), by Lanczos with full
/// reorthogonalisation: at most `max_iterations` steps, until `stop(θ, ‖B y − θ y‖, β_k)` (the
/// Ritz value, its residual `β_k |e_kᵀ s|` and the next off-diagonal, checked at every step;
/// a tiny `β_k` is an invariant subspace).
pub(super) fn top_eigenpair(
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    n: usize,
    deflate: &[Vec<f64>],
    max_iterations: usize,
    stop: &dyn Fn(f64, f64, f64) -> bool,
) -> Ritz {
    // A deterministic start with every component present.
    let mut q: Vec<f64> = (0..n)
        .map(|k| 1.0 + ((k * 7919) % 101) as f64 / 101.0)
        .collect();
    orthogonalise(&mut q, deflate);
    let norm = dot(&q, &q).sqrt();
    q.iter_mut().for_each(|x| *x /= norm);
    let mut basis: Vec<Vec<f64>> = vec![q];
    let (mut alpha, mut beta): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    let mut w = vec![0.0; n];
    let limit = max_iterations.min(n.saturating_sub(deflate.len())).max(1);
    let mut best = (0.0, vec![1.0]);
    let mut converged = false;
    for k in 0..limit {
        apply(&basis[k], &mut w);
        let a = dot(&w, &basis[k]);
        alpha.push(a);
        // The deflated directions last: they may be B's largest (S's null space), so any
        // component left along them would grow every step.
        orthogonalise(&mut w, &basis);
        orthogonalise(&mut w, deflate);
        let b = dot(&w, &w).sqrt();
        // The Ritz pair of the tridiagonal T costs O(k) (bisection and inverse iteration),
        // so convergence is checked at every step.
        best = top_eigenpair_tridiagonal(&alpha, &beta);
        let m = alpha.len();
        let ritz_residual = (b * best.1[m - 1]).abs();
        converged = stop(best.0, ritz_residual, b);
        if converged || k + 1 == limit {
            break;
        }
        beta.push(b);
        basis.push(w.iter().map(|x| x / b).collect());
    }
    let (theta, y) = best;
    let mut v = vec![0.0; n];
    for (c, q) in y.iter().zip(&basis) {
        v.iter_mut().zip(q).for_each(|(vi, qi)| *vi += c * qi);
    }
    let norm = dot(&v, &v).sqrt();
    v.iter_mut().for_each(|x| *x /= norm);
    Ritz {
        theta,
        vector: v,
        iterations: alpha.len(),
        converged,
    }
}

/// The number of eigenvalues of the symmetric tridiagonal `T` (diagonal `a`, off-diagonal
/// `b`) below `x`: the negative pivots of `T − xI = LDLᵀ` (Sturm).
fn eigenvalues_below(a: &[f64], b: &[f64], x: f64) -> usize {
    let mut count = 0;
    let mut d = 1.0;
    for i in 0..a.len() {
        let off = if i == 0 { 0.0 } else { b[i - 1] * b[i - 1] };
        d = a[i] - x - if i == 0 { 0.0 } else { off / d };
        if d == 0.0 {
            d = -f64::EPSILON * (a[i].abs() + x.abs()).max(f64::MIN_POSITIVE);
        }
        if d < 0.0 {
            count += 1;
        }
    }
    count
}

/// The largest eigenvalue of the symmetric tridiagonal `T` (by bisection on the Sturm
/// count) and its unit eigenvector (by inverse iteration).
fn top_eigenpair_tridiagonal(a: &[f64], b: &[f64]) -> (f64, Vec<f64>) {
    let m = a.len();
    let radius = |i: usize| {
        (if i > 0 { b[i - 1].abs() } else { 0.0 }) + (if i + 1 < m { b[i].abs() } else { 0.0 })
    };
    let mut lo = (0..m)
        .map(|i| a[i] - radius(i))
        .fold(f64::INFINITY, f64::min);
    let mut hi = (0..m)
        .map(|i| a[i] + radius(i))
        .fold(f64::NEG_INFINITY, f64::max);
    // Invariant: fewer than m eigenvalues below lo, all m below hi.
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if eigenvalues_below(a, b, mid) == m {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let theta = 0.5 * (lo + hi);
    // Inverse iteration on T − θ′I, θ′ just above θ, by the Thomas algorithm.
    let shift = theta + 1e-10 * (hi.abs() + 1.0);
    let mut y = vec![1.0; m];
    for _ in 0..3 {
        let mut diag: Vec<f64> = a.iter().map(|&v| v - shift).collect();
        let mut rhs = y.clone();
        for i in 1..m {
            let pivot = if diag[i - 1] == 0.0 {
                f64::EPSILON
            } else {
                diag[i - 1]
            };
            let factor = b[i - 1] / pivot;
            diag[i] -= factor * b[i - 1];
            rhs[i] -= factor * rhs[i - 1];
        }
        let pivot = |v: f64| if v == 0.0 { f64::EPSILON } else { v };
        y[m - 1] = rhs[m - 1] / pivot(diag[m - 1]);
        for i in (0..m - 1).rev() {
            y[i] = (rhs[i] - b[i] * y[i + 1]) / pivot(diag[i]);
        }
        let norm = dot(&y, &y).sqrt();
        y.iter_mut().for_each(|v| *v /= norm);
    }
    (theta, y)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diagonal(values: &[f64]) -> SymmetricSparse {
        SymmetricSparse::from_triplets(
            values.len(),
            values.iter().enumerate().map(|(k, &v)| (k, k, v)).collect(),
        )
    }

    #[test]
    fn finds_the_smallest_eigenvalue_of_a_diagonal_matrix() {
        let mut values: Vec<f64> = (1..=200).map(|k| k as f64).collect();
        values[37] = -5.0;
        let pair = smallest_eigenpair(&diagonal(&values), &[], 400, 1e-12, 0.0);
        assert!((pair.value + 5.0).abs() < 1e-8, "{pair:?}");
        assert!(pair.residual < 1e-6, "{}", pair.residual);
        assert!((pair.vector[37].abs() - 1.0).abs() < 1e-8);
    }

    #[test]
    fn works_orthogonally_to_the_deflated_vectors() {
        let values: Vec<f64> = (0..50).map(|k| k as f64).collect();
        let mut e0 = vec![0.0; 50];
        e0[0] = 1.0;
        let pair = smallest_eigenpair(&diagonal(&values), &[e0], 200, 1e-12, 0.0);
        assert!((pair.value - 1.0).abs() < 1e-8, "{pair:?}");
    }

    #[test]
    fn the_tridiagonal_top_eigenpair_matches_a_dense_solver() {
        let a: Vec<f64> = (0..40).map(|k| ((k * 37) % 11) as f64 - 3.0).collect();
        let b: Vec<f64> = (0..39).map(|k| 0.5 + ((k * 13) % 7) as f64 / 7.0).collect();
        let t = nalgebra::DMatrix::from_fn(40, 40, |i, j| match i.abs_diff(j) {
            0 => a[i],
            1 => b[i.min(j)],
            _ => 0.0,
        });
        let eig = nalgebra::SymmetricEigen::new(t.clone());
        let top = eig
            .eigenvalues
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let (theta, y) = top_eigenpair_tridiagonal(&a, &b);
        assert!(
            (theta - top).abs() < 1e-10 * top.abs(),
            "{theta} against {top}"
        );
        let y = nalgebra::DVector::from_vec(y);
        assert!(
            (&t * &y - &y * theta).norm() < 1e-8,
            "{}",
            (&t * &y - &y * theta).norm()
        );
    }
}
