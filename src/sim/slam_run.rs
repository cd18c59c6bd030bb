//! A seeded landmark-SLAM simulator: a world of point landmarks, a trajectory driven by
//! velocity commands, noisy motion, and range-bearing sightings within a maximum range and
//! field of view, with missed detections and clutter. Same configuration and seed give a
//! bit-identical run; the ground truth is recorded alongside.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::geometry::{SE2, wrap_angle};
use crate::models::{
    RangeBearing, RangeBearingNoise, VelocityControl, VelocityNoise, inverse_range_bearing,
    range_bearing, state_noise, velocity_motion,
};

/// Where the landmarks of a simulated world stand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum LandmarkLayout {
    /// Uniform in the trajectory's bounding box (plus a margin).
    Random,
    /// A regular grid over the same box.
    Grid,
    /// Two walls of landmarks along the path, like a corridor.
    Corridor,
    /// Pairs symmetric under a half turn about the box's centre (a pose and its image see the
    /// same; an even count is one short), plus one landmark without a twin two thirds of the
    /// way along the path that breaks the symmetry once seen: for multi-hypothesis
    /// localisation.
    Symmetric,
}

/// The path the robot drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum TrajectoryShape {
    /// Circles around one centre.
    Loop,
    /// Two tangent circles, driven alternately left and right.
    FigureEight,
    /// Parallel legs joined by U-turns, back and forth over a field.
    LawnMower,
}

/// Everything that defines a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Number of landmarks.
    pub landmarks: usize,
    /// Steps driven.
    pub steps: usize,
    /// The random seed: the same seed gives the same run.
    pub seed: u64,
    /// Where the landmarks stand.
    pub layout: LandmarkLayout,
    /// The path.
    pub trajectory: TrajectoryShape,
    /// Time step (s) and commanded forward speed (m/s).
    pub dt: f64,
    /// Commanded forward speed (m/s).
    pub speed: f64,
    /// Radius of the loop / figure-eight circles, and the lawn-mower's field size (m).
    pub size: f64,
    /// The sensor's range (m).
    pub max_range: f64,
    /// Full field of view (rad), centred on the heading.
    pub field_of_view: f64,
    /// Table 5.3's α noise of the executed commands.
    pub motion_noise: VelocityNoise,
    /// Standard deviation of an extra isotropic pose noise per step (m, m, rad); keeps the
    /// motion covariance `V M Vᵀ + σ² I` positive definite.
    pub motion_floor: f64,
    /// The range-bearing sensor's noise.
    pub measurement_noise: RangeBearingNoise,
    /// Probability that a landmark in view is detected.
    pub detection_probability: f64,
    /// Spurious sightings as a fraction of the real ones.
    pub clutter: f64,
    /// The robot carried away without odometry at one step (the kidnapped robot).
    #[serde(default)]
    pub kidnap: Option<Kidnap>,
}

/// A kidnapping: after the motion of `step` (so from the true pose `step` on), the robot is
/// moved by `offset` (world x, y and heading) and its odometry does not know.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Kidnap {
    /// The step after whose motion the robot is moved.
    pub step: usize,
    /// World x, y (m) and heading (rad) added to the true pose.
    pub offset: [f64; 3],
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            landmarks: 50,
            steps: 500,
            seed: 1,
            layout: LandmarkLayout::Random,
            trajectory: TrajectoryShape::Loop,
            dt: 0.1,
            speed: 1.0,
            size: 10.0,
            max_range: 6.0,
            field_of_view: std::f64::consts::PI,
            motion_noise: VelocityNoise {
                alpha: [0.05, 0.01, 0.01, 0.05],
            },
            motion_floor: 0.002,
            measurement_noise: RangeBearingNoise {
                sigma_range: 0.1,
                sigma_bearing: 0.02,
            },
            detection_probability: 1.0,
            clutter: 0.0,
            kidnap: None,
        }
    }
}

impl SimConfig {
    /// The motion covariance `R = V M Vᵀ + σ² I` of a command at a pose, as the estimators use it.
    pub fn motion_covariance(
        &self,
        pose: &Vector3<f64>,
        control: &VelocityControl,
    ) -> Matrix3<f64> {
        let (_, _, v) = velocity_motion(pose, control);
        state_noise(
            &v,
            &self.motion_noise.covariance(control),
            self.motion_floor,
        )
    }
}

/// One sighting: the measurement, and (ground truth, not for the estimator when correspondences
/// are unknown) the landmark that caused it, `None` for clutter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sighting {
    /// The landmark that caused it (`None` for clutter).
    pub landmark: Option<usize>,
    /// The range-bearing reading.
    pub z: RangeBearing,
}

/// What the robot knows after one step: the commanded control, then the sightings at the new pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// The commanded control.
    pub control: VelocityControl,
    /// The sightings at the new pose.
    pub sightings: Vec<Sighting>,
}

/// A simulated run with its ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimRun {
    /// The settings the run was drawn with.
    pub config: SimConfig,
    /// True landmark positions, indexed by landmark id.
    pub landmarks: Vec<[f64; 2]>,
    /// True poses `x₀ … x_T` (`x₀` is known to the estimators).
    pub true_poses: Vec<SE2>,
    /// The steps, one per control.
    pub steps: Vec<Step>,
}

