//! Graduated non-convexity (truncated least squares and Geman-McClure) on pose graphs with
//! 10 % false loop closures, from the file's values: the estimate stays within 1 % of the
//! extent of the clean optimum, and the rejected set is scored against the planted outliers.

use std::collections::HashSet;

use crate::common::{
    corrupted_manhattan1000, load, problem, scratch_dir, shared_dataset, tether_ok,
};
use tether::factors::ResidualConvention;
use tether::graph::{Key, Values, Variable};
use tether::io::Dataset;
use tether::pipeline::{GncLoss, GncOptions, graduated_non_convexity};

fn position(v: &Variable) -> nalgebra::Vector3<f64> {
    match v {
        Variable::Pose2(p) => nalgebra::Vector3::new(p.t.x, p.t.y, 0.0),
        Variable::Pose3(p) => p.translation,
        _ => unreachable!("pose graphs"),
    }
}

/// Largest position difference after aligning the first pose's position, over the extent.
fn deviation(a: &Values, b: &Values, keys: &[Key]) -> f64 {
    let (oa, ob) = (
        position(a.get(keys[0]).unwrap()),
        position(b.get(keys[0]).unwrap()),
    );
    let mut lo = nalgebra::Vector3::repeat(f64::INFINITY);
    let mut hi = -lo;
    let mut worst: f64 = 0.0;
    for &k in keys {
        let (pa, pb) = (
            position(a.get(k).unwrap()) - oa,
            position(b.get(k).unwrap()) - ob,
        );
        lo = lo.inf(&pb);
        hi = hi.sup(&pb);
        worst = worst.max((pa - pb).norm());
    }
    worst / (hi - lo).norm()
}

/// GNC on `dataset` with 10 % false closures (seed 2) against the clean optimum: (deviation,
/// precision, recall).
fn run(dataset: &Dataset, loss: GncLoss) -> (f64, f64, f64) {
    let mut clean = problem(dataset, ResidualConvention::G2o);
    clean.optimize(&Default::default()).unwrap();
    let mut corrupted = dataset.clone();
    let real_edges = corrupted.edges.len();
    let added = tether::sim::add_false_loop_closures(&mut corrupted, 0.1, 2);
    let mut p = problem(&corrupted, ResidualConvention::G2o);
    let planted: HashSet<_> = p.edge_factors[real_edges..].iter().copied().collect();
    assert_eq!(planted.len(), added);
    let summary = graduated_non_convexity(
        &corrupted,
        &mut p,
        &GncOptions {
            loss,
            ..GncOptions::default()
        },
    )
    .unwrap();
    let rejected: HashSet<_> = summary.rejected.iter().copied().collect();
    let true_positives = rejected.intersection(&planted).count() as f64;
    let precision = true_positives / rejected.len().max(1) as f64;
    let recall = true_positives / planted.len() as f64;
    let keys: Vec<Key> = clean.values.keys().to_vec();
    let d = deviation(&p.values, &clean.values, &keys);
    eprintln!(
        "{loss:?}: {} iterations, {} rejected of {added} planted, precision {precision:.3}, recall {recall:.3}, deviation {d:.2e} of the extent",
        summary.iterations, summary.rejected_count
    );
    (d, precision, recall)
}

#[test]
fn gnc_rejects_false_closures_on_manhattan1000() {
    let dataset =
        load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o"));
    // Truncated least squares: every false closure rejected and few real ones; Geman-McClure
    // (whose inliers end with weights near ¼ at s ≈ c̄², below the ½ that counts as
    // rejected) rejects every false closure and more real ones, at the same accuracy.
    let (d, precision, recall) = run(&dataset, GncLoss::TruncatedLeastSquares);
    assert!(
        d < 0.01 && precision > 0.95 && recall > 0.99,
        "TLS: {d} {precision} {recall}"
    );
    let (d, _, recall) = run(&dataset, GncLoss::GemanMcClure);
    assert!(d < 0.01 && recall > 0.99, "Geman-McClure: {d} {recall}");
}

