//! Behaviour pins: the final chi2 (to 1e-9 relative) and the iteration counts that the solver
//! reaches on the shipped datasets and on ../shared/datasets. Refactors of the solver, the
//! factors or the graph must keep every row; a row changes only with a reason in the commit.
//! The shared rows skip with a message when the folder is absent.

use std::path::PathBuf;

use crate::common::{load, problem, relative_difference, shared_dataset};
use tether::factors::ResidualConvention;
use tether::solve::{Algorithm, Options, optimize};

/// Where a pinned file lives.
enum Source {
    Shipped(&'static str),
    Shared(&'static str),
}

struct Pin {
    file: Source,
    convention: ResidualConvention,
    algorithm: Algorithm,
    /// Grow the graph in stages of this many poses first (`--init incremental`).
    incremental: Option<usize>,
    final_chi2: f64,
    iterations: usize,
}

fn path_of(source: &Source) -> Option<PathBuf> {
    match source {
        Source::Shipped(rel) => Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)),
        Source::Shared(rel) => shared_dataset(rel),
    }
}

fn run(pin: &Pin) -> Option<(f64, usize)> {
    let path = path_of(&pin.file)?;
    let dataset = load(&path);
    let options = Options {
        algorithm: pin.algorithm,
        ..Options::default()
    };
    let mut p = problem(&dataset, pin.convention);
    if let Some(every) = pin.incremental {
        p.values =
            tether::pipeline::incremental_initialisation(&dataset, pin.convention, &options, every)
                .unwrap()
                .0;
    }
    let summary = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    Some((summary.final_chi2, summary.iterations))
}

fn check(pins: &[Pin]) {
    let mut failures = Vec::new();
    for pin in pins {
        let Some((chi2, iterations)) = run(pin) else {
            continue;
        };
        let name = match &pin.file {
            Source::Shipped(f) | Source::Shared(f) => f,
        };
        eprintln!(
            "{name} {:?} {:?}: chi2 {chi2:.12e}, {iterations} iterations",
            pin.convention, pin.algorithm
        );
        if relative_difference(chi2, pin.final_chi2) > 1e-9 || iterations != pin.iterations {
            failures.push(format!(
                "{name} {:?} {:?}: chi2 {chi2:.12e} in {iterations} iterations, pinned {:.12e} in {}",
                pin.convention, pin.algorithm, pin.final_chi2, pin.iterations
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

use Algorithm::{GaussNewton as Gn, LevenbergMarquardt as Lm};
use ResidualConvention::{G2o, Lie};

#[test]
fn shipped_datasets_keep_their_optima_and_iteration_counts() {
    check(&[
        Pin {
            file: Source::Shipped("datasets/manhattan1000.g2o"),
            convention: G2o,
            algorithm: Gn,
            incremental: None,
            final_chi2: 1.044429341919e3,
            iterations: 4,
        },
        Pin {
            file: Source::Shipped("datasets/manhattan1000.g2o"),
            convention: G2o,
            algorithm: Lm,
            incremental: None,
            final_chi2: 1.044429341919e3,
            iterations: 4,
        },
        Pin {
            file: Source::Shipped("datasets/sphere400.g2o"),
            convention: G2o,
            algorithm: Lm,
            incremental: None,
            final_chi2: 2.370992771119e3,
            iterations: 4,
        },
        Pin {
            file: Source::Shipped("datasets/sphere400.g2o"),
            convention: Lie,
            algorithm: Lm,
            incremental: None,
            final_chi2: 6.077905433905e3,
            iterations: 4,
        },
    ]);
}

#[test]
fn shared_datasets_keep_their_optima_and_iteration_counts() {
    let pin = |file, convention, algorithm, final_chi2, iterations| Pin {
        file: Source::Shared(file),
        convention,
        algorithm,
        incremental: None,
        final_chi2,
        iterations,
    };
    check(&[
        pin("se-sync/intel.g2o", G2o, Gn, 4.500469581257e1, 3),
        pin("se-sync/intel.g2o", G2o, Lm, 4.500469581257e1, 3),
        pin("g2o/manhattanOlson3500.g2o", G2o, Lm, 1.460766129236e2, 5),
        pin("carlone/input_M3500_g2o.g2o", G2o, Lm, 1.379129509366e2, 6),
        pin("se-sync/CSAIL.g2o", G2o, Lm, 4.055512885578e1, 3),
        pin("se-sync/sphere2500.g2o", G2o, Lm, 7.271496674403e2, 6),
        pin("se-sync/sphere2500.g2o", Lie, Lm, 1.351401925859e3, 6),
        pin("se-sync/city10000.g2o", G2o, Lm, 5.119851636383e2, 8),
        Pin {
            file: Source::Shared("isam/victoriaPark.txt"),
            convention: G2o,
            algorithm: Lm,
            incremental: Some(500),
            final_chi2: 6.184120625989e3,
            iterations: 4,
        },
    ]);
}
