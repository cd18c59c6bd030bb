//! One factor's dense normal equations, `h = Jᵀ Ω J` and `g = Jᵀ Ω r`: what the batch
//! assembly scatters into `H` and the incremental smoother keeps as a linear factor.

/// Calls `with(h, g)` on factor's dense `h = Jᵀ Ω J` (C×C column-major, both triangles) and
/// `g = Jᵀ Ω r` (C), for `residual` r (D), `jacobian` J (D×C column-major) and `information`
/// Ω (D×D column-major, symmetric). The common shapes (D, C) are formed on the stack with both
/// sizes known, so the products unroll; any other in `scratch`, at least
/// [`NormalEquations::scratch_len`](super::NormalEquations::scratch_len)`(D, C)` long.
#[inline]
pub fn factor_normal<R>(
    residual: &[f64],
    jacobian: &[f64],
    information: &[f64],
    scratch: &mut [f64],
    with: impl FnOnce(&[f64], &[f64]) -> R,
) -> R {
    macro_rules! fixed {
        ($d:literal, $c:literal) => {{
            let (h, g) = dense_normal::<$d, $c>(residual, jacobian, information);
            with(h.as_flattened(), &g)
        }};
    }
    match (residual.len(), jacobian.len() / residual.len().max(1)) {
        // Chordal translations and 2D rotations, then the measurement factors.
        (1, 2) => fixed!(1, 2),
        (2, 4) => fixed!(2, 4),
        (2, 5) => fixed!(2, 5),
        (3, 3) => fixed!(3, 3),
        (3, 6) => fixed!(3, 6),
        (3, 9) => fixed!(3, 9),
        (6, 6) => fixed!(6, 6),
        (6, 12) => fixed!(6, 12),
        _ => {
            let (h, g) = dense_normal_any(residual, jacobian, information, scratch);
            with(h, g)
        }
    }
}

/// One factor's dense `h = Jᵀ (Ω J)` (C×C, both triangles) and `g = (Ω J)ᵀ r`, for `D`
/// residual rows and `C` Jacobian columns known at compile time: on the stack, unrolled.
#[inline(always)]
fn dense_normal<const D: usize, const C: usize>(
    residual: &[f64],
    jacobian: &[f64],
    information: &[f64],
) -> ([[f64; C]; C], [f64; C]) {
    let shape = "factor shape matches the dispatch";
    let j: &[[f64; D]; C] = jacobian.as_chunks().0.try_into().expect(shape);
    let omega: &[[f64; D]; D] = information.as_chunks().0.try_into().expect(shape);
    let r: &[f64; D] = residual.try_into().expect(shape);
    #[inline(always)]
    fn dot<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
        (0..D).map(|i| a[i] * b[i]).sum::<f64>()
    }
    // Ω J, column by column (Ω is symmetric, so its columns are its rows). Plain loops: the
    // closures of `array::from_fn` were not always inlined.
    let mut weighted = [[0.0; D]; C];
    for c in 0..C {
        for i in 0..D {
            weighted[c][i] = dot(&omega[i], &j[c]);
        }
    }
    let mut h = [[0.0; C]; C];
    let mut g = [0.0; C];
    for c in 0..C {
        for i in c..C {
            h[c][i] = dot(&j[i], &weighted[c]);
            h[i][c] = h[c][i];
        }
    }
    for c in 0..C {
        g[c] = dot(&weighted[c], r);
    }
    (h, g)
}

/// [`dense_normal`] for any shape, in `scratch` (`Ω J`, then `h`, then `g`, which are
/// returned).
fn dense_normal_any<'s>(
    residual: &[f64],
    jacobian: &[f64],
    information: &[f64],
    scratch: &'s mut [f64],
) -> (&'s [f64], &'s [f64]) {
    let (d, c) = (residual.len(), jacobian.len() / residual.len().max(1));
    let j = nalgebra::DMatrixView::from_slice(jacobian, d, c);
    let omega = nalgebra::DMatrixView::from_slice(information, d, d);
    let (weighted, rest) = scratch.split_at_mut(d * c);
    let (h, rest) = rest.split_at_mut(c * c);
    let g = &mut rest[..c];
    let mut weighted = nalgebra::DMatrixViewMut::from_slice(weighted, d, c);
    weighted.gemm(1.0, &omega, &j, 0.0);
    nalgebra::DMatrixViewMut::from_slice(h, c, c).gemm_tr(1.0, &j, &weighted, 0.0);
    nalgebra::DVectorViewMut::from_slice(g, c).gemv_tr(
        1.0,
        &weighted,
        &nalgebra::DVectorView::from_slice(residual, d),
        0.0,
    );
    (h, g)
}
