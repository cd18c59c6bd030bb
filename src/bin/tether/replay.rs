//! `tether replay`: stream a file pose by pose through the incremental smoother with the
//! protocol of `../shared/peers/gtsam_isam2.py`, timing every step.

use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;
use tether::factors::ResidualConvention;
use tether::incremental::{Smoother, SmootherOptions};
use tether::io::{self, Format, InformationPolicy};
use tether::pipeline;
use tether::pipeline::Replay;
use tether::solve::{Options, optimize};

use crate::{format_for, load};

/// Arguments of `tether replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    input: PathBuf,
    /// Relinearise a variable when its |δ|∞ exceeds this (ISAM2's relinearizeThreshold).
    #[arg(long, default_value_t = 0.1)]
    relinearize_threshold: f64,
    /// Check relinearisation every K updates (ISAM2's relinearizeSkip).
    #[arg(long, default_value_t = 10)]
    relinearize_skip: usize,
    /// Stop back-substitution where δ changes by less than this (0: always full).
    #[arg(long, default_value_t = 1e-4)]
    wildfire_threshold: f64,
    /// Extra relinearise-and-solve passes after the last step (ISAM2's extra update() calls).
    #[arg(long, default_value_t = 0)]
    extra_updates: usize,
    #[arg(long, value_enum, default_value_t = ResidualConvention::G2o)]
    residual: ResidualConvention,
    /// Write the per-step times and the summary as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write the final estimate here (the input's edges with the new vertex values).
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Skip the batch optimisation the final chi2 is compared against.
    #[arg(long)]
    no_batch: bool,
    #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
    information: InformationPolicy,
    /// The input's format when its content cannot tell (EDGE2 lines alone: TORO or iSAM).
    #[arg(long, value_enum)]
    format: Option<Format>,
    /// Gate each loop closure by its innovation against the joint marginal of its poses (this
    /// χ² probability, e.g. 0.9999) and admit it with DCS at the gate's bound; held-back
    /// closures are retested every 50 steps and at the end (`tether::pipeline::ClosureGate`).
    /// The final chi2 is then the admitted graph's, and the batch comparison is skipped.
    #[arg(long)]
    gate: Option<f64>,
}

/// What `--report` writes.
#[derive(Serialize)]
struct ReplayReport {
    file: String,
    steps: usize,
    mean_ms: f64,
    median_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    total_s: f64,
    final_chi2: f64,
    /// `--gate`: `Σ ρ(s)` of the admitted graph (DCS on the admitted closures).
    final_robust_cost: Option<f64>,
    batch_chi2: Option<f64>,
    warm_batch_chi2: Option<f64>,
    relinearize_threshold: f64,
    relinearize_skip: usize,
    variables_relinearized: usize,
    columns_refactored: usize,
    full_reorders: usize,
    tree_bytes: usize,
    factor_entries: usize,
    /// The process's peak resident memory, when the system reports it.
    max_rss_bytes: Option<u64>,
    /// `--gate`: what it decided.
    gate: Option<GateSummary>,
    step_ms: Vec<f64>,
}

