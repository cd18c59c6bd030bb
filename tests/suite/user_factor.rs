//! A factor written outside the crate: a range measurement between two SE(2) poses, once with
//! analytic Jacobians and once relying on the default numeric differentiation, both checked
//! with the public Jacobian checker and optimised alongside the built-in factors.

use nalgebra::{Matrix3, Vector2};
use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::{
    Factor, FactorError, FactorGraph, Key, Values, Variable, VariableKind, check_jacobians,
};
use tether::solve::{Options, optimize};

/// `r = ‖tⱼ − tᵢ‖ − z`.
struct Range {
    keys: [Key; 2],
    z: f64,
    information: [f64; 1],
    analytic: bool,
}

fn pose(vars: &[Variable], slot: usize) -> Result<SE2, FactorError> {
    vars[slot]
        .as_pose2()
        .copied()
        .ok_or(FactorError::WrongVariable {
            slot,
            expected: VariableKind::Pose2,
            found: vars[slot].kind(),
        })
}

impl Factor for Range {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        1
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        r[0] = (pose(vars, 1)?.t - pose(vars, 0)?.t).norm() - self.z;
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        j: &mut [f64],
    ) -> Result<(), FactorError> {
        if !self.analytic {
            return tether::graph::numeric_jacobian(self, vars, r, j);
        }
        let (a, b) = (pose(vars, 0)?, pose(vars, 1)?);
        let d: Vector2<f64> = b.t - a.t;
        let n = d.norm();
        r[0] = n - self.z;
        let u = d / n;
        // t ⊞ δ moves the translation by R δ_xy: ∂r/∂δ = ±uᵀ R.
        let (ga, gb) = (
            -(u.transpose() * a.rotation()),
            u.transpose() * b.rotation(),
        );
        j.copy_from_slice(&[ga[0], ga[1], 0.0, gb[0], gb[1], 0.0]);
        Ok(())
    }
}

#[test]
fn user_factor_jacobians_pass_the_public_checker() {
    let vars = [
        Variable::Pose2(SE2::new(0.3, -1.0, 2.0)),
        Variable::Pose2(SE2::new(2.0, 1.5, -0.4)),
    ];
    let analytic = Range {
        keys: [Key(0), Key(1)],
        z: 2.0,
        information: [4.0],
        analytic: true,
    };
    assert!(check_jacobians(&analytic, &vars).unwrap().passes(1e-7));
    // A deliberately wrong Jacobian is caught.
    struct Wrong(Range);
    impl Factor for Wrong {
        fn keys(&self) -> &[Key] {
            self.0.keys()
        }
        fn residual_dim(&self) -> usize {
            1
        }
        fn information(&self) -> &[f64] {
            self.0.information()
        }
        fn residual(&self, v: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
            self.0.residual(v, r)
        }
        fn linearize(
            &self,
            v: &[Variable],
            r: &mut [f64],
            j: &mut [f64],
        ) -> Result<(), FactorError> {
            self.0.linearize(v, r, j)?;
            j[0] *= -1.0;
            Ok(())
        }
    }
    assert!(
        !check_jacobians(
            &Wrong(Range {
                analytic: true,
                ..analytic
            }),
            &vars
        )
        .unwrap()
        .passes(1e-4)
    );
}

#[test]
fn user_factors_optimise_with_built_in_ones() {
    // Three poses; odometry says 1 m apart, ranges say pose 2 is 2 m from pose 0.
    for analytic in [true, false] {
        let info = Matrix3::identity() * 100.0;
        let mut graph = FactorGraph::new();
        graph
            .add(PriorSE2::new(
                Key(0),
                SE2::identity(),
                info,
                ResidualConvention::G2o,
            ))
            .unwrap();
        graph
            .add(BetweenSE2::new(
                Key(0),
                Key(1),
                SE2::new(1.0, 0.0, 0.0),
                info,
                ResidualConvention::G2o,
            ))
            .unwrap();
        graph
            .add(BetweenSE2::new(
                Key(1),
                Key(2),
                SE2::new(1.0, 0.0, 0.0),
                Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, 100.0)),
                ResidualConvention::G2o,
            ))
            .unwrap();
        graph
            .add(Range {
                keys: [Key(0), Key(2)],
                z: 2.5,
                information: [100.0],
                analytic,
            })
            .unwrap();
        let mut values = Values::new();
        for k in 0..3u64 {
            values.insert(Key(k), Variable::Pose2(SE2::new(k as f64 * 0.9, 0.1, 0.05)));
        }
        let summary = optimize(&graph, &mut values, &[], &Options::default()).unwrap();
        assert!(
            summary.converged && summary.gauge_fixed.is_empty(),
            "the prior anchors the graph: {summary}"
        );
        let x2 = values.get(Key(2)).unwrap().as_pose2().unwrap();
        // The weak second odometry edge gives way to the strong range.
        assert!(
            (x2.t.norm() - 2.5).abs() < 0.05,
            "analytic={analytic}: {x2:?}"
        );
        assert_eq!(
            graph.blocks().count(),
            3,
            "one homogeneous block per factor type"
        );
    }
}

