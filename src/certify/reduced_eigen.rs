//! The smallest eigenpair of the certificate matrix with the translations eliminated, by
//! shift-and-invert Lanczos on the factorisation the certificate's test already uses.
//!
//! Split `S` into rotation coordinates `R` and the rest `T` (translations and landmarks, the
//! first pose's translation dropped: `S′`). SE-Sync certifies the translation-marginalised
//! problem, whose certificate matrix is the Schur complement
//! `S_R = S_RR − S_RT S′_TT⁻¹ S_TR`; `S ⪰ 0 ⇔ S_R ⪰ 0`, and the test "`S′ + μ D` factors"
//! (`D` the identity on `R`) is exactly `λ_min(S_R) > −μ`. With `K = S′ + μ D` positive
//! definite, `K⁻¹ [u; 0] = [(S_R + μI)⁻¹ u; …]`, so Lanczos on `B = (S_R + μI)⁻¹` finds
//! `λ_min(S_R) = 1/θ_max(B) − μ` in a few steps (9 at MIT's optimum, 4 at a planted local
//! minimum) however small `λ_min` is against `‖S‖` — where Lanczos on `S` itself needs
//! thousands of steps (O(k²n) reorthogonalisation).
//!
//! The vector returned is the full `y = K⁻¹ [u; 0]`: its translation part is the optimal one
//! for its rotation part `y_R`, so `yᵀ S y = y_Rᵀ S_R y_R`, and the value returned is that
//! Rayleigh quotient `yᵀ S y / ‖y_R‖² ≥ λ_min(S_R)`: when negative, `y` is a direction of
//! descent out of the saddle.

use faer::Mat;
use faer::linalg::solvers::Solve;

use super::ShiftedCholesky;
use super::data_matrix::SymmetricSparse;
use super::lanczos::{Eigenpair, orthonormal, top_eigenpair};

/// Shifts tried, from `mu` up by this factor, until `S′ + μ D` factors.
const SHIFT_GROWTH: f64 = 3.0;
/// … at most this many times (3³⁰ ≈ 2·10¹⁴).
const SHIFT_TRIES: usize = 30;

/// The smallest eigenpair of `S_R` (the module's notation) off the rotation parts of `null`,
/// `S′`'s factorisation kept in `shifted` (`S` without its dropped coordinate), `is_rotation`
/// naming the coordinates of `R`. Tries `μ = mu, 3 mu, 9 mu, …` until `S′ + μ D` factors;
/// `None` if none does. At most `max_iterations` Lanczos steps, until the eigenvalue's error
/// bound `r / θ²` is below `relative_tolerance · max(|λ|, μ)`.
pub(super) fn smallest_reduced_eigenpair(
    s: &SymmetricSparse,
    shifted: &mut ShiftedCholesky,
    is_rotation: &dyn Fn(usize) -> bool,
    null: &[Vec<f64>],
    mu: f64,
    max_iterations: usize,
    relative_tolerance: f64,
) -> Option<Eigenpair> {
    let rotations: Vec<usize> = (0..s.dim()).filter(|&c| is_rotation(c)).collect();
    let dropped = shifted.dropped();
    let reduced = |c: usize| match dropped {
        Some(k) if c > k => c - 1,
        _ => c,
    };
    let (mu, llt) = (0..SHIFT_TRIES)
        .map(|k| mu * SHIFT_GROWTH.powi(k as i32))
        .find_map(|mu| {
            shifted
                .factor(|c| if is_rotation(c) { mu } else { 0.0 })
                .map(|llt| (mu, llt))
        })?;
    // K⁻¹ [u; 0] into `rhs`, in the reduced coordinates of S′.
    let mut rhs = Mat::<f64>::zeros(s.dim() - usize::from(dropped.is_some()), 1);
    let solve = |rhs: &mut Mat<f64>, u: &[f64]| {
        rhs.fill(0.0);
        for (&c, &v) in rotations.iter().zip(u) {
            rhs[(reduced(c), 0)] = v;
        }
        llt.solve_in_place(rhs.as_mut());
    };
    let deflate = orthonormal(
        null.iter()
            .map(|v| rotations.iter().map(|&c| v[c]).collect())
            .collect(),
    );
    let mut apply = |u: &[f64], out: &mut [f64]| {
        solve(&mut rhs, u);
        for (o, &c) in out.iter_mut().zip(&rotations) {
            *o = rhs[(reduced(c), 0)];
        }
    };
    let top = top_eigenpair(
        &mut apply,
        rotations.len(),
        &deflate,
        max_iterations,
        &|theta, ritz_residual, beta| {
            let value = 1.0 / theta - mu;
            ritz_residual / (theta * theta) < relative_tolerance * value.abs().max(mu)
                || beta < 1e-14 * theta
        },
    );
    solve(&mut rhs, &top.vector);
    // y in the layout of S, zero at the dropped coordinate.
    let mut y: Vec<f64> = (0..s.dim())
        .map(|c| {
            if Some(c) == dropped {
                0.0
            } else {
                rhs[(reduced(c), 0)]
            }
        })
        .collect();
    let rotation_norm = rotations.iter().map(|&c| y[c] * y[c]).sum::<f64>().sqrt();
    let norm = y.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut sy = vec![0.0; s.dim()];
    s.mul_vec(&y, &mut sy);
    let value =
        y.iter().zip(&sy).map(|(a, b)| a * b).sum::<f64>() / (rotation_norm * rotation_norm);
    // ‖S y − λ D y‖ / ‖y_R‖: the residual of the eigenpair of S_R (S y vanishes off R).
    let residual = (0..s.dim())
        .map(|c| {
            let dy = if is_rotation(c) { y[c] } else { 0.0 };
            (sy[c] - value * dy).powi(2)
        })
        .sum::<f64>()
        .sqrt()
        / rotation_norm;
    y.iter_mut().for_each(|v| *v /= norm);
    Some(Eigenpair {
        value,
        vector: y,
        iterations: top.iterations,
        residual,
        converged: top.converged,
    })
}