/// What `--gate` decided, by file line.
#[derive(Serialize)]
struct GateSummary {
    probability: f64,
    admitted: usize,
    held_back_lines: Vec<usize>,
    readmitted: usize,
    tests: usize,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

/// Streams the file and prints the timing table.
pub fn run(args: &ReplayArgs) -> Result<(), String> {
    let input = args.input.as_path();
    let at = |e: &dyn std::fmt::Display| format!("{}: {e}", input.display());
    let (dataset, _) = load(input, args.information, args.format)?;
    let replay = Replay::new(&dataset, args.residual).map_err(|e| at(&e))?;
    let options = SmootherOptions {
        relinearize_threshold: args.relinearize_threshold,
        relinearize_skip: args.relinearize_skip,
        wildfire_threshold: args.wildfire_threshold,
        ..SmootherOptions::default()
    };
    let mut smoother = Smoother::new(options);
    let mut gate = match args.gate {
        Some(probability) => Some(
            pipeline::ClosureGate::new(pipeline::GateOptions {
                probability,
                ..Default::default()
            })
            .map_err(|e| format!("--gate: {e}"))?,
        ),
        None => None,
    };
    let streamed = stream(&replay, &mut smoother, gate.as_mut(), &at)?;
    let gate = match gate {
        Some(gate) => {
            let decided = gate
                .finish(&mut smoother)
                .map_err(|e| at(&format!("the gate's final retest: {e}")))?;
            Some(GateSummary {
                probability: args.gate.expect("a gate was asked for"),
                admitted: decided.admitted.len(),
                held_back_lines: decided
                    .held_back
                    .iter()
                    .map(|&e| dataset.edges[e].line)
                    .collect(),
                readmitted: decided.readmitted,
                tests: decided.tests,
            })
        }
        None => None,
    };
    let t0 = Instant::now();
    for k in 0..args.extra_updates {
        smoother
            .update(
                tether::graph::FactorGraph::new(),
                tether::graph::Values::new(),
                &[],
            )
            .map_err(|e| at(&format!("extra update {}: {e}", k + 1)))?;
    }
    let extra_s = t0.elapsed().as_secs_f64();
    let estimate = smoother.estimate();
    let problem = pipeline::build_problem(&dataset, args.residual).map_err(|e| at(&e))?;
    let final_chi2 = match gate {
        Some(_) => smoother.chi2(),
        None => problem.graph.chi2(&estimate),
    }
    .map_err(|e| at(&e))?;
    let final_robust_cost = match gate {
        Some(_) => Some(
            smoother
                .graph()
                .robust_cost(&estimate)
                .map_err(|e| at(&e))?,
        ),
        None => None,
    };
    let (batch_chi2, warm_batch_chi2) = match args.no_batch || gate.is_some() {
        true => (None, None),
        false => {
            let (cold, warm) = batch_optima(&problem, &estimate).map_err(|e| at(&e))?;
            (Some(cold), Some(warm))
        }
    };
    let step_ms = streamed.step_ms;
    let mut sorted = step_ms.clone();
    sorted.sort_unstable_by(f64::total_cmp);
    let total_s = step_ms.iter().sum::<f64>() / 1e3 + extra_s;
    let stats = smoother.tree_stats();
    let report = ReplayReport {
        file: input.display().to_string(),
        steps: step_ms.len(),
        mean_ms: step_ms.iter().sum::<f64>() / step_ms.len().max(1) as f64,
        median_ms: quantile(&sorted, 0.5),
        p99_ms: quantile(&sorted, 0.99),
        max_ms: sorted.last().copied().unwrap_or(0.0),
        total_s,
        final_chi2,
        final_robust_cost,
        batch_chi2,
        warm_batch_chi2,
        relinearize_threshold: args.relinearize_threshold,
        relinearize_skip: args.relinearize_skip,
        variables_relinearized: streamed.relinearized,
        columns_refactored: streamed.columns,
        full_reorders: streamed.full,
        tree_bytes: stats.bytes,
        factor_entries: stats.factor_entries,
        max_rss_bytes: crate::max_rss_bytes(),
        gate,
        step_ms,
    };
    say_replay(&report, &stats, &streamed.split, streamed.solved);
    if let Some(g) = &report.gate {
        say!(
            "gate {}: {} loop closures admitted ({} on a retest), {} held back, {} innovation tests",
            g.probability,
            g.admitted,
            g.readmitted,
            g.held_back_lines.len(),
            g.tests
        );
    }
    if let Some(path) = &args.report {
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
        say!("wrote {}", path.display());
    }
    if let Some(out) = &args.output {
        io::save(
            out,
            &dataset,
            Some(&estimate),
            format_for(out, dataset.format),
        )
        .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
        say!("wrote {}", out.display());
    }
    Ok(())
}

/// What streaming the file through the smoother measured.
struct Streamed {
    /// Each step's update (and reading of the newest pose), in milliseconds.
    step_ms: Vec<f64>,
    relinearized: usize,
    columns: usize,
    full: usize,
    solved: usize,
    split: tether::incremental::UpdateTiming,
}

/// Streams every step of `replay` into `smoother`, timing each update as the peer does (the
/// update plus reading the newest pose's estimate; with a `gate`, the step's odometry, then
/// its closures through the gate), with a progress line every tenth.
fn stream(
    replay: &Replay,
    smoother: &mut Smoother,
    mut gate: Option<&mut pipeline::ClosureGate>,
    at: &dyn Fn(&dyn std::fmt::Display) -> String,
) -> Result<Streamed, String> {
    let mut step_ms = Vec::with_capacity(replay.len());
    let (mut relinearized, mut columns, mut full, mut solved) = (0, 0, 0, 0);
    let mut split = tether::incremental::UpdateTiming::default();
    let progress_every = (replay.len() / 10).max(1);
    for n in 0..replay.len() {
        let pose = tether::graph::Key(replay.steps()[n].pose);
        let failed = |e: &dyn std::fmt::Display| at(&format!("step {n} (pose {}): {e}", pose.0));
        let (factors, values, closures) = match gate {
            Some(_) => {
                let parts = replay.step_parts(n, smoother).map_err(|e| failed(&e))?;
                (parts.factors, parts.values, parts.closures)
            }
            None => {
                let (factors, values) = replay.step(n, smoother).map_err(|e| failed(&e))?;
                (factors, values, Vec::new())
            }
        };
        // As the peer: the update plus reading the newest pose's estimate.
        let t0 = Instant::now();
        let report = smoother
            .update(factors, values, &[])
            .map_err(|e| failed(&e))?;
        if let Some(gate) = gate.as_deref_mut() {
            for (edge, closure) in closures {
                gate.offer(edge, closure);
            }
            gate.update(smoother).map_err(|e| failed(&e))?;
        }
        let _ = std::hint::black_box(smoother.value(pose));
        step_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        relinearized += report.variables_relinearized;
        solved += report.cliques_solved;
        split += &report.timing;
        columns += report.columns_refactored;
        full += usize::from(report.full_reorder);
        if (n + 1) % progress_every == 0 || n + 1 == replay.len() {
            let done = &step_ms[..];
            say!(
                "  step {:>7}/{}  mean {:.3} ms  last {:.3} ms",
                n + 1,
                replay.len(),
                done.iter().sum::<f64>() / done.len() as f64,
                done[done.len() - 1]
            );
        }
    }
    Ok(Streamed {
        step_ms,
        relinearized,
        columns,
        full,
        solved,
        split,
    })
}

/// The batch optimum's chi2 from the file's values (what `tether optimize` reaches) and from
/// the replay's `estimate` (the optimum of the basin the replay ended in).
fn batch_optima(
    problem: &pipeline::Problem,
    estimate: &tether::graph::Values,
) -> Result<(f64, f64), String> {
    let batch_from = |start: &tether::graph::Values| -> Result<f64, String> {
        let mut values = start.clone();
        optimize(
            &problem.graph,
            &mut values,
            &problem.fixed,
            &Options::default(),
        )
        .map_err(|e| e.to_string())?;
        problem.graph.chi2(&values).map_err(|e| e.to_string())
    };
    Ok((batch_from(&problem.values)?, batch_from(estimate)?))
}

/// The replay's summary lines: step times, final chi2 against the batch optima, the tree and
/// the time split.
fn say_replay(
    report: &ReplayReport,
    stats: &tether::incremental::TreeStats,
    split: &tether::incremental::UpdateTiming,
    solved: usize,
) {
    say!(
        "{}: {} steps  mean {:.3} ms  median {:.3} ms  p99 {:.3} ms  max {:.3} ms  total {:.3} s",
        report.file,
        report.steps,
        report.mean_ms,
        report.median_ms,
        report.p99_ms,
        report.max_ms,
        report.total_s
    );
    let final_chi2 = report.final_chi2;
    match (report.batch_chi2, report.warm_batch_chi2) {
        (Some(cold), Some(warm)) => say!(
            "final chi2 {:.10e}  batch {:.10e} from the file's values ({:+.4} %), {:.10e} from the replay's estimate ({:+.4} %)",
            final_chi2,
            cold,
            100.0 * (final_chi2 / cold - 1.0),
            warm,
            100.0 * (final_chi2 / warm - 1.0)
        ),
        _ => match report.final_robust_cost {
            Some(cost) => say!(
                "final chi2 {final_chi2:.10e} of the admitted graph, robust cost {cost:.10e} (DCS on the admitted closures)"
            ),
            None => say!("final chi2 {final_chi2:.10e}"),
        },
    }
    say!(
        "tree: {} cliques, {} entries of L, {:.1} MiB (process peak {:.1} MiB); {} variables relinearised, {} columns refactored, {} full reorders",
        stats.cliques,
        stats.factor_entries,
        stats.bytes as f64 / (1024.0 * 1024.0),
        report.max_rss_bytes.unwrap_or(0) as f64 / (1024.0 * 1024.0),
        report.variables_relinearized,
        report.columns_refactored,
        report.full_reorders
    );
    say!(
        "time split: relinearise {:.3} s, symbolic {:.3} s, factor {:.3} s, solve {:.3} s ({solved} cliques back-substituted)",
        split.relinearize.as_secs_f64(),
        split.symbolic.as_secs_f64(),
        split.factor.as_secs_f64(),
        split.solve.as_secs_f64()
    );
}
