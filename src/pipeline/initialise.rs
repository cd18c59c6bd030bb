//! The initialisation step of the recipe: a loaded [`Problem`]'s values replaced by the
//! chosen initial guess, with `Auto` resolved per graph.

use thiserror::Error;

use super::Problem;
use super::{IncrementalError, IncrementalReport, auto_initialisation, incremental_initialisation};
use super::{chordal_start, with_initialised_poses};
use crate::dataset::{Dataset, LoadReport};
use crate::init::{InitError, Initialisation, chain_initialisation, odometry_initialisation};
use crate::solve::{Algorithm, Options};

/// The settings of [`initialise`] that only some initialisations use.
#[derive(Clone, Debug)]
pub struct InitialiseOptions {
    /// The step strategy of the incremental stages and of `auto`'s odometry trial.
    pub algorithm: Algorithm,
    /// Threads of `auto`'s odometry trial (a solve of the whole graph).
    pub threads: usize,
    /// Poses added between the incremental re-optimisations.
    pub incremental_every: usize,
    /// The loop closures may be false (GNC will run): `auto` then starts from the sequential
    /// odometry chain rather than a non-robust one (see [`auto_initialisation`]). A kernel on
    /// the loop closures implies it.
    pub suspect_closures: bool,
}

impl Default for InitialiseOptions {
    fn default() -> Self {
        InitialiseOptions {
            algorithm: Algorithm::LevenbergMarquardt,
            threads: Options::default().threads,
            incremental_every: 200,
            suspect_closures: false,
        }
    }
}

/// What [`initialise`] did.
#[derive(Clone, Debug)]
pub struct Initialised {
    /// The initialisation that ran (never `Auto`).
    pub chosen: Initialisation,
    /// Why `Auto` chose it, when it was asked to decide.
    pub auto_reason: Option<String>,
    /// The incremental stages, when they ran.
    pub incremental: Option<IncrementalReport>,
}

/// Why an initialisation failed.
#[derive(Debug, Error)]
pub enum InitialiseError {
    /// The chordal initialisation could not be computed.
    #[error(transparent)]
    Chordal(#[from] InitError),
    /// A stage of the incremental initialisation failed.
    #[error(transparent)]
    Incremental(#[from] IncrementalError),
}

/// Replaces `problem.values` by the initial guess `init` gives.
///
/// `None` keeps the file's values; `Odometry` and `Chordal` place the poses (and the 2D
/// landmarks the chordal solve places jointly) and move the other landmarks with their first
/// sightings; `Incremental` grows the graph in pose-id order; `Auto` decides by
/// [`auto_initialisation`] and reports its reason.
///
/// ```
/// use tether::init::Initialisation;
/// use tether::pipeline::{InitialiseOptions, initialise};
///
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
/// let (dataset, report) = tether::io::load(&path, &Default::default()).unwrap();
/// let mut problem = tether::pipeline::build_problem(&dataset, Default::default()).unwrap();
/// let done = initialise(&dataset, &report, &mut problem, Initialisation::Chordal,
///     &InitialiseOptions::default()).unwrap();
/// assert_eq!(done.chosen, Initialisation::Chordal);
/// ```
pub fn initialise(
    dataset: &Dataset,
    report: &LoadReport,
    problem: &mut Problem,
    init: Initialisation,
    options: &InitialiseOptions,
) -> Result<Initialised, InitialiseError> {
    let mut done = Initialised {
        chosen: init,
        auto_reason: None,
        incremental: None,
    };
    if init == Initialisation::Auto {
        let choice = auto_initialisation(dataset, report, problem, options);
        done.chosen = choice.chosen;
        done.auto_reason = Some(choice.reason);
        if let Some(values) = choice.values {
            problem.values = values;
            return Ok(done);
        }
    }
    match done.chosen {
        Initialisation::None | Initialisation::Auto => {}
        Initialisation::Odometry => {
            let solved =
                odometry_initialisation(&problem.relative_poses, &problem.values, &problem.fixed);
            problem.values = with_initialised_poses(dataset, &problem.values, &solved);
        }
        Initialisation::Chain => {
            let solved =
                chain_initialisation(&problem.relative_poses, &problem.values, &problem.fixed);
            problem.values = with_initialised_poses(dataset, &problem.values, &solved);
        }
        Initialisation::Chordal => problem.values = chordal_start(dataset, problem)?,
        Initialisation::Incremental => {
            let stage_options = Options {
                algorithm: options.algorithm,
                ..Options::default()
            };
            let (solved, stages) = incremental_initialisation(
                dataset,
                problem.convention,
                &stage_options,
                options.incremental_every,
            )?;
            for (key, value) in solved.iter() {
                problem.values.insert(key, *value);
            }
            done.incremental = Some(stages);
        }
    }
    Ok(done)
}