/// The same range measurement written once, generically, and differentiated automatically;
/// keys and information live in the `Measured` wrapper.
struct AutoRange {
    z: f64,
}

impl tether::graph::AutoDiffResidual for AutoRange {
    const DIM: usize = 1;
    fn evaluate<T: tether::graph::Real>(&self, x: &[&[T]], r: &mut [T]) {
        let (dx, dy) = (x[1][0] - x[0][0], x[1][1] - x[0][1]);
        r[0] = (dx * dx + dy * dy).sqrt() - self.z;
    }
}

#[test]
fn automatic_differentiation_matches_the_analytic_jacobian() {
    use tether::graph::Measured;
    let vars = [
        Variable::Pose2(SE2::new(0.3, -1.0, 2.0)),
        Variable::Pose2(SE2::new(2.0, 1.5, -0.4)),
    ];
    let auto = Measured::new(AutoRange { z: 2.0 }, [Key(0), Key(1)], &[4.0]);
    let analytic = Range {
        keys: [Key(0), Key(1)],
        z: 2.0,
        information: [4.0],
        analytic: true,
    };
    let (mut ra, mut ja, mut rb, mut jb) = ([0.0; 1], [0.0; 6], [0.0; 1], [0.0; 6]);
    auto.linearize(&vars, &mut ra, &mut ja).unwrap();
    analytic.linearize(&vars, &mut rb, &mut jb).unwrap();
    assert_eq!(ra, rb);
    for (a, b) in ja.iter().zip(&jb) {
        assert!((a - b).abs() < 1e-14, "{ja:?} vs {jb:?}");
    }
    assert!(check_jacobians(&auto, &vars).unwrap().passes(1e-8));
    assert_eq!(auto.type_name(), "AutoRange");
}

/// A point seen in a Pose3's frame, `r = R⁻¹(p − t) − z`, through the quaternion helper:
/// Pose3 and Point3 together, checked against finite differences at random poses.
struct PointInFrame {
    z: [f64; 3],
}

impl tether::graph::AutoDiffResidual for PointInFrame {
    const DIM: usize = 3;
    fn evaluate<T: tether::graph::Real>(&self, x: &[&[T]], r: &mut [T]) {
        let (pose, point) = (x[0], x[1]);
        let d = [point[0] - pose[0], point[1] - pose[1], point[2] - pose[2]];
        let inverse = [-pose[3], -pose[4], -pose[5], pose[6]];
        let local = tether::graph::rotate(&inverse, d);
        for k in 0..3 {
            r[k] = local[k] - self.z[k];
        }
    }
}

#[test]
fn automatic_differentiation_covers_pose3() {
    use nalgebra::{Vector3, Vector6};
    use tether::geometry::SE3;
    use tether::graph::Measured;
    let info = nalgebra::Matrix3::identity();
    let f = Measured::new(
        PointInFrame {
            z: [0.5, -1.0, 2.0],
        },
        [Key(0), Key(1)],
        info.as_slice(),
    );
    for k in 0..20 {
        let a = k as f64 * 0.37;
        let pose = SE3::exp(&Vector6::new(
            a.sin(),
            2.0 * a.cos(),
            -a,
            1.3 * a.sin(),
            0.4 - a,
            2.0 * a.cos(),
        ));
        let vars = [
            Variable::Pose3(pose),
            Variable::Point3(Vector3::new(1.0 + a, -2.0, 0.5 * a)),
        ];
        let check = check_jacobians(&f, &vars).unwrap();
        assert!(check.passes(1e-7), "{check:?}");
        // The residual agrees with the library's own transform.
        let mut r = [0.0; 3];
        f.residual(&vars, &mut r).unwrap();
        let expected = pose.inverse().act(&Vector3::new(1.0 + a, -2.0, 0.5 * a))
            - Vector3::new(0.5, -1.0, 2.0);
        assert!((Vector3::from(r) - expected).norm() < 1e-12);
    }
}

