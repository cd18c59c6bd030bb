//! The Schur complement against the full system.

use super::*;

/// The same random factors assembled with landmarks as dense blocks and into the full
/// pattern: equal gradient, diagonal and `xᵀHx`, and, with a pose scalar and a landmark
/// scalar pinned, the Schur solve equals the full factorisation's to 1e-10.
#[test]
fn eliminated_blocks_assemble_and_solve_as_the_full_system() {
    // Poses 0, 2, 5 (3D tangent, 5 fixed) and points 1, 3, 4 (2D): 4 sees only a fixed
    // pose, and 3 comes before one of its poses, so both block orientations occur.
    let dims = [3, 2, 3, 2, 2, 3];
    let free = [true, true, true, true, true, false];
    let factors: Vec<Vec<usize>> = vec![
        vec![0],
        vec![0, 2],
        vec![0, 1],
        vec![2, 1],
        vec![3, 0],
        vec![3, 2],
        vec![5, 4],
        vec![4],
        vec![2, 5],
    ];
    let eliminable = [false, true, false, true, true, false];
    let vars = || factors.iter().map(Vec::as_slice);
    let eliminated = choose_eliminated(&dims, &free, &eliminable, vars());
    assert_eq!(eliminated, [false, true, false, true, true, false]);
    let (mut full, full_plan) = NormalEquations::new(&dims, &free, vars());
    let (mut split, split_plan) =
        NormalEquations::with_eliminated(&dims, &free, &eliminated, vars());
    assert_eq!(split.hessian_nonzeros(), full.hessian_nonzeros());
    let mut next = crate::test_support::unit_sequence(0.3);
    for (k, f) in factors.iter().enumerate() {
        let (d, cols) = (3, f.iter().map(|&v| dims[v]).sum::<usize>());
        let j = nalgebra::DMatrix::<f64>::from_fn(d, cols, |_, _| next());
        let a = nalgebra::DMatrix::<f64>::from_fn(d, d, |_, _| next());
        let omega = &a * a.transpose() + nalgebra::DMatrix::identity(d, d);
        let r = nalgebra::DVector::<f64>::from_fn(d, |_, _| next());
        let mut w = vec![0.0; NormalEquations::scratch_len(d, cols)];
        let (r, j, o) = (r.as_slice(), j.as_slice(), omega.as_slice());
        full.accumulate(&full_plan, k, r, j, o, &mut w);
        split.accumulate(&split_plan, k, r, j, o, &mut w);
    }
    let n = full.dim();
    let x: Vec<f64> = (0..n).map(|_| next()).collect();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + a.abs());
    assert!(close(full.quadratic_form(&x), split.quadratic_form(&x)));
    let (mut d_full, mut d_split) = (vec![0.0; n], vec![0.0; n]);
    full.diagonal(&mut d_full);
    split.diagonal(&mut d_split);
    assert_eq!(d_full, d_split);
    assert_eq!(full.gradient(), split.gradient());

    // Pin the second scalar of pose 2 and the first of point 3; damp both alike.
    let pins = [full.offset(2).unwrap() + 1, full.offset(3).unwrap()];
    for ne in [&mut full, &mut split] {
        ne.pin(&pins);
        ne.apply_pins();
        let mut diagonal = vec![0.0; n];
        ne.diagonal(&mut diagonal);
        diagonal.iter_mut().for_each(|h| *h += 0.5);
        ne.set_diagonal(&diagonal);
    }
    assert!(close(full.quadratic_form(&x), split.quadratic_form(&x)));
    let mut cholesky = SparseCholesky::analyse(&full).unwrap();
    cholesky.factorize(&full).unwrap();
    let mut expected = x.clone();
    cholesky.solve_in_place(&mut expected);
    let mut schur = SchurComplement::analyse(&split)
        .unwrap()
        .expect("points eliminated");
    assert_eq!(schur.report().eliminated_variables, 3);
    schur.factorize(&split).unwrap();
    let mut solved = x.clone();
    schur.solve_in_place(&split, &mut solved);
    for (e, s) in expected.iter().zip(&solved) {
        assert!((e - s).abs() < 1e-10, "{expected:?} against {solved:?}");
    }
    // A pinned row is the identity's, damped: the solution there is the right-hand side
    // over 1.5.
    for p in pins {
        assert!((solved[p] - x[p] / 1.5).abs() < 1e-12);
    }
}
