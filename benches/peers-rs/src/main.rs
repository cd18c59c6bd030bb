//! Runs one Rust pose-graph crate on one g2o file and prints one JSON line (the fields of
//! `../shared/peers`' lines: lib, algo, file, iterations, time_opt_s), writing its estimate as
//! g2o vertices for `objectives.py`.
//!
//! usage: tether-peers-rs FILE --crate factrs|apex-solver|tiny-solver [--algo gn|lm]
//!        [--repeat N] [--estimate OUT.g2o]
//!
//! `time_opt_s` is the optimiser's call alone (reading and building the problem excluded), the
//! best of `--repeat` runs, each on a freshly built problem.

mod apex_run;
mod estimate;
mod factrs_run;
mod tiny_run;

use std::panic::AssertUnwindSafe;

#[derive(Clone, Copy)]
pub enum Algorithm {
    GaussNewton,
    LevenbergMarquardt,
}

/// What one optimisation returned.
pub struct Run {
    pub time_opt_s: f64,
    pub iterations: Option<usize>,
    pub poses: Vec<(usize, estimate::Pose)>,
    /// The crate's own stop status, where it gives one.
    pub note: String,
}

/// The ids of the file's pose vertices, in file order.
pub fn vertex_ids(path: &str) -> Result<Vec<usize>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    Ok(text
        .lines()
        .filter_map(|line| {
            let mut fields = line.split_whitespace();
            match fields.next()? {
                "VERTEX_SE2" | "VERTEX_SE3:QUAT" => fields.next()?.parse().ok(),
                _ => None,
            }
        })
        .collect())
}

/// One crate's runner: the file and the algorithm to what it returned.
type Runner = fn(&str, Algorithm) -> Result<Run, String>;

/// (name on the command line, name and version reported, runner).
const CRATES: [(&str, &str, Runner); 3] = [
    ("factrs", "factrs 0.3.0", factrs_run::run),
    ("apex-solver", "apex-solver 1.5.0", apex_run::run),
    ("tiny-solver", "tiny-solver 0.18.8", tiny_run::run),
];

struct Args {
    file: String,
    krate: String,
    algorithm: Algorithm,
    repeat: usize,
    estimate: Option<String>,
}

fn parse_args() -> Result<Args, String> {
    let mut args = std::env::args().skip(1);
    let (mut file, mut krate, mut algorithm, mut repeat, mut estimate) =
        (None, None, Algorithm::GaussNewton, 1, None);
    while let Some(arg) = args.next() {
        let mut value = || args.next().ok_or(format!("{arg} needs a value"));
        match arg.as_str() {
            "--crate" => krate = Some(value()?),
            "--algo" => {
                algorithm = match value()?.as_str() {
                    "gn" => Algorithm::GaussNewton,
                    "lm" => Algorithm::LevenbergMarquardt,
                    other => return Err(format!("--algo: gn or lm, not {other}")),
                }
            }
            "--repeat" => repeat = value()?.parse().map_err(|e| format!("--repeat: {e}"))?,
            "--estimate" => estimate = Some(value()?),
            _ if file.is_none() && !arg.starts_with("--") => file = Some(arg),
            _ => return Err(format!("unexpected argument {arg}")),
        }
    }
    Ok(Args {
        file: file.ok_or("no FILE given")?,
        krate: krate.ok_or("no --crate given")?,
        algorithm,
        repeat: repeat.max(1),
        estimate,
    })
}

/// A JSON string literal.
fn quoted(s: &str) -> String {
    let escaped: String = s
        .chars()
        .flat_map(|c| match c {
            '"' | '\\' => vec!['\\', c],
            '\n' => vec!['\\', 'n'],
            c => vec![c],
        })
        .collect();
    format!("\"{escaped}\"")
}

fn main() {
    let args = match parse_args() {
        Ok(args) => args,
        Err(e) => {
            eprintln!(
                "error: {e}\nusage: tether-peers-rs FILE --crate factrs|apex-solver|tiny-solver [--algo gn|lm] [--repeat N] [--estimate OUT.g2o]"
            );
            std::process::exit(2);
        }
    };
    let Some(&(_, lib, run)) = CRATES.iter().find(|(name, _, _)| *name == args.krate) else {
        eprintln!("error: unknown crate {}", args.krate);
        std::process::exit(2);
    };
    let algo = match args.algorithm {
        Algorithm::GaussNewton => "gn",
        Algorithm::LevenbergMarquardt => "lm",
    };
    let head = format!(
        "\"lib\": {}, \"algo\": \"{algo}\", \"file\": {}",
        quoted(lib),
        quoted(&args.file)
    );
    let mut best: Option<Run> = None;
    for _ in 0..args.repeat {
        // A crate that panics on a file (an unsupported record, a failed factorisation) is
        // reported as failed with its message, like the Python peers' failures.
        let outcome =
            std::panic::catch_unwind(AssertUnwindSafe(|| run(&args.file, args.algorithm)))
                .unwrap_or_else(|panic| {
                    let message = panic
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_else(|| "panicked".to_string());
                    Err(format!("panicked: {message}"))
                });
        match outcome {
            Ok(r) if best.as_ref().is_none_or(|b| r.time_opt_s < b.time_opt_s) => best = Some(r),
            Ok(_) => {}
            Err(e) => {
                println!("{{{head}, \"failed\": true, \"error\": {}}}", quoted(&e));
                return;
            }
        }
    }
    let best = best.expect("at least one run");
    if let Some(path) = &args.estimate {
        let n = best.poses.len();
        if let Err(e) = std::fs::write(path, estimate::g2o_vertices(best.poses)) {
            println!(
                "{{{head}, \"failed\": true, \"error\": {}}}",
                quoted(&format!("{path}: {e}"))
            );
            return;
        }
        eprintln!("wrote {n} poses to {path}");
    }
    let iterations = best
        .iterations
        .map_or("null".to_string(), |i| i.to_string());
    println!(
        "{{{head}, \"iterations\": {iterations}, \"time_opt_s\": {:.6}, \"note\": {}}}",
        best.time_opt_s,
        quoted(&best.note)
    );
}
