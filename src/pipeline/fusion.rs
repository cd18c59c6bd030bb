//! Inertial fusion: IMU samples and GPS fixes, in time order, become keyframes in the
//! incremental smoother — the recipe of GTSAM's `IMUKittiExampleGPS` (ISAM2 +
//! `CombinedImuFactor` + `GPSFactor`) as a library type.
//!
//! Keyframe `k` is three variables, `x k` (the `Pose3`), `v k` (the velocity) and `b k` (the
//! bias). A keyframe is made at each GPS fix (with a [`GpsFactor`] on it) and, between fixes,
//! whenever [`FusionOptions::keyframe_interval`] has passed; consecutive keyframes are tied by
//! a [`CombinedImuFactor`] over the samples between them. A sample holds from its time to the
//! next sample's (zero-order hold), and is split where a keyframe falls inside it. The new
//! keyframe starts at the preintegration's prediction from the previous one's estimate, and
//! the next preintegration at the newest bias estimate.
//!
//! ```
//! use tether::pipeline::{FusionOptions, InertialFusion};
//! use tether::sim::{InertialRunConfig, simulate_inertial_run};
//!
//! let run = simulate_inertial_run(&InertialRunConfig { duration: 10.0, ..Default::default() });
//! let start = run.truth[0];
//! let mut fusion = InertialFusion::new(
//!     run.config.imu, start.state, start.bias, start.t, FusionOptions::default(),
//! ).unwrap();
//! fusion.fuse(&run.imu, &run.gps).unwrap();
//! let last = *fusion.keyframes().last().unwrap();
//! let truth = run.truth.iter().find(|s| s.t == last.t).unwrap();
//! assert!((last.state.pose.translation - truth.state.pose.translation).norm() < 1.0);
//! ```

use nalgebra::{Matrix6, Vector3};
use thiserror::Error;

use crate::factors::inertial::{
    CombinedImuFactor, ImuBias, ImuError, ImuParams, ImuSample, NavState, PreintegratedImu,
    velocity_variable,
};
use crate::factors::{GpsFactor, GpsFix, PriorSE3, ResidualConvention, VectorPrior};
use crate::graph::{FactorGraph, GraphError, Key, Values, Variable, diagonal_information};
use crate::incremental::{Smoother, SmootherError, SmootherOptions, UpdateReport};

