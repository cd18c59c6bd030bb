//! The check every information matrix passes on its way into a [`FactorGraph`](super::FactorGraph):
//! `Ω` must be finite, symmetric and positive definite, so that the cost `rᵀ Ω r` is a squared
//! norm (an indefinite `Ω` makes chi2 negative along some direction and the "minimum" a saddle).

use thiserror::Error;

/// What is wrong with an information matrix (rows and columns count from 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum InformationProblem {
    /// The slice does not hold `D × D` entries for the factor's `D` residual rows.
    #[error("it has {found} entries where a {dim}×{dim} matrix has {}", dim * dim)]
    WrongSize {
        /// The factor's residual dimension.
        dim: usize,
        /// The number of entries given.
        found: usize,
    },
    /// An entry is NaN or infinite.
    #[error("entry ({row}, {col}) is not finite")]
    NonFinite {
        /// Row of the entry.
        row: usize,
        /// Column of the entry.
        col: usize,
    },
    /// `Ω[row, col] ≠ Ω[col, row]` beyond rounding (relative 1e-9 of the largest entry).
    #[error("it is not symmetric: entries ({row}, {col}) and ({col}, {row}) differ")]
    Asymmetric {
        /// Row of the entry below the diagonal.
        row: usize,
        /// Column of the entry.
        col: usize,
    },
    /// Every entry is zero: the measurement carries no information.
    #[error("it is zero: the measurement carries no information")]
    Zero,
    /// The Cholesky factorisation `Ω = L Lᵀ` meets a pivot that is not positive: `Ω` is
    /// indefinite or semidefinite (some direction costs nothing or less than nothing).
    #[error("it is not positive definite (Cholesky pivot {pivot} is not positive)")]
    NotPositiveDefinite {
        /// The failing pivot.
        pivot: usize,
    },
}

/// Checks that `information` (column-major `dim × dim`) is finite, symmetric and positive
/// definite, by a Cholesky factorisation `Ω = L Lᵀ` whose every pivot must be positive.
///
/// ```
/// use tether::graph::{InformationProblem, check_information};
///
/// assert_eq!(check_information(&[4.0, 1.0, 1.0, 3.0], 2), Ok(()));
/// assert_eq!(
///     check_information(&[100.0, 0.0, 0.0, -1.0], 2),
///     Err(InformationProblem::NotPositiveDefinite { pivot: 1 })
/// );
/// ```
pub fn check_information(information: &[f64], dim: usize) -> Result<(), InformationProblem> {
    if information.len() != dim * dim {
        return Err(InformationProblem::WrongSize {
            dim,
            found: information.len(),
        });
    }
    // The usual sizes on the stack with their loops unrolled (every edge of a file passes here).
    match dim {
        1 => check_fixed::<1>(information),
        2 => check_fixed::<2>(information),
        3 => check_fixed::<3>(information),
        6 => check_fixed::<6>(information),
        _ => check_in_place(&mut information.to_vec(), dim),
    }
}

/// [`check_in_place`] on a `D × D` copy on the stack.
fn check_fixed<const D: usize>(information: &[f64]) -> Result<(), InformationProblem> {
    let mut copy = [[0.0f64; D]; D];
    copy.as_flattened_mut().copy_from_slice(information);
    check_in_place(copy.as_flattened_mut(), D)
}

/// The checks of [`check_information`] on `l`, a copy of `Ω` (column-major) that the
/// Cholesky factorisation overwrites with `L`.
#[inline(always)]
fn check_in_place(l: &mut [f64], dim: usize) -> Result<(), InformationProblem> {
    let mut largest = 0.0f64;
    for col in 0..dim {
        for row in 0..dim {
            let v = l[col * dim + row];
            if !v.is_finite() {
                return Err(InformationProblem::NonFinite { row, col });
            }
            largest = largest.max(v.abs());
        }
    }
    if largest == 0.0 {
        return Err(InformationProblem::Zero);
    }
    for col in 0..dim {
        for row in col + 1..dim {
            if (l[col * dim + row] - l[row * dim + col]).abs() > 1e-9 * largest {
                return Err(InformationProblem::Asymmetric { row, col });
            }
        }
    }
    for j in 0..dim {
        // Column j is still Ω's when step j reads it.
        let diagonal = l[j * dim + j];
        let mut pivot = diagonal;
        for k in 0..j {
            pivot -= l[k * dim + j] * l[k * dim + j];
        }
        // Relative to its own diagonal entry (D ε Ωⱼⱼ), so that the rounding left of a zero
        // pivot in a semidefinite matrix does not pass for information, while a well-defined
        // but badly scaled Ω (diag(1e300, 1)) does.
        if pivot <= f64::EPSILON * dim as f64 * diagonal.abs() {
            return Err(InformationProblem::NotPositiveDefinite { pivot: j });
        }
        let d = pivot.sqrt();
        l[j * dim + j] = d;
        for i in j + 1..dim {
            let mut v = l[j * dim + i];
            for k in 0..j {
                v -= l[k * dim + i] * l[k * dim + j];
            }
            l[j * dim + i] = v / d;
        }
    }
    Ok(())
}

/// `Ω = diag(1/σ₁², …, 1/σ_D²)`, column-major `D × D`: the information of independent
/// measurement errors of standard deviations `sigmas` (GTSAM's `noiseModel.Diagonal.Sigmas`).
///
/// ```
/// use tether::graph::{check_information, diagonal_information};
///
/// let omega = diagonal_information(&[0.5, 2.0]);
/// assert_eq!(omega, vec![4.0, 0.0, 0.0, 0.25]);
/// assert_eq!(check_information(&omega, 2), Ok(()));
/// ```
pub fn diagonal_information(sigmas: &[f64]) -> Vec<f64> {
    let d = sigmas.len();
    let mut omega = vec![0.0; d * d];
    for (k, s) in sigmas.iter().enumerate() {
        omega[k * d + k] = 1.0 / (s * s);
    }
    omega
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn semidefinite_and_rounding_are_refused() {
        // rank 1: [1 1; 1 1]
        assert_eq!(
            check_information(&[1.0, 1.0, 1.0, 1.0], 2),
            Err(InformationProblem::NotPositiveDefinite { pivot: 1 })
        );
        assert_eq!(
            check_information(&[1.0; 3], 2),
            Err(InformationProblem::WrongSize { dim: 2, found: 3 })
        );
        let big: Vec<f64> = (0..400)
            .map(|i| if i % 21 == 0 { 2.0 } else { 0.0 })
            .collect();
        assert_eq!(check_information(&big, 20), Ok(()));
        // Badly scaled but positive definite.
        assert_eq!(check_information(&[1e300, 0.0, 0.0, 1.0], 2), Ok(()));
    }
}
