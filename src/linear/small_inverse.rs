//! Small symmetric positive definite blocks (a landmark's `H_ll`, at most
//! [`MAX_ELIMINATED_DIM`] dimensions) inverted in place, unrolled for each size.

use super::schur::MAX_ELIMINATED_DIM;

/// `a⁻¹` in place for a symmetric positive definite `n × n` column-major `a` (`n ≤ 6`), by
/// Cholesky `a = L Lᵀ` and `a⁻¹ = L⁻ᵀ L⁻¹`: `n` square roots and `n` divisions, the rest
/// products; `false` (and `a` unspecified) if `a` is not positive definite.
#[inline(always)]
pub(super) fn invert_spd(a: &mut [f64], n: usize) -> bool {
    match n {
        1 => invert_spd_fixed::<1>(a),
        2 => invert_spd_fixed::<2>(a),
        3 => invert_spd_fixed::<3>(a),
        4 => invert_spd_fixed::<4>(a),
        5 => invert_spd_fixed::<5>(a),
        6 => invert_spd_fixed::<6>(a),
        _ => unreachable!("eliminated variables have at most {MAX_ELIMINATED_DIM} dimensions"),
    }
}

/// [`invert_spd`] for `N` known at compile time.
#[inline(always)]
fn invert_spd_fixed<const N: usize>(a: &mut [f64]) -> bool {
    // L (lower, column-major) and the reciprocals of its diagonal.
    let mut l = [[0.0f64; N]; N];
    let mut inv_diag = [0.0f64; N];
    for j in 0..N {
        let d = a[j * N + j] - (0..j).map(|k| l[k][j] * l[k][j]).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let ljj = d.sqrt();
        l[j][j] = ljj;
        inv_diag[j] = 1.0 / ljj;
        for i in j + 1..N {
            let s = a[j * N + i] - (0..j).map(|k| l[k][i] * l[k][j]).sum::<f64>();
            l[j][i] = s * inv_diag[j];
        }
    }
    // M = L⁻¹ (lower) by forward substitution, column by column of the identity.
    let mut m = [[0.0f64; N]; N];
    for (c, column) in m.iter_mut().enumerate() {
        for i in c..N {
            let e = if i == c { 1.0 } else { 0.0 };
            let s = e - (c..i).map(|k| l[k][i] * column[k]).sum::<f64>();
            column[i] = s * inv_diag[i];
        }
    }
    // a⁻¹ = Mᵀ M: entry (r, c) = Σ_{k ≥ max(r, c)} M[k, r] M[k, c].
    for c in 0..N {
        for r in c..N {
            let v = (r..N).map(|k| m[r][k] * m[c][k]).sum::<f64>();
            a[c * N + r] = v;
            a[r * N + c] = v;
        }
    }
    true
}

/// `H_ll⁻¹ v` for a `DL × DL` column-major (symmetric) inverse.
#[allow(clippy::needless_range_loop)] // constant bounds unroll
pub(super) fn inverse_times<const DL: usize>(inverse: &[f64], v: &[f64]) -> [f64; DL] {
    let mut x = [0.0; DL];
    for k in 0..DL {
        for m in 0..DL {
            x[k] += inverse[k + m * DL] * v[m];
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_inverse_is_exact_and_indefinite_is_refused() {
        let mut a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0];
        let m = nalgebra::Matrix3::from_column_slice(&a);
        assert!(invert_spd(&mut a, 3));
        let product = m * nalgebra::Matrix3::from_column_slice(&a);
        assert!((product - nalgebra::Matrix3::identity()).norm() < 1e-14);
        let mut b = [1.0, 2.0, 2.0, 1.0];
        assert!(!invert_spd(&mut b, 2));
    }
}
