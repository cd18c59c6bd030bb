//! A variable type of the user's own: a range sensor's unknown constant bias as a
//! `Variable::Vector`, estimated jointly with the poses by an auto-differentiated factor.

use nalgebra::Matrix3;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::{
    AutoDiffResidual, FactorGraph, Key, Measured, Real, Values, Variable, VectorValue,
    check_jacobians,
};
use tether::solve::{Options, optimize};

/// `r = ‖beacon − t‖ + b − z`: a range to a known beacon, read with the bias `b`
/// (keys: the pose, the bias).
struct BiasedRange {
    beacon: [f64; 2],
    z: f64,
}

impl AutoDiffResidual for BiasedRange {
    const DIM: usize = 1;
    fn evaluate<T: Real>(&self, x: &[&[T]], r: &mut [T]) {
        let (dx, dy) = (
            x[0][0] * -1.0 + self.beacon[0],
            x[0][1] * -1.0 + self.beacon[1],
        );
        r[0] = (dx * dx + dy * dy).sqrt() + x[1][0] - self.z;
    }
}

const BIAS: Key = Key(1000);
const TRUE_BIAS: f64 = 0.25;
const SIGMA: f64 = 0.02;
const BEACONS: [[f64; 2]; 3] = [[5.0, 0.0], [-4.0, 3.0], [0.0, -6.0]];

/// 20 poses on a circle, exact odometry, biased noisy ranges to three beacons; the bias
/// variable inserted first (before any pose), starting at 0.
fn biased_range_problem(prior_on_first_pose: bool) -> (FactorGraph, Values, Vec<SE2>) {
    let truth: Vec<SE2> = (0..20)
        .map(|k| {
            let a = k as f64 * 0.3;
            SE2::new(
                3.0 * a.cos(),
                3.0 * a.sin(),
                a + std::f64::consts::FRAC_PI_2,
            )
        })
        .collect();
    let mut values = Values::new();
    values.insert(BIAS, Variable::Vector(VectorValue::new(&[0.0]).unwrap()));
    let mut graph = FactorGraph::new();
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let noise = Normal::new(0.0, SIGMA).unwrap();
    for (k, pose) in truth.iter().enumerate() {
        let key = Key(k as u64);
        values.insert(
            key,
            Variable::Pose2(SE2::new(pose.t.x + 0.1, pose.t.y, pose.theta)),
        );
        if k > 0 {
            let odometry = truth[k - 1].between(pose);
            graph
                .add(BetweenSE2::new(
                    Key(k as u64 - 1),
                    key,
                    odometry,
                    Matrix3::identity() * 1e4,
                    ResidualConvention::Lie,
                ))
                .unwrap();
        }
        for beacon in BEACONS {
            let range = ((beacon[0] - pose.t.x).powi(2) + (beacon[1] - pose.t.y).powi(2)).sqrt();
            let z = range + TRUE_BIAS + noise.sample(&mut rng);
            graph
                .add(Measured::new(
                    BiasedRange { beacon, z },
                    [key, BIAS],
                    &[1.0 / (SIGMA * SIGMA)],
                ))
                .unwrap();
        }
    }
    if prior_on_first_pose {
        graph
            .add(PriorSE2::new(
                Key(0),
                truth[0],
                Matrix3::identity() * 1e6,
                ResidualConvention::Lie,
            ))
            .unwrap();
    }
    (graph, values, truth)
}

#[test]
fn the_bias_factor_differentiates_through_the_vector_variable() {
    let f = Measured::new(
        BiasedRange {
            beacon: [5.0, 1.0],
            z: 4.0,
        },
        [Key(0), BIAS],
        &[1.0],
    );
    for k in 0..10 {
        let a = k as f64 * 0.7;
        let vars = [
            Variable::Pose2(SE2::new(a.cos(), -a, a)),
            Variable::Vector(VectorValue::new(&[0.1 * a]).unwrap()),
        ];
        let check = check_jacobians(&f, &vars).unwrap();
        assert!(check.passes(1e-7), "{check:?}");
        // ∂r/∂b = 1 exactly: the last column.
        assert_eq!(check.analytic[3], 1.0);
    }
}