impl SimRun {
    /// The initial guess the estimators start from: poses by dead reckoning from the known `x₀`
    /// with the commanded controls, and each landmark at its first sighting (inverse
    /// range-bearing model from the dead-reckoned pose), `None` for a landmark never seen.
    pub fn dead_reckoning(&self) -> (Vec<SE2>, Vec<Option<Vector2<f64>>>) {
        let mut poses = vec![self.true_poses[0]];
        let mut landmarks = vec![None; self.landmarks.len()];
        let mut x = self.true_poses[0].to_vector();
        for step in &self.steps {
            x = velocity_motion(&x, &step.control).0;
            poses.push(SE2::new(x.x, x.y, x.z));
            for s in &step.sightings {
                if let Some(slot) = s
                    .landmark
                    .and_then(|id| landmarks.get_mut(id))
                    .filter(|l| l.is_none())
                {
                    *slot = Some(inverse_range_bearing(&x, &s.z).0);
                }
            }
        }
        (poses, landmarks)
    }
}

/// The commanded `(v, ω)` at step `k`.
fn command(config: &SimConfig, k: usize) -> VelocityControl {
    let (v, dt, r) = (config.speed, config.dt, config.size);
    let t = k as f64 * dt;
    let omega = match config.trajectory {
        TrajectoryShape::Loop => v / r,
        TrajectoryShape::FigureEight => {
            let circle = std::f64::consts::TAU * r / v;
            if ((t / circle) as usize).is_multiple_of(2) {
                v / r
            } else {
                -v / r
            }
        }
        TrajectoryShape::LawnMower => {
            // Legs of length `size`, U-turns of radius w/2 with w = max_range (rows a sensor
            // range apart); four legs out, four back, repeating.
            let w = config.max_range.max(0.5);
            let (leg, turn) = (r / v, std::f64::consts::PI * w / 2.0 / v);
            let period = leg + turn;
            let n = (t / period) as usize;
            let in_leg = t - n as f64 * period < leg;
            let sign = if (n % 8) < 4 {
                if n.is_multiple_of(2) { 1.0 } else { -1.0 }
            } else if n.is_multiple_of(2) {
                -1.0
            } else {
                1.0
            };
            if in_leg { 0.0 } else { sign * 2.0 * v / w }
        }
    };
    VelocityControl { v, omega, dt }
}

fn landmarks(config: &SimConfig, path: &[SE2], rng: &mut StdRng) -> Vec<[f64; 2]> {
    let n = config.landmarks;
    let margin = config.max_range / 2.0;
    let (mut lo, mut hi) = (
        Vector2::repeat(f64::INFINITY),
        Vector2::repeat(f64::NEG_INFINITY),
    );
    for p in path {
        lo = lo.inf(&p.t);
        hi = hi.sup(&p.t);
    }
    lo -= Vector2::repeat(margin);
    hi += Vector2::repeat(margin);
    match config.layout {
        LandmarkLayout::Random => (0..n)
            .map(|_| [rng.random_range(lo.x..hi.x), rng.random_range(lo.y..hi.y)])
            .collect(),
        LandmarkLayout::Grid => {
            let side = (n as f64).sqrt().ceil() as usize;
            (0..n)
                .map(|k| {
                    let (i, j) = (k % side, k / side);
                    let f =
                        |a: f64, b: f64, idx: usize| a + (b - a) * (idx as f64 + 0.5) / side as f64;
                    [f(lo.x, hi.x, i), f(lo.y, hi.y, j)]
                })
                .collect()
        }
        LandmarkLayout::Symmetric => {
            let centre = (lo + hi) / 2.0;
            let mut world = Vec::with_capacity(n);
            for _ in 0..n.saturating_sub(1) / 2 {
                let m = Vector2::new(rng.random_range(lo.x..hi.x), rng.random_range(lo.y..hi.y));
                let image = 2.0 * centre - m;
                world.push([m.x, m.y]);
                world.push([image.x, image.y]);
            }
            if n > 0 {
                // The odd one out (an even count leaves one slot empty): beside the path two
                // thirds of the way along it.
                let p = path[2 * path.len() / 3];
                let m = p.t + Vector2::new(-p.theta.sin(), p.theta.cos()) * 1.0;
                world.push([m.x, m.y]);
            }
            world
        }
        LandmarkLayout::Corridor => {
            // Points evenly spread along the path, alternately left and right of it.
            let half_width = config.max_range / 3.0;
            (0..n)
                .map(|k| {
                    let p = path[(k * path.len()) / n.max(1)];
                    let side = if k % 2 == 0 { 1.0 } else { -1.0 };
                    let normal = Vector2::new(-p.theta.sin(), p.theta.cos()) * side * half_width;
                    let jitter =
                        Vector2::new(rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2));
                    let m = p.t + normal + jitter;
                    [m.x, m.y]
                })
                .collect()
        }
    }
}

