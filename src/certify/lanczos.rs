//! The smallest eigenpair of a sparse symmetric matrix by Lanczos with full
//! reorthogonalisation, run on `σI − S` (σ ≥ λ_max by Gershgorin) so that the wanted
//! eigenvalue is the largest, and orthogonal to known null vectors.

use nalgebra::{DMatrix, SymmetricEigen};

use super::data_matrix::SymmetricSparse;

/// What Lanczos found.
#[derive(Clone, Debug)]
pub struct Eigenpair {
    pub value: f64,
    /// Unit norm.
    pub vector: Vec<f64>,
    pub iterations: usize,
    /// `‖S v − λ v‖`.
    pub residual: f64,
    /// The residual is below `tolerance · σ` (or the Krylov space became invariant).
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

/// The smallest eigenpair of `s` in the complement of `deflate` (orthonormal vectors), from
/// at most `max_iterations` Lanczos steps; stops when the Ritz residual is below
/// `tolerance · σ`.
pub fn smallest_eigenpair(
    s: &SymmetricSparse,
    deflate: &[Vec<f64>],
    max_iterations: usize,
    tolerance: f64,
) -> Eigenpair {
    let n = s.dim();
    let sigma = s.gershgorin_bound().max(1e-300);
    let apply = |x: &[f64], y: &mut [f64]| {
        s.mul_vec(x, y);
        y.iter_mut()
            .zip(x)
            .for_each(|(yi, xi)| *yi = sigma * xi - *yi);
    };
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
        // The deflated directions last: they are B's largest (S's null space), so any
        // component left along them would grow by σ every step.
        for _ in 0..2 {
            orthogonalise(&mut w, &basis);
            orthogonalise(&mut w, deflate);
        }
        let b = dot(&w, &w).sqrt();
        let m = alpha.len();
        let check = k + 1 == limit || b < 1e-14 * sigma || (k + 1) % 10 == 0;
        if check {
            let mut t = DMatrix::zeros(m, m);
            for i in 0..m {
                t[(i, i)] = alpha[i];
                if i + 1 < m {
                    t[(i, i + 1)] = beta[i];
                    t[(i + 1, i)] = beta[i];
                }
            }
            let eig = SymmetricEigen::new(t);
            let (top, _) =
                eig.eigenvalues
                    .iter()
                    .enumerate()
                    .fold(
                        (0, f64::NEG_INFINITY),
                        |acc, (i, &v)| if v > acc.1 { (i, v) } else { acc },
                    );
            let y: Vec<f64> = eig.eigenvectors.column(top).iter().copied().collect();
            best = (eig.eigenvalues[top], y);
            let ritz_residual = (b * best.1[m - 1]).abs();
            converged = ritz_residual < tolerance * sigma || b < 1e-14 * sigma;
            if converged || k + 1 == limit {
                break;
            }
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
    let value = sigma - theta;
    let mut sv = vec![0.0; n];
    s.mul_vec(&v, &mut sv);
    let residual = sv
        .iter()
        .zip(&v)
        .map(|(a, b)| (a - value * b).powi(2))
        .sum::<f64>()
        .sqrt();
    Eigenpair {
        value,
        vector: v,
        iterations: alpha.len(),
        residual,
        converged,
    }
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
        let pair = smallest_eigenpair(&diagonal(&values), &[], 400, 1e-12);
        assert!((pair.value + 5.0).abs() < 1e-8, "{pair:?}");
        assert!(pair.residual < 1e-6, "{}", pair.residual);
        assert!((pair.vector[37].abs() - 1.0).abs() < 1e-8);
    }

    #[test]
    fn works_orthogonally_to_the_deflated_vectors() {
        let values: Vec<f64> = (0..50).map(|k| k as f64).collect();
        let mut e0 = vec![0.0; 50];
        e0[0] = 1.0;
        let pair = smallest_eigenpair(&diagonal(&values), &[e0], 200, 1e-12);
        assert!((pair.value - 1.0).abs() < 1e-8, "{pair:?}");
    }
}
