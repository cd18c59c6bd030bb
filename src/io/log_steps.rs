//! A log on one timeline: the control records, held between their times (zero-order hold),
//! are cut at every sighting time, so that each step ends where its sightings were taken (the
//! same timeline as a pose graph is `pipeline::log_to_graph`).

use super::log::Log;
use crate::models::{RangeBearing, RangeBearingNoise, VelocityControl, VelocityNoiseDensity};

/// The velocity-noise densities used when neither the log nor the caller gives them: the
/// simulator's per-step noise at 10 Hz ([`VelocityNoiseDensity::from_per_step`], rounded).
pub const DEFAULT_MOTION_NOISE: VelocityNoiseDensity = VelocityNoiseDensity {
    alpha: [0.016, 0.003, 0.003, 0.016],
    floor: 0.006,
};

/// The range-bearing noise used when neither the log nor the caller gives it (the simulator's).
pub const DEFAULT_MEASUREMENT_NOISE: RangeBearingNoise = RangeBearingNoise {
    sigma_range: 0.1,
    sigma_bearing: 0.02,
};

/// One step of the timeline: the control over `(t − dt, t]`, then the sightings taken at `t`.
#[derive(Clone, Debug, PartialEq)]
pub struct LogStep {
    /// The time at the end of the step.
    pub t: f64,
    /// The control over the step.
    pub control: VelocityControl,
    /// `(landmark id if the log gives it, z)`.
    pub sightings: Vec<(Option<u64>, RangeBearing)>,
    /// Bearing-only sightings taken at `t`: `(landmark id, bearing)`.
    pub bearings: Vec<(Option<u64>, f64)>,
    /// The laser scan taken at `t` (its ranges), if any.
    pub scan: Option<Vec<f64>>,
}

/// The timeline of `log` from its first control: a step ends at each control record, at each
/// distinct sighting or scan time and, with `max_dt`, at the latest `max_dt` after the previous end.
/// Sightings at the first control's time form a first step of zero duration. After the last
/// control record its command is held until the last sighting.
pub fn log_steps(log: &Log, max_dt: Option<f64>) -> Vec<LogStep> {
    let controls = log.velocity_controls();
    let Some(first) = controls.first() else {
        return Vec::new();
    };
    let mut steps = Vec::new();
    let (mut t, mut c, mut s, mut b, mut l) = (first.t, 0, 0, 0, 0);
    loop {
        while c + 1 < controls.len() && controls[c + 1].t <= t {
            c += 1;
        }
        let next_control = controls.get(c + 1).map(|x| x.t);
        let next_reading = [
            log.sightings.get(s).map(|x| x.t),
            log.bearings.get(b).map(|x| x.t),
            log.scans.get(l).map(|x| x.t),
        ]
        .into_iter()
        .flatten()
        .reduce(f64::min);
        let mut end = match (next_control, next_reading) {
            (None, None) => break,
            (a, b) => a.unwrap_or(f64::INFINITY).min(b.unwrap_or(f64::INFINITY)),
        };
        if let Some(d) = max_dt {
            end = end.min(t + d);
        }
        let mut sightings = Vec::new();
        while let Some(x) = log.sightings.get(s).filter(|x| x.t <= end) {
            sightings.push((x.landmark, x.z));
            s += 1;
        }
        let mut bearings = Vec::new();
        while let Some(x) = log.bearings.get(b).filter(|x| x.t <= end) {
            bearings.push((x.landmark, x.bearing));
            b += 1;
        }
        let scan = log.scans.get(l).filter(|x| x.t <= end).map(|x| {
            l += 1;
            x.ranges.clone()
        });
        steps.push(LogStep {
            t: end,
            control: VelocityControl {
                v: controls[c].v,
                omega: controls[c].omega,
                dt: end - t,
            },
            sightings,
            bearings,
            scan,
        });
        t = end;
    }
    steps
}
