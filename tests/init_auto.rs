//! `--init auto`: the policy's choices on files where the defaults used to fail, and that it
//! keeps a good guess.

mod common;

use common::shared_dataset;
use tether::factors::ResidualConvention;
use tether::init::Initialisation;
use tether::io::{self, LoadOptions};
use tether::pipeline::auto_initialisation;

fn choice(
    rel: &str,
    residual: ResidualConvention,
) -> Option<(tether::pipeline::AutoChoice, io::Problem)> {
    let path = shared_dataset(rel)?;
    let (dataset, report) = io::load(&path, &LoadOptions::default()).unwrap();
    let problem = io::build_problem(&dataset, residual).unwrap();
    Some((auto_initialisation(&dataset, &report, &problem), problem))
}

#[test]
fn a_poor_guess_is_replaced_by_the_chordal_start_and_reaches_the_optimum() {
    // MIT from the file's guess stops at chi2 770.66; the optimum is 41.16.
    let Some((c, mut p)) = choice("se-sync/MIT.g2o", ResidualConvention::G2o) else {
        return;
    };
    assert_eq!(c.chosen, Initialisation::Chordal, "{}", c.reason);
    p.values = c.values.unwrap();
    let summary = p.optimize(&tether::solve::Options::default()).unwrap();
    assert!(summary.final_chi2 <= 41.17, "{}", summary.final_chi2);
}

#[test]
fn a_good_guess_is_kept_and_a_landmark_graph_from_odometry_grows_incrementally() {
    if let Some((c, _)) = choice("g2o/intel.g2o", ResidualConvention::G2o) {
        assert_eq!(c.chosen, Initialisation::None, "{}", c.reason);
        assert!(c.reason.contains("good guess"), "{}", c.reason);
    }
    if let Some((c, _)) = choice("isam/victoriaPark.txt", ResidualConvention::G2o) {
        assert_eq!(c.chosen, Initialisation::Incremental, "{}", c.reason);
    }
}