#[cfg(test)]
mod tests {
    use nalgebra::{DMatrix, Rotation2};

    use super::*;
    use crate::certify::data_matrix::{Measurement, data_matrix};

    /// `S = M − BlockDiag(Λ)` for a 2D loop of 7 poses with chords and multipliers that make
    /// `S` indefinite, as a dense matrix too.
    fn indefinite_certificate_matrix() -> (SymmetricSparse, DMatrix<f64>) {
        let (n, d, w) = (7, 2, 3);
        let mut next = crate::test_support::unit_sequence(0.3);
        let edges = [
            (0, 1),
            (1, 2),
            (2, 3),
            (3, 4),
            (4, 5),
            (5, 6),
            (6, 0),
            (0, 3),
            (2, 5),
        ];
        let measurements: Vec<Measurement> = edges
            .iter()
            .map(|&(i, j)| Measurement {
                i,
                j,
                rotation: DMatrix::from_column_slice(
                    2,
                    2,
                    Rotation2::new(2.0 * next()).matrix().as_slice(),
                ),
                translation: vec![next(), next()],
                kappa: 1.0 + next().abs(),
                tau: 2.0 + next().abs(),
            })
            .collect();
        let m = data_matrix(n, d, &measurements, 0, &[]);
        let mut entries: Vec<(usize, usize, f64)> = m.entries().collect();
        for k in 0..n {
            let off = 0.2 * next();
            let lambda = [[1.5 + next(), off], [off, 1.5 + next()]];
            for (a, row) in lambda.iter().enumerate() {
                for (b, &v) in row.iter().enumerate() {
                    entries.push((k * w + a, k * w + b, -v));
                }
            }
        }
        let s = SymmetricSparse::from_triplets(m.dim(), entries);
        let dense = DMatrix::from_fn(s.dim(), s.dim(), |r, c| {
            s.entries()
                .find(|&(i, j, _)| (i, j) == (r, c))
                .map_or(0.0, |(_, _, v)| v)
        });
        (s, dense)
    }

    #[test]
    fn matches_the_dense_schur_complement_of_the_translations() {
        let (s, dense) = indefinite_certificate_matrix();
        let (d, w) = (2, 3);
        let is_rotation = |c: usize| c % w < d;
        let dropped = d;
        let rotations: Vec<usize> = (0..s.dim()).filter(|&c| is_rotation(c)).collect();
        let others: Vec<usize> = (0..s.dim())
            .filter(|&c| !is_rotation(c) && c != dropped)
            .collect();
        let block = |rows: &[usize], cols: &[usize]| {
            DMatrix::from_fn(rows.len(), cols.len(), |i, j| dense[(rows[i], cols[j])])
        };
        let s_tt = block(&others, &others)
            .cholesky()
            .expect("S′_TT is definite");
        let s_rt = block(&rotations, &others);
        let s_r = block(&rotations, &rotations) - &s_rt * s_tt.solve(&s_rt.transpose());
        let expected = s_r.symmetric_eigenvalues().min();
        assert!(expected < -0.1, "the test matrix is indefinite: {expected}");

        let mut shifted = ShiftedCholesky::new(&s, Some(dropped)).expect("analysis");
        let pair =
            smallest_reduced_eigenpair(&s, &mut shifted, &is_rotation, &[], 1e-3, 100, 1e-10)
                .expect("a shift factors");
        assert!(
            (pair.value - expected).abs() < 1e-9 * expected.abs(),
            "{} against {expected}",
            pair.value
        );
        assert!(pair.converged && pair.residual < 1e-6, "{pair:?}");
        // A direction of descent of S itself: yᵀ S y < 0.
        let y = nalgebra::DVector::from_column_slice(&pair.vector);
        assert!((y.transpose() * &dense * &y)[(0, 0)] < 0.0);
    }
}