#[test]
fn a_range_bias_is_estimated_with_the_poses_and_is_not_mistaken_for_the_gauge() {
    let (graph, mut values, truth) = biased_range_problem(true);
    let summary = optimize(&graph, &mut values, &[], &Options::default()).unwrap();
    assert!(summary.converged, "{summary}");
    // The prior anchors the poses: nothing is held, the bias least of all.
    assert!(summary.gauge_fixed.is_empty(), "{:?}", summary.gauge_fixed);
    let bias = values.get(BIAS).unwrap().as_vector().unwrap()[0];
    // 60 ranges of σ = 0.02: the bias is known to about σ/√60 ≈ 0.003.
    assert!((bias - TRUE_BIAS).abs() < 0.01, "bias {bias}");
    for (k, pose) in truth.iter().enumerate() {
        let estimate = values.get(Key(k as u64)).unwrap().as_pose2().unwrap();
        assert!(
            (estimate.t - pose.t).norm() < 0.05,
            "pose {k}: {estimate:?}"
        );
    }
    // The chi2 is that of the noise: 60 ranges, 21 unknowns, minus the exact odometry.
    assert!(summary.final_chi2 < 120.0, "chi2 {}", summary.final_chi2);
    let covariance =
        tether::solve::marginal_covariances(&graph, &values, &summary.fixed, &[BIAS]).unwrap();
    let sigma = covariance[0][(0, 0)].sqrt();
    assert!(sigma > 0.001 && sigma < 0.01, "σ_b {sigma}");
}

/// `r = b − b₀`: a prior on the bias (a unary factor that anchors no pose).
struct BiasPrior {
    b0: f64,
}

impl AutoDiffResidual for BiasPrior {
    const DIM: usize = 1;
    fn evaluate<T: Real>(&self, x: &[&[T]], r: &mut [T]) {
        r[0] = x[0][0] - self.b0;
    }
}

#[test]
fn a_prior_on_the_bias_does_not_anchor_the_poses_and_the_gauge_is_held_on_a_pose() {
    let (mut graph, mut values, _) = biased_range_problem(false);
    graph
        .add(Measured::new(BiasPrior { b0: 0.2 }, [BIAS], &[1.0]))
        .unwrap();
    let summary = optimize(&graph, &mut values, &[], &Options::default()).unwrap();
    // The bias was inserted first and has the component's only unary factor, which says
    // nothing about where the poses are: the automatic gauge still holds a pose.
    assert_eq!(summary.gauge_fixed, vec![Key(0)]);
    let bias = values.get(BIAS).unwrap().as_vector().unwrap()[0];
    assert!((bias - TRUE_BIAS).abs() < 0.05, "bias {bias}");
}

#[test]
fn a_vector_value_has_one_to_six_coordinates_in_code_and_in_json() {
    assert!(VectorValue::new(&[]).is_none());
    assert!(VectorValue::new(&[0.0; 7]).is_none());
    let v = Variable::Vector(VectorValue::new(&[1.0, -2.0, 0.5]).unwrap());
    let json = serde_json::to_string(&v).unwrap();
    assert_eq!(json, r#"{"Vector":[1.0,-2.0,0.5]}"#);
    assert_eq!(serde_json::from_str::<Variable>(&json).unwrap(), v);
    let error = serde_json::from_str::<Variable>(r#"{"Vector":[1,2,3,4,5,6,7]}"#).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("expected 1 to 6 coordinates, found 7"),
        "{error}"
    );
    let moved = v.retract(&[1.0, 1.0, 1.0]);
    assert_eq!(v.local(&moved).unwrap(), vec![1.0, 1.0, 1.0]);
}
