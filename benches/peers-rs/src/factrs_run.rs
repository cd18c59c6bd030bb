//! factrs: its own g2o reader (`load_g20`, information permuted to its rotation-first tangent,
//! a prior on one vertex) and its Gauss-Newton or Levenberg-Marquardt with default parameters.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use factrs::containers::Values;
use factrs::core::{GaussNewton, LevenMarquardt, SE2, SE3};
use factrs::optimizers::{BaseOptParams, LevenParams, OptObserver};
use factrs::traits::Optimizer;
use factrs::utils::{X, load_g20};

use crate::estimate::Pose;
use crate::{Algorithm, Run, vertex_ids};

/// Counts the optimiser's steps.
struct Steps(Arc<AtomicUsize>);

impl OptObserver for Steps {
    fn on_step(&self, _: &Values, _: i64) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
}

pub fn run(path: &str, algorithm: Algorithm) -> Result<Run, String> {
    let (graph, init) = load_g20(path);
    let steps = Arc::new(AtomicUsize::new(0));
    let start = std::time::Instant::now();
    let result = match algorithm {
        Algorithm::GaussNewton => {
            let mut opt = GaussNewton::new(BaseOptParams::default(), graph);
            opt.observers_mut().add(Steps(steps.clone()));
            opt.optimize(init)
        }
        Algorithm::LevenbergMarquardt => {
            let mut opt = LevenMarquardt::new(LevenParams::default(), graph);
            opt.observers_mut().add(Steps(steps.clone()));
            opt.optimize(init)
        }
    };
    let time_opt_s = start.elapsed().as_secs_f64();
    let (values, note) = match result {
        Ok(values) => (values, String::new()),
        Err(factrs::optimizers::OptError::MaxIterations(values)) => {
            (values, "stopped at its iteration limit".to_string())
        }
        Err(e) => return Err(format!("{e:?}")),
    };
    let poses = vertex_ids(path)?
        .into_iter()
        .filter_map(|id| {
            let key = X(id as u32);
            if let Some(p) = values.get::<_, SE2>(key) {
                return Some((
                    id,
                    Pose::Se2 {
                        x: p.x(),
                        y: p.y(),
                        theta: p.theta(),
                    },
                ));
            }
            let p = values.get::<_, SE3>(key)?;
            let (r, t) = (p.rot(), p.xyz());
            Some((
                id,
                Pose::Se3 {
                    t: [t[0], t[1], t[2]],
                    q: [r.x(), r.y(), r.z(), r.w()],
                },
            ))
        })
        .collect();
    Ok(Run {
        time_opt_s,
        iterations: Some(steps.load(Ordering::Relaxed)),
        poses,
        note,
    })
}