/// Why a sample or a fix was refused (the fusion is left as it was).
#[derive(Debug, Error)]
pub enum FusionError {
    /// A sample or fix earlier than what was already fused.
    #[error("{what} at t = {t} s comes before t = {previous} s, already fused")]
    OutOfOrder {
        /// `"IMU sample"` or `"GPS fix"`.
        what: &'static str,
        /// Its time.
        t: f64,
        /// The latest time fused.
        previous: f64,
    },
    /// Two samples further apart than [`FusionOptions::max_imu_gap`].
    #[error("no IMU sample for {gap} s before t = {t} s (the limit is {limit} s)")]
    Gap {
        /// The later sample's (or fix's) time.
        t: f64,
        /// The time without samples.
        gap: f64,
        /// The limit.
        limit: f64,
    },
    /// A fix or sample after the start but before any IMU sample.
    #[error("t = {t} s: no IMU sample since the start to integrate")]
    NoSamples {
        /// The time.
        t: f64,
    },
    /// A GPS fix with a standard deviation that is not positive.
    #[error("GPS fix at t = {t} s: its standard deviation {sigma} is not positive")]
    BadFix {
        /// Its time.
        t: f64,
        /// The σ given.
        sigma: f64,
    },
    /// An option out of its range.
    #[error("invalid fusion options: {0}")]
    InvalidOptions(String),
    /// The IMU parameters or a sample were refused by the preintegration.
    #[error(transparent)]
    Imu(#[from] ImuError),
    /// A factor was refused by the graph.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// The smoother refused the update.
    #[error(transparent)]
    Smoother(#[from] SmootherError),
}

/// How keyframes are made and the first one anchored.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FusionOptions {
    /// Without a GPS fix, a keyframe every this many seconds.
    pub keyframe_interval: f64,
    /// The first pose's prior standard deviations: rotation (rad) and position (m).
    pub prior_rotation_sigma: f64,
    /// See [`FusionOptions::prior_rotation_sigma`].
    pub prior_position_sigma: f64,
    /// The first velocity's prior standard deviation (m/s).
    pub prior_velocity_sigma: f64,
    /// The first bias's prior standard deviations: accelerometer (m/s²) and gyro (rad/s).
    pub prior_accel_bias_sigma: f64,
    /// See [`FusionOptions::prior_accel_bias_sigma`].
    pub prior_gyro_bias_sigma: f64,
    /// The GPS antenna on the body (m, body frame).
    pub lever_arm: Vector3<f64>,
    /// The longest time between two IMU samples (s); a longer gap is an error.
    pub max_imu_gap: f64,
    /// The smoother's settings.
    pub smoother: SmootherOptions,
}

impl FusionOptions {
    /// `Err` unless the interval, the gap limit and the prior σs are positive and finite, and
    /// the gap limit below the interval (so that one sample makes at most one keyframe).
    pub fn validate(&self) -> Result<(), FusionError> {
        let positive = [
            ("keyframe_interval", self.keyframe_interval),
            ("max_imu_gap", self.max_imu_gap),
            ("prior_rotation_sigma", self.prior_rotation_sigma),
            ("prior_position_sigma", self.prior_position_sigma),
            ("prior_velocity_sigma", self.prior_velocity_sigma),
            ("prior_accel_bias_sigma", self.prior_accel_bias_sigma),
            ("prior_gyro_bias_sigma", self.prior_gyro_bias_sigma),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(FusionError::InvalidOptions(format!(
                    "{name} is {v}, expected a positive number"
                )));
            }
        }
        if self.max_imu_gap >= self.keyframe_interval {
            return Err(FusionError::InvalidOptions(format!(
                "max_imu_gap ({} s) must be below keyframe_interval ({} s)",
                self.max_imu_gap, self.keyframe_interval
            )));
        }
        Ok(())
    }
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            keyframe_interval: 1.0,
            prior_rotation_sigma: 0.01,
            prior_position_sigma: 0.1,
            prior_velocity_sigma: 0.1,
            prior_accel_bias_sigma: 0.1,
            prior_gyro_bias_sigma: 5e-3,
            lever_arm: Vector3::new(0.2, 0.0, 1.0),
            max_imu_gap: 0.5,
            // An IMU factor is stiff (a rotation 1e-2 rad off moves the predicted position by
            // g Δt² 1e-2): ISAM2's 0.1 every 10 updates ends 13 % above the batch optimum on a
            // simulated run, this within 0.03 % (benches/inertial/run.sh; 1e-3 and a full
            // back-substitution: 0.001 %, at 3–5× the time).
            smoother: SmootherOptions {
                relinearize_threshold: 1e-2,
                relinearize_skip: 1,
                wildfire_threshold: 1e-4,
                extra_iterations: 1,
                ..SmootherOptions::default()
            },
        }
    }
}

/// A keyframe's estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyframeEstimate {
    /// Its time (s).
    pub t: f64,
    /// Pose and velocity.
    pub state: NavState,
    /// The IMU bias.
    pub bias: ImuBias,
}

/// What the smoother's updates did, summed over the run.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct FusionStats {
    /// Smoother updates (one per keyframe, one per fix on an existing keyframe).
    pub updates: usize,
    /// Variables whose linearisation point moved.
    pub variables_relinearized: usize,
    /// Variables re-eliminated.
    pub variables_reeliminated: usize,
    /// Scalar columns of `L` refactored.
    pub columns_refactored: usize,
    /// Full reorders.
    pub full_reorders: usize,
    /// Time in the smoother's updates (s).
    pub smoother_seconds: f64,
    /// The longest update (s).
    pub longest_update_seconds: f64,
}

impl FusionStats {
    fn add(&mut self, report: &UpdateReport, seconds: f64) {
        self.updates += 1;
        self.variables_relinearized += report.variables_relinearized;
        self.variables_reeliminated += report.variables_reeliminated;
        self.columns_refactored += report.columns_refactored;
        self.full_reorders += usize::from(report.full_reorder);
        self.smoother_seconds += seconds;
        self.longest_update_seconds = self.longest_update_seconds.max(seconds);
    }
}

/// The keys of keyframe `k`: pose `x k`, velocity `v k`, bias `b k`.
pub fn keyframe_keys(k: u64) -> [Key; 3] {
    ['x', 'v', 'b'].map(|c| Key::symbol(c, k).expect("letters and indices in range"))
}

/// IMU and GPS into the incremental smoother (module docs).
pub struct InertialFusion {
    params: ImuParams,
    options: FusionOptions,
    smoother: Smoother,
    preintegrated: PreintegratedImu,
    /// Keyframe times.
    times: Vec<f64>,
    /// Time integrated up to.
    cursor: f64,
    /// The sample holding at `cursor` (accel, gyro) and its time.
    held: Option<(f64, Vector3<f64>, Vector3<f64>)>,
    stats: FusionStats,
}

