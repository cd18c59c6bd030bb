//! `tether calibrate`: the noise models fitted from a log's ground truth, printed as the log
//! header lines that set them.

use std::path::PathBuf;

use serde::Serialize;

use tether::calibrate::{MotionFit, SensorFit, calibrate_motion, calibrate_sensor};
use tether::io;

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// A tether log with `truth` records (and `landmark` records for the sensor).
    input: PathBuf,
    /// The length of the dead-reckoning windows for the motion noise (s).
    #[arg(long, default_value_t = 1.0)]
    window: f64,
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(Serialize)]
struct CalibrateReport {
    input: String,
    sensor: Option<SensorFit>,
    motion: Option<MotionFit>,
}

pub fn run(args: &CalibrateArgs) -> Result<(), String> {
    if !(args.window.is_finite() && args.window > 0.0) {
        return Err(format!(
            "--window: expected a positive number of seconds, found {}",
            args.window
        ));
    }
    let log = io::load_log(&args.input).map_err(|e| e.to_string())?;
    let name = args.input.display();
    let sensor = match calibrate_sensor(&log) {
        Ok(fit) => {
            say!(
                "noise range-bearing {:.6} {:.6}",
                fit.sigma_range,
                fit.sigma_bearing
            );
            say!(
                "#   from {} sightings at the true poses: bias {:+.4} m, {:+.5} rad; {:.1} % inside the 95 % bound (95 % if Gaussian)",
                fit.sightings,
                fit.range_bias,
                fit.bearing_bias,
                100.0 * fit.inside_95
            );
            Some(fit)
        }
        Err(e) => {
            eprintln!("warning: {name}: sensor noise not fitted: {e}");
            None
        }
    };
    let motion = match calibrate_motion(&log, args.window) {
        Ok(fit) => {
            let a = fit.noise.alpha;
            say!(
                "noise velocity {:.6} {:.6} {:.6} {:.6} {:.6}",
                a[0],
                a[1],
                a[2],
                a[3],
                fit.noise.floor
            );
            say!(
                "#   from {} windows of {} s: average NEES {:.3} under the fit (95 % band [{:.3}, {:.3}])",
                fit.windows,
                fit.window_s,
                fit.average_nees,
                fit.nees_band.0,
                fit.nees_band.1
            );
            Some(fit)
        }
        Err(e) => {
            eprintln!("warning: {name}: motion noise not fitted: {e}");
            None
        }
    };
    if sensor.is_none() && motion.is_none() {
        return Err(format!("{name}: nothing to calibrate"));
    }
    if let Some(path) = &args.report {
        let report = CalibrateReport {
            input: name.to_string(),
            sensor,
            motion,
        };
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    Ok(())
}