/// An inertial-like residual, typed, over two `Pose3`, two velocities and two IMU biases: 30 tangent
/// coordinates, more than a [`tether::graph::Dual`] carries at once, so the factor is
/// differentiated in two seeded blocks; every column must match central differences.
#[test]
fn an_auto_differentiated_factor_over_thirty_tangent_coordinates_has_exact_jacobians() {
    use nalgebra::{UnitQuaternion, Vector3, Vector6};
    use tether::geometry::SE3;
    use tether::graph::{
        MAX_DERIVATIVES, Measured, Pose3Of, Real, TypedResidual, VectorOf, VectorValue,
    };

    struct Inertial {
        dt: f64,
    }
    impl TypedResidual for Inertial {
        type Variables = (SE3, SE3, VectorOf<3>, VectorOf<3>, VectorOf<6>, VectorOf<6>);
        const DIM: usize = 9;
        fn evaluate<T: Real>(
            &self,
            (pi, pj, vi, vj, bi, bj): (Pose3Of<T>, Pose3Of<T>, [T; 3], [T; 3], [T; 6], [T; 6]),
            r: &mut [T],
        ) {
            let dt = T::constant(self.dt);
            // Rᵢᵀ p through the conjugate quaternion.
            let qi = pi.rotation;
            let inverse = Pose3Of {
                translation: [T::constant(0.0); 3],
                rotation: [-qi[0], -qi[1], -qi[2], qi[3]],
            };
            let dp = [0, 1, 2].map(|k| pj.translation[k] - pi.translation[k] - vi[k] * dt);
            let dv = [0, 1, 2].map(|k| vj[k] - vi[k]);
            let (p, v) = (inverse.rotate(dp), inverse.rotate(dv));
            let spun = pj.rotate([bi[3], bi[4], bi[5]]);
            for k in 0..3 {
                r[k] = p[k] - bi[k] * dt * dt * 0.5;
                r[3 + k] = v[k] - bi[k] * dt;
                r[6 + k] = spun[k] - bj[3 + k] + (bj[k] - bi[k]) * bj[k].sin();
            }
        }
    }
    let keys: Vec<Key> = (0..6).map(Key).collect();
    let information: Vec<f64> = (0..81)
        .map(|i| if i % 10 == 0 { 2.0 } else { 0.0 })
        .collect();
    let factor = Measured::typed(Inertial { dt: 0.3 }, keys, &information);
    let pose = |a: f64| {
        let q = UnitQuaternion::from_euler_angles(0.3 * a, -0.7, 1.1 * a);
        Variable::Pose3(SE3::new(q, Vector3::new(a, 2.0 * a, -a)))
    };
    let vector = |c: &[f64]| Variable::Vector(VectorValue::new(c).unwrap());
    let bias = |a: f64| Vector6::from_fn(|k, _| a * (k as f64 - 2.5));
    let vars = [
        pose(0.4),
        pose(-1.2),
        vector(&[0.5, -0.1, 0.8]),
        vector(&[0.2, 0.9, -0.4]),
        vector(bias(0.1).as_slice()),
        vector(bias(-0.3).as_slice()),
    ];
    let coordinates: usize = vars.iter().map(Variable::dim).sum();
    assert_eq!(coordinates, 30);
    assert!(coordinates > MAX_DERIVATIVES);
    let check = check_jacobians(&factor, &vars).unwrap();
    assert!(
        check.passes(1e-7),
        "relative error {}",
        check.relative_error
    );
    // The second block (columns 16..30) is not left at zero.
    let column_norm = |c: usize| {
        check.analytic[c * 9..(c + 1) * 9]
            .iter()
            .map(|v| v.abs())
            .sum::<f64>()
    };
    assert!((MAX_DERIVATIVES..30).all(|c| column_norm(c) > 0.0));
    assert_eq!(factor.type_name(), "Inertial");
    // A velocity where the bias belongs: the kind is checked before any evaluation.
    let mut swapped = vars;
    swapped.swap(3, 4);
    let mut r = [0.0; 9];
    assert_eq!(
        factor.residual(&swapped, &mut r),
        Err(FactorError::WrongVariable {
            slot: 3,
            expected: VariableKind::Vector(3),
            found: VariableKind::Vector(6),
        })
    );
}