impl InertialFusion {
    /// Keyframe 0 at time `t0` at `start` and `bias`, anchored by priors of the options'
    /// standard deviations.
    pub fn new(
        params: ImuParams,
        start: NavState,
        bias: ImuBias,
        t0: f64,
        options: FusionOptions,
    ) -> Result<Self, FusionError> {
        options.validate()?;
        let preintegrated = PreintegratedImu::new(params, bias)?;
        let [x, v, b] = keyframe_keys(0);
        let mut factors = FactorGraph::new();
        let (sr, sp) = (options.prior_rotation_sigma, options.prior_position_sigma);
        // `[ρ, φ]`: position, then rotation.
        let pose_information =
            Matrix6::from_column_slice(&diagonal_information(&[sp, sp, sp, sr, sr, sr]));
        factors.add(PriorSE3::new(
            x,
            start.pose,
            pose_information,
            ResidualConvention::Lie,
        ))?;
        let sv = options.prior_velocity_sigma;
        factors.add(VectorPrior::with_sigmas(
            v,
            start.velocity.as_slice(),
            &[sv; 3],
        ))?;
        let (sa, sg) = (
            options.prior_accel_bias_sigma,
            options.prior_gyro_bias_sigma,
        );
        factors.add(VectorPrior::with_sigmas(
            b,
            bias.to_vector().as_slice(),
            &[sa, sa, sa, sg, sg, sg],
        ))?;
        let mut values = Values::new();
        values.insert(x, Variable::Pose3(start.pose));
        values.insert(v, velocity_variable(&start.velocity));
        values.insert(b, bias.variable());
        let mut smoother = Smoother::new(options.smoother);
        smoother.update(factors, values, &[])?;
        Ok(Self {
            params,
            options,
            smoother,
            preintegrated,
            times: vec![t0],
            cursor: t0,
            held: None,
            stats: FusionStats::default(),
        })
    }

    /// Every sample and fix, merged in time order (a fix at a sample's time after the
    /// sample's predecessor was integrated up to it).
    pub fn fuse(&mut self, imu: &[ImuSample], gps: &[GpsFix]) -> Result<(), FusionError> {
        let mut fixes = gps.iter().peekable();
        for sample in imu {
            while let Some(fix) = fixes.next_if(|f| f.t <= sample.t) {
                self.gps(fix)?;
            }
            self.imu(sample)?;
        }
        for fix in fixes {
            self.gps(fix)?;
        }
        Ok(())
    }

    /// Adds a sample: the one held so far is integrated up to `sample.t` (with keyframes
    /// where the interval falls), then `sample` holds. The first sample may come before the
    /// start: it holds from the start.
    pub fn imu(&mut self, sample: &ImuSample) -> Result<(), FusionError> {
        if self
            .held
            .is_some_and(|(t, ..)| sample.t <= t || sample.t < self.cursor)
        {
            return Err(FusionError::OutOfOrder {
                what: "IMU sample",
                t: sample.t,
                previous: self.cursor,
            });
        }
        if !(sample
            .accel
            .iter()
            .chain(sample.gyro.iter())
            .all(|v| v.is_finite()))
        {
            return Err(ImuError::NonFinite {
                sample: self.preintegrated.samples(),
                what: if sample.accel.iter().all(|v| v.is_finite()) {
                    "angular rate"
                } else {
                    "acceleration"
                },
            }
            .into());
        }
        self.transaction(|f| f.advance_to(sample.t))?;
        self.held = Some((sample.t, sample.accel, sample.gyro));
        Ok(())
    }

    /// Runs `step`; on an error, the preintegration and the cursor as they were (the
    /// smoother refuses a bad update whole, and the options allow one keyframe per step).
    fn transaction<T>(
        &mut self,
        step: impl FnOnce(&mut Self) -> Result<T, FusionError>,
    ) -> Result<T, FusionError> {
        let (preintegrated, cursor) = (self.preintegrated.clone(), self.cursor);
        let result = step(self);
        if result.is_err() {
            (self.preintegrated, self.cursor) = (preintegrated, cursor);
        }
        result
    }

    /// Adds a fix: the held sample is integrated up to `fix.t` and a keyframe made there with
    /// the fix's factor (on the last keyframe, if it is at that time).
    pub fn gps(&mut self, fix: &GpsFix) -> Result<Option<UpdateReport>, FusionError> {
        if !(fix.sigma.is_finite() && fix.sigma > 0.0) {
            return Err(FusionError::BadFix {
                t: fix.t,
                sigma: fix.sigma,
            });
        }
        if fix.t < self.cursor {
            return Err(FusionError::OutOfOrder {
                what: "GPS fix",
                t: fix.t,
                previous: self.cursor,
            });
        }
        let last = *self.times.last().expect("keyframe 0");
        if fix.t == last {
            let k = self.times.len() as u64 - 1;
            let mut factors = FactorGraph::new();
            factors.add(self.gps_factor(k, fix))?;
            return self.update(factors, Values::new()).map(Some);
        }
        self.transaction(|f| {
            f.advance_to(fix.t)?;
            f.keyframe(Some(fix)).map(Some)
        })
    }