/// Sightings closer than this are not reported (a range sensor's blind zone).
const MIN_RANGE: f64 = 0.1;

/// The pose a robot at `pose` reaches when it executes command `u`: the command perturbed by
/// the control noise `M(u)`, moved along its arc, displaced by `displacement` (a kidnapping),
/// then the floor noise `N(0, floor² I)` added.
pub(crate) fn execute_command(
    pose: &Vector3<f64>,
    u: &VelocityControl,
    noise: &VelocityNoise,
    floor: f64,
    displacement: Option<Vector3<f64>>,
    rng: &mut StdRng,
) -> Vector3<f64> {
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let m = noise.covariance(u);
    let actual = VelocityControl {
        v: u.v + m[(0, 0)].sqrt() * unit.sample(rng),
        omega: u.omega + m[(1, 1)].sqrt() * unit.sample(rng),
        dt: u.dt,
    };
    let (mut next, _, _) = velocity_motion(pose, &actual);
    if let Some(d) = displacement {
        next += d;
    }
    next + Vector3::new(
        floor * unit.sample(rng),
        floor * unit.sample(rng),
        floor * unit.sample(rng),
    )
}

/// Simulates a run.
pub fn simulate(config: &SimConfig) -> SimRun {
    let mut rng = StdRng::seed_from_u64(config.seed);
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    // True path: the command perturbed by the control noise, plus the floor noise.
    let mut true_poses = vec![SE2::identity()];
    let mut controls = Vec::with_capacity(config.steps);
    for k in 0..config.steps {
        let u = command(config, k);
        let kidnap = config.kidnap.filter(|c| c.step == k + 1);
        let next = execute_command(
            &true_poses[k].to_vector(),
            &u,
            &config.motion_noise,
            config.motion_floor,
            kidnap.map(|c| Vector3::from(c.offset)),
            &mut rng,
        );
        true_poses.push(SE2::new(next.x, next.y, next.z));
        controls.push(u);
    }
    let world = landmarks(config, &true_poses, &mut rng);
    let noise = config.measurement_noise;
    let mut steps = Vec::with_capacity(config.steps);
    for (k, u) in controls.into_iter().enumerate() {
        let x = true_poses[k + 1].to_vector();
        let mut sightings = Vec::new();
        for (id, m) in world.iter().enumerate() {
            let Some((z, _, _)) = range_bearing(&x, &Vector2::new(m[0], m[1])) else {
                continue;
            };
            if z.range > config.max_range || z.bearing.abs() > config.field_of_view / 2.0 {
                continue;
            }
            if rng.random::<f64>() >= config.detection_probability {
                continue;
            }
            let noisy = RangeBearing {
                range: z.range + noise.sigma_range * unit.sample(&mut rng),
                bearing: wrap_angle(z.bearing + noise.sigma_bearing * unit.sample(&mut rng)),
            };
            if noisy.range <= MIN_RANGE {
                continue; // a range sensor reports nothing this close
            }
            sightings.push(Sighting {
                landmark: Some(id),
                z: noisy,
            });
            if rng.random::<f64>() < config.clutter {
                let z = RangeBearing {
                    range: rng.random_range(0.0..config.max_range),
                    bearing: rng
                        .random_range(-config.field_of_view / 2.0..=config.field_of_view / 2.0),
                };
                sightings.push(Sighting { landmark: None, z });
            }
        }
        steps.push(Step {
            control: u,
            sightings,
        });
    }
    SimRun {
        config: config.clone(),
        landmarks: world,
        true_poses,
        steps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_run_and_sightings_respect_the_sensor() {
        for trajectory in [
            TrajectoryShape::Loop,
            TrajectoryShape::FigureEight,
            TrajectoryShape::LawnMower,
        ] {
            for layout in [
                LandmarkLayout::Random,
                LandmarkLayout::Grid,
                LandmarkLayout::Corridor,
            ] {
                let config = SimConfig {
                    trajectory,
                    layout,
                    steps: 300,
                    clutter: 0.1,
                    detection_probability: 0.9,
                    ..SimConfig::default()
                };
                let run = simulate(&config);
                assert_eq!(run, simulate(&config));
                assert_eq!(run.true_poses.len(), 301);
                assert_eq!(run.landmarks.len(), config.landmarks);
                let (real, clutter): (Vec<&Sighting>, Vec<&Sighting>) = run
                    .steps
                    .iter()
                    .flat_map(|s| &s.sightings)
                    .partition(|s| s.landmark.is_some());
                assert!(!real.is_empty(), "{trajectory:?} {layout:?} sees nothing");
                assert!(!clutter.is_empty());
                for s in run.steps.iter().flat_map(|s| &s.sightings) {
                    assert!(
                        s.z.range >= 0.0
                            && s.z.range <= config.max_range + 1.0
                            && s.z.bearing.abs() <= config.field_of_view / 2.0 + 0.2
                    );
                }
            }
        }
        let other = simulate(&SimConfig {
            seed: 2,
            ..SimConfig::default()
        });
        assert_ne!(other, simulate(&SimConfig::default()));
    }
}