#[test]
#[ignore = "release-mode figures for the README: M3500 and sphere2500"]
fn gnc_on_m3500_and_sphere2500() {
    for file in ["se-sync/sphere2500.g2o", "g2o/manhattanOlson3500.g2o"] {
        let Some(path) = shared_dataset(file) else {
            return;
        };
        let dataset = load(&path);
        for loss in [GncLoss::TruncatedLeastSquares, GncLoss::GemanMcClure] {
            let (d, precision, recall) = run(&dataset, loss);
            eprintln!(
                "{file} {loss:?}: deviation {d:.2e}, precision {precision:.3}, recall {recall:.3}"
            );
            assert!(d < 0.01, "{file} {loss:?}: deviation {d}");
        }
    }
}

/// `--report` names the loop closures GNC rejected (`gnc_rejected`) and those a kernel
/// down-weighted (`down_weighted`), by file line: each set holds every planted closure. GNC
/// rejects few true ones; DCS at φ = 1 weighs 167 true closures of manhattan1000 below ½ too
/// (its residuals are large for the noise model: φ = 1 is narrow there).
#[test]
fn optimize_reports_the_rejected_and_down_weighted_closures_by_line() {
    let dir = scratch_dir("gnc-report");
    let (graph, _, real, added) = corrupted_manhattan1000(&dir, 0.1, 2);
    let planted: HashSet<u64> = load(&graph).edges[real..]
        .iter()
        .map(|e| e.line as u64)
        .collect();
    assert_eq!(planted.len(), added);
    let report = dir.join("report.json");
    for (method, key, at_most) in [
        (["--gnc", "tls"], "gnc_rejected", added + added / 10),
        (
            ["--robust", "loop-closures=dcs:1"],
            "down_weighted",
            added + 170,
        ),
    ] {
        let out = tether_ok(
            [
                "optimize",
                graph.to_str().unwrap(),
                "--report",
                report.to_str().unwrap(),
            ]
            .into_iter()
            .chain(method),
        );
        if key == "gnc_rejected" {
            assert!(String::from_utf8_lossy(&out.stdout).contains("gnc: TruncatedLeastSquares"));
        }
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        let rejected: HashSet<u64> = json[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key} in the report"))
            .iter()
            .map(|e| e["line"].as_u64().unwrap())
            .collect();
        assert!(
            planted.is_subset(&rejected),
            "{key}: {} of {added} planted",
            planted.intersection(&rejected).count()
        );
        assert!(rejected.len() <= at_most, "{key}: {}", rejected.len());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn gnc_without_loop_closures_is_the_plain_solve_and_says_so() {
    let mut dataset =
        load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o"));
    dataset.edges.retain(|e| e.from.abs_diff(e.to) == 1);
    let mut plain = problem(&dataset, ResidualConvention::G2o);
    plain.optimize(&Default::default()).unwrap();
    let mut p = problem(&dataset, ResidualConvention::G2o);
    let summary = graduated_non_convexity(&dataset, &mut p, &GncOptions::default()).unwrap();
    assert_eq!(
        (summary.closures, summary.iterations, summary.rejected_count),
        (0, 0, 0)
    );
    let keys: Vec<Key> = plain.values.keys().to_vec();
    assert!(deviation(&p.values, &plain.values, &keys) < 1e-9);
    // The CLI says it ran the plain solve.
    let dir = scratch_dir("gnc-chain");
    let graph = dir.join("chain.g2o");
    tether::io::save(&graph, &dataset, None, tether::io::Format::G2o).unwrap();
    let out = tether_ok([
        "optimize",
        graph.to_str().unwrap(),
        "--gnc",
        "tls",
        "--robust",
        "loop-closures=dcs:1",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("gnc: the graph has no loop closures to weigh"),
        "{stdout}"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--robust loop-closures=") && stderr.contains("the kernel is on no factor"),
        "{stderr}"
    );
    // `tether corrupt` takes a fraction of the edges in [0, 1).
    for bad in ["1", "1.5", "-0.1", "NaN"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_tether"))
            .args(["corrupt", graph.to_str().unwrap()])
            .arg(dir.join("out.g2o"))
            .arg(format!("--outliers={bad}"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "--outliers {bad} accepted");
        assert!(
            String::from_utf8_lossy(&out.stderr)
                .contains("expected a fraction of the edges in [0, 1)"),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(!dir.join("out.g2o").exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