    fn gps_factor(&self, k: u64, fix: &GpsFix) -> GpsFactor {
        GpsFactor::isotropic(
            keyframe_keys(k)[0],
            fix.position,
            self.options.lever_arm,
            fix.sigma,
        )
    }

    /// Integrates the held sample up to `t`, with keyframes at the interval's boundaries.
    fn advance_to(&mut self, t: f64) -> Result<(), FusionError> {
        if t <= self.cursor {
            return Ok(());
        }
        let Some((since, accel, gyro)) = self.held else {
            return Err(FusionError::NoSamples { t });
        };
        if t - since > self.options.max_imu_gap {
            return Err(FusionError::Gap {
                t,
                gap: t - since,
                limit: self.options.max_imu_gap,
            });
        }
        loop {
            let boundary = self.times.last().expect("keyframe 0") + self.options.keyframe_interval;
            let until = t.min(boundary);
            if until > self.cursor {
                self.preintegrated
                    .integrate(&accel, &gyro, until - self.cursor)?;
                self.cursor = until;
            }
            // A keyframe due at `t` itself waits for the caller (a fix there makes it).
            if boundary >= t {
                return Ok(());
            }
            self.keyframe(None)?;
        }
    }

    /// A keyframe at the cursor: the IMU factor from the previous one, the fix's factor, the
    /// prediction as its start.
    fn keyframe(&mut self, fix: Option<&GpsFix>) -> Result<UpdateReport, FusionError> {
        let previous = self.times.len() as u64 - 1;
        let [xi, vi, bi] = keyframe_keys(previous);
        let [xj, vj, bj] = keyframe_keys(previous + 1);
        let last = self.estimate_of(previous);
        let predicted = self.preintegrated.predict(&last.state, &last.bias);
        let mut factors = FactorGraph::new();
        factors.add(CombinedImuFactor::new(
            [xi, vi, xj, vj, bi, bj],
            self.preintegrated.clone(),
        )?)?;
        if let Some(fix) = fix {
            factors.add(self.gps_factor(previous + 1, fix))?;
        }
        let mut values = Values::new();
        values.insert(xj, Variable::Pose3(predicted.pose));
        values.insert(vj, velocity_variable(&predicted.velocity));
        values.insert(bj, last.bias.variable());
        let report = self.update(factors, values)?;
        self.times.push(self.cursor);
        let newest = self.estimate_of(previous + 1).bias;
        self.preintegrated = PreintegratedImu::new(self.params, newest)?;
        Ok(report)
    }

    /// One smoother update, counted.
    fn update(
        &mut self,
        factors: FactorGraph,
        values: Values,
    ) -> Result<UpdateReport, FusionError> {
        let clock = std::time::Instant::now();
        let report = self.smoother.update(factors, values, &[])?;
        self.stats.add(&report, clock.elapsed().as_secs_f64());
        Ok(report)
    }

    /// What the smoother's updates did so far.
    pub fn stats(&self) -> &FusionStats {
        &self.stats
    }

    /// Keyframe `k`'s current estimate.
    fn estimate_of(&self, k: u64) -> KeyframeEstimate {
        let [x, v, b] = keyframe_keys(k);
        let value = |key| self.smoother.value(key).expect("a keyframe's variable");
        let vector = |key| value(key).as_vector().expect("a vector variable").to_vec();
        KeyframeEstimate {
            t: self.times[k as usize],
            state: NavState::new(
                *value(x).as_pose3().expect("a Pose3"),
                Vector3::from_column_slice(&vector(v)),
            ),
            bias: ImuBias::from_slice(&vector(b)),
        }
    }

    /// Every keyframe's current estimate, in time order.
    pub fn keyframes(&self) -> Vec<KeyframeEstimate> {
        (0..self.times.len() as u64)
            .map(|k| self.estimate_of(k))
            .collect()
    }

    /// The smoother (its graph, marginals and options).
    pub fn smoother(&self) -> &Smoother {
        &self.smoother
    }

    /// The smoother, to change its options or run a final pass.
    pub fn smoother_mut(&mut self) -> &mut Smoother {
        &mut self.smoother
    }
}
