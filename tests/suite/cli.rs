//! The `tether` binary end to end: the README's main command, reports, exit codes, and that
//! a failed run never leaves an output file behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tether(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tether"))
        .args(args)
        .output()
        .expect("run tether")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tether-cli-{name}-{}", std::process::id()));
    // Emptied first: a process id comes round again, and a file an earlier run left would
    // pass for this run's output.
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn repo(rel: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(rel)
        .display()
        .to_string()
}

#[test]
fn optimize_writes_graph_and_report_with_the_documented_fields() {
    let dir = temp_dir("optimize");
    let (out, report) = (dir.join("out.g2o"), dir.join("report.json"));
    let run = tether(&[
        "optimize",
        &repo("datasets/manhattan1000.g2o"),
        "-o",
        out.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("iteration= 1 chi2= "), "{stdout}");
    assert!(stdout.contains("gauge: held vertex 0 fixed"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for key in [
        "vertices",
        "edges",
        "initial_chi2",
        "final_chi2",
        "iterations",
        "converged",
        "stop_reason",
        "sesync_f",
    ] {
        assert!(json.get(key).is_some(), "report lacks {key}");
    }
    for key in ["load", "linearize", "assemble", "factor", "solve", "total"] {
        assert!(
            json["time_s"].get(key).and_then(|v| v.as_f64()).is_some(),
            "report lacks time_s.{key}"
        );
    }
    assert_eq!(json["converged"], true);
    assert!(json["final_chi2"].as_f64().unwrap() < json["initial_chi2"].as_f64().unwrap());
    // The written graph holds the optimum: optimising it again starts at the final chi2.
    let again = tether(&[
        "optimize",
        out.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(again.status.success());
    let json2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let (before, after) = (
        json["final_chi2"].as_f64().unwrap(),
        json2["initial_chi2"].as_f64().unwrap(),
    );
    assert!(
        (before - after).abs() <= 1e-9 * before,
        "{before} vs {after}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn bad_input_exits_non_zero_names_the_line_and_writes_nothing() {
    let dir = temp_dir("bad");
    let input = dir.join("broken.g2o");
    std::fs::write(
        &input,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n",
    )
    .unwrap();
    let out = dir.join("out.g2o");
    let run = tether(&[
        "optimize",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("broken.g2o:3:"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists());
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        1,
        "no temporary file may be left"
    );
    let missing = tether(&["info", dir.join("absent.g2o").to_str().unwrap()]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("absent.g2o: cannot read"));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn ordering_and_threads_are_named_in_the_summary_and_bad_thread_counts_refused() {
    let input = repo("datasets/manhattan1000.g2o");
    let out = tether(&["optimize", &input, "--ordering", "nd", "--threads", "1"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("ordering           nested dissection (nested dissection L "),
        "{stdout}"
    );
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for threads in [0, cores + 1] {
        let dir = temp_dir(&format!("threads-{threads}"));
        let report = dir.join("r.json");
        let out = tether(&[
            "optimize",
            &input,
            "--threads",
            &threads.to_string(),
            "--report",
            report.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        assert!(
            stderr.contains(&format!(
                "threads must be between 1 and the machine's {cores} cores, found {threads}"
            )),
            "{stderr}"
        );
        // Refused before any work: nothing read, nothing written.
        assert!(String::from_utf8_lossy(&out.stdout).is_empty());
        assert!(!report.exists());
    }
    // A factor larger than the memory limit: refused with both sizes, nothing written.
    let dir = temp_dir("memory-limit");
    let output = dir.join("out.g2o");
    let out = tether(&[
        "optimize",
        &input,
        "--memory-limit",
        "0.0001",
        "-o",
        output.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the Cholesky factor needs")
            && stderr.contains("more than the 107374 bytes"),
        "{stderr}"
    );
    assert!(!output.exists());
    let out = tether(&["optimize", &input, "--memory-limit=-1"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--memory-limit: expected a positive size")
    );
}

#[test]
fn repeated_solves_end_at_the_same_estimate_and_zero_repeats_are_refused() {
    let input = repo("datasets/manhattan1000.g2o");
    let dir = temp_dir("repeat");
    let run = |repeat: &str| {
        let (out, report) = (
            dir.join(format!("out{repeat}.g2o")),
            dir.join(format!("r{repeat}.json")),
        );
        let args = ["optimize", &input, "--init", "none", "--repeat", repeat];
        let paths = [
            "-o",
            out.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
        ];
        let run = tether(&[&args[..], &paths[..]].concat());
        let json: serde_json::Value = match run.status.success() {
            true => serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap(),
            false => serde_json::Value::Null,
        };
        (run, std::fs::read(&out).ok(), json)
    };
    let (once, once_estimate, once_report) = run("1");
    let (thrice, thrice_estimate, thrice_report) = run("3");
    assert!(once.status.success() && thrice.status.success());
    assert!(
        String::from_utf8_lossy(&thrice.stdout)
            .contains("repeat             3 solves in this process, the fastest reported")
    );
    assert_eq!(once_estimate.unwrap(), thrice_estimate.unwrap());
    for key in ["final_chi2", "iterations"] {
        assert_eq!(once_report[key], thrice_report[key], "{key}");
    }
    let (zero, estimate, _) = run("0");
    let stderr = String::from_utf8_lossy(&zero.stderr);
    assert_eq!(zero.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("--repeat: expected at least 1 solve, found 0"),
        "{stderr}"
    );
    assert!(estimate.is_none());
}

#[test]
fn disconnected_graph_warns_and_fixes_one_vertex_per_component() {
    let dir = temp_dir("components");
    let input = dir.join("two.g2o");
    std::fs::write(
        &input,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 5 9 9 0\nVERTEX_SE2 6 10 9 0.1\n\
         EDGE_SE2 0 1 1 0 0.1 10 0 0 10 0 10\nEDGE_SE2 5 6 1 0 0 10 0 0 10 0 10\n",
    )
    .unwrap();
    let run = tether(&["optimize", input.to_str().unwrap()]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("held vertex 0, 5 fixed"));
    assert!(String::from_utf8_lossy(&run.stderr).contains("2 disconnected components"));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn convert_g2o_to_toro_and_back_preserves_the_graph() {
    let dir = temp_dir("convert");
    let (toro, g2o) = (dir.join("m.graph"), dir.join("m.g2o"));
    assert!(
        tether(&[
            "convert",
            &repo("datasets/manhattan1000.g2o"),
            toro.to_str().unwrap()
        ])
        .status
        .success()
    );
    assert!(
        std::fs::read_to_string(&toro)
            .unwrap()
            .starts_with("VERTEX2 0 ")
    );
    assert!(
        tether(&["convert", toro.to_str().unwrap(), g2o.to_str().unwrap()])
            .status
            .success()
    );
    assert_eq!(
        std::fs::read_to_string(&g2o).unwrap(),
        std::fs::read_to_string(repo("datasets/manhattan1000.g2o")).unwrap()
    );
    let info = tether(&["info", toro.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("EDGE2") && text.contains("components  1"),
        "{text}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn generate_is_reproducible_from_its_seed() {
    let dir = temp_dir("generate");
    let (a, b) = (dir.join("a.g2o"), dir.join("b.g2o"));
    for p in [&a, &b] {
        assert!(
            tether(&[
                "generate",
                "sphere",
                "--poses",
                "60",
                "--seed",
                "7",
                "-o",
                p.to_str().unwrap()
            ])
            .status
            .success()
        );
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // The shipped datasets are exactly what the generator writes.
    let shipped = dir.join("m.g2o");
    assert!(
        tether(&[
            "generate",
            "manhattan",
            "--poses",
            "1000",
            "--seed",
            "1",
            "-o",
            shipped.to_str().unwrap()
        ])
        .status
        .success()
    );
    assert_eq!(
        std::fs::read(&shipped).unwrap(),
        std::fs::read(repo("datasets/manhattan1000.g2o")).unwrap()
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn simulate_and_filter_end_to_end_and_bad_run_files() {
    let dir = temp_dir("filter");
    let run = dir.join("run.json");
    assert!(
        tether(&[
            "simulate",
            "--landmarks",
            "15",
            "--steps",
            "150",
            "--seed",
            "4",
            "--size",
            "5",
            "-o",
            run.to_str().unwrap()
        ])
        .status
        .success()
    );
    let (report, plot) = (dir.join("r.json"), dir.join("p.svg"));
    let out = tether(&[
        "filter",
        "ekf",
        run.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert!(json["accuracy"]["ate"].as_f64().unwrap() < 0.5);
    // The landmarks' 95 % ellipses are drawn and named in the legend.
    assert!(
        std::fs::read_to_string(&plot)
            .unwrap()
            .contains("95 % covariance ellipses")
    );
    // The same run as a g2o graph optimises.
    let graph = dir.join("run.g2o");
    assert!(
        tether(&[
            "simulate",
            "--landmarks",
            "15",
            "--steps",
            "150",
            "--seed",
            "4",
            "--size",
            "5",
            "-o",
            graph.to_str().unwrap()
        ])
        .status
        .success()
    );
    assert!(
        tether(&["optimize", graph.to_str().unwrap()])
            .status
            .success()
    );
    // Broken run files: a landmark that does not exist, a NaN control (JSON null), a negative range.
    let text = std::fs::read_to_string(&run).unwrap();
    let first_id = text.find("\"landmark\":").expect("a sighting");
    let value_end = first_id + text[first_id..].find([',', '}']).unwrap();
    let cases = [
        (
            format!(
                "{}\"landmark\":999{}",
                &text[..first_id],
                &text[value_end..]
            ),
            "landmark 999 does not exist",
        ),
        (
            text.replacen("\"omega\":", "\"omega\":null,\"x\":", 1),
            "run.json:1:",
        ),
        (
            text.replacen("\"range\":", "\"range\":-", 1),
            "expected a finite non-negative range",
        ),
    ];
    for (k, (broken, expected)) in cases.iter().enumerate() {
        let path = dir.join("run.json");
        std::fs::write(&path, broken).unwrap();
        let out = tether(&["filter", "ekf", path.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && stderr.contains(expected) && !stderr.contains("panicked"),
            "case {k}: {stderr}"
        );
    }
    // A course log with a SENSOR line before any ODOMETRY.
    let log = dir.join("sensor_data.dat");
    std::fs::write(&log, "SENSOR 1 1.0 0.1\nODOMETRY 0.1 0.2 0.0\n").unwrap();
    let out = tether(&["filter", "ekf", log.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("sensor_data.dat:1:1: a SENSOR line before the first ODOMETRY line")
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn ekf_on_the_recorded_course_log_maps_all_landmarks() {
    let Some(base) = crate::common::shared_dataset("slam-course") else {
        return;
    };
    let (log, world) = (base.join("sensor_data.dat"), base.join("world.dat"));
    for unknown in [false, true] {
        let mut args = vec![
            "filter",
            "ekf",
            log.to_str().unwrap(),
            "--world",
            world.to_str().unwrap(),
        ];
        if unknown {
            args.push("--unknown-correspondences");
        }
        let out = tether(&args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("over 9 of 9 landmarks"),
            "{stdout}"
        );
        let rmse: f64 = stdout
            .split("(of the map alone): ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(rmse < 0.05, "landmark RMSE {rmse}");
        assert!(
            String::from_utf8_lossy(&out.stderr)
                .contains("sensor_data.dat:1541: skipped a sighting")
        );
    }
}

/// SIGKILL at 50 moments spread over a run: OUT is either absent or complete, never partial.
#[test]
fn killing_optimize_never_leaves_a_partial_output() {
    let dir = temp_dir("kill");
    let input = dir.join("big.g2o");
    assert!(
        tether(&[
            "generate",
            "manhattan",
            "--poses",
            "3000",
            "--seed",
            "9",
            "-o",
            input.to_str().unwrap()
        ])
        .status
        .success()
    );
    let out = dir.join("out.g2o");
    let start = std::time::Instant::now();
    assert!(
        tether(&[
            "optimize",
            input.to_str().unwrap(),
            "-o",
            out.to_str().unwrap()
        ])
        .status
        .success()
    );
    let full = start.elapsed();
    let reference = std::fs::read(&out).unwrap();
    let (mut absent, mut complete) = (0, 0);
    for k in 0..50u32 {
        std::fs::remove_file(&out).ok();
        let mut child = Command::new(env!("CARGO_BIN_EXE_tether"))
            .args([
                "optimize",
                input.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
            ])
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // Moments spread over [0, 1.5 × the full run], in a scrambled order.
        std::thread::sleep(full.mul_f64(((k * 37) % 50) as f64 / 33.0));
        child.kill().ok();
        child.wait().unwrap();
        match std::fs::read(&out) {
            Ok(bytes) => {
                assert_eq!(
                    bytes, reference,
                    "kill {k}: the output exists but differs from a complete run"
                );
                complete += 1;
            }
            Err(_) => absent += 1,
        }
    }
    eprintln!("50 kills: {absent} left no output, {complete} a complete one");
    assert!(
        absent > 0 && complete > 0,
        "the kills should land both before and after the output is written"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn compare_prints_one_row_per_method_and_writes_report_and_plot() {
    let dir = temp_dir("compare");
    let (report, plot) = (dir.join("compare.json"), dir.join("compare.svg"));
    let run = tether(&[
        "compare",
        "--landmarks",
        "30",
        "--steps",
        "200",
        "--seed",
        "3",
        "--every",
        "50",
        "--report",
        report.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for method in ["EKF-SLAM", "SEIF", "GraphSLAM"] {
        assert!(
            stdout.lines().any(|l| l.starts_with(method)),
            "no {method} row in\n{stdout}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let results = json["results"].as_array().unwrap();
    assert_eq!(results.len(), 3);
    for r in results {
        assert!(r["accuracy"]["ate"].as_f64().unwrap() > 0.0);
        assert_eq!(r["position_errors"].as_array().unwrap().len(), 201);
        assert!(r["step_median_s"].as_f64().unwrap() <= r["step_max_s"].as_f64().unwrap());
    }
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.contains("position error over time") && svg.ends_with("</svg>\n"));
    // A method the tool does not know is refused before any work.
    let bad = tether(&["compare", "--methods", "ekf,fastslam"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("fastslam"));
}

#[test]
fn a_non_finite_edge_is_an_error_or_dropped_with_a_warning() {
    let dir = temp_dir("non-finite");
    let input = dir.join("overflow.g2o");
    std::fs::write(
        &input,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n\
         EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n\
         EDGE_SE2 0 2 1e308 1e308 0 1e300 0 0 1e300 0 1\n",
    )
    .unwrap();
    let out = dir.join("out.g2o");
    let strict = tether(&[
        "optimize",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!strict.status.success());
    let stderr = String::from_utf8_lossy(&strict.stderr);
    assert!(
        stderr.contains("factor 2") && stderr.contains("not finite"),
        "{stderr}"
    );
    assert!(!out.exists(), "a failed run writes nothing");
    let lenient = tether(&[
        "optimize",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--non-finite",
        "drop",
    ]);
    assert!(lenient.status.success());
    let stderr = String::from_utf8_lossy(&lenient.stderr);
    assert!(
        stderr.contains("dropped the BetweenSE2 edge between vertices 0, 2"),
        "{stderr}"
    );
    assert!(
        std::fs::read_to_string(&out)
            .unwrap()
            .contains("VERTEX_SE2 2")
    );
}

#[test]
fn robust_kernels_apply_to_all_edges_or_to_one_factor_type() {
    let input = repo("datasets/manhattan1000.g2o");
    let plain = tether(&["optimize", &input]);
    let all = tether(&["optimize", &input, "--robust", "cauchy"]);
    let one = tether(&["optimize", &input, "--robust", "BetweenSE2=huber:1"]);
    for run in [&plain, &all, &one] {
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
    }
    let robust_line = |o: &Output| {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .find(|l| l.starts_with("robust cost"))
            .map(str::to_owned)
    };
    assert!(robust_line(&plain).is_none());
    let (a, b) = (robust_line(&all).unwrap(), robust_line(&one).unwrap());
    assert_ne!(a, b, "different kernels, different robust costs");
    // DCS on the loop closures only: odometry keeps least squares, so the cost differs from
    // DCS on every edge, and a later kernel for all edges does not override it.
    let closures = tether(&["optimize", &input, "--robust", "loop-closures=dcs:1"]);
    let every = tether(&["optimize", &input, "--robust", "dcs:1"]);
    let both = tether(&[
        "optimize",
        &input,
        "--robust",
        "loop-closures=dcs:1",
        "--robust",
        "huber:1",
    ]);
    let mixed = tether(&[
        "optimize",
        &input,
        "--robust",
        "BetweenSE2=huber:1",
        "--robust",
        "loop-closures=dcs:1",
    ]);
    let lines: Vec<String> = [&closures, &every, &both, &mixed]
        .iter()
        .map(|o| robust_line(o).unwrap())
        .collect();
    assert_ne!(lines[0], lines[1]);
    assert_eq!(
        lines[2], lines[3],
        "the loop-closure kernel wins in either order"
    );
    let bad = tether(&["optimize", &input, "--robust", "PointInPoseSE2=huber"]);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("no factor of type PointInPoseSE2")
            && stderr.contains("BetweenSE2")
            && stderr.contains("loop-closures"),
        "{stderr}"
    );
}

#[test]
fn linearize_writes_matrix_market_files_at_the_optimum_and_nothing_for_a_bad_file() {
    let dir = temp_dir("linearize");
    let input = repo("datasets/manhattan1000.g2o");
    let (h, j, g) = (dir.join("H.mtx"), dir.join("J.mtx"), dir.join("g.mtx"));
    let run = tether(&[
        "linearize",
        &input,
        "--at-optimum",
        "--hessian",
        h.to_str().unwrap(),
        "--jacobian",
        j.to_str().unwrap(),
        "--gradient",
        g.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains("optimised: chi2") && stdout.contains("wrote H (2997 × 2997"),
        "{stdout}"
    );
    let h_text = std::fs::read_to_string(&h).unwrap();
    assert!(h_text.starts_with("%%MatrixMarket matrix coordinate real general"));
    // At the optimum the gradient is (nearly) zero.
    let g_max = std::fs::read_to_string(&g)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('%'))
        .skip(1)
        .map(|l| {
            l.split_whitespace()
                .nth(2)
                .unwrap()
                .parse::<f64>()
                .unwrap()
                .abs()
        })
        .fold(0.0f64, f64::max);
    assert!(g_max < 1e-3, "{g_max}");
    // A file that does not load: the loader's file:line error, and no output.
    let broken = dir.join("broken.g2o");
    std::fs::write(&broken, "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 x\n").unwrap();
    let out = dir.join("H2.mtx");
    let bad = tether(&[
        "linearize",
        broken.to_str().unwrap(),
        "--hessian",
        out.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("broken.g2o:2:"), "{stderr}");
    assert!(!out.exists());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn replay_streams_a_file_and_reports_the_documented_fields() {
    let dir = temp_dir("replay");
    let (report, out) = (dir.join("replay.json"), dir.join("replayed.g2o"));
    let run = tether(&[
        "replay",
        &repo("datasets/manhattan1000.g2o"),
        "--report",
        report.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("1000 steps") && stdout.contains("p99"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for field in [
        "steps",
        "mean_ms",
        "median_ms",
        "p99_ms",
        "max_ms",
        "total_s",
        "final_chi2",
        "batch_chi2",
    ] {
        assert!(r.get(field).is_some(), "report lacks {field}");
    }
    assert_eq!(r["steps"], 1000);
    assert!(
        r["max_rss_bytes"].as_u64().unwrap() > 1 << 20,
        "peak memory is reported"
    );
    assert_eq!(r["step_ms"].as_array().unwrap().len(), 1000);
    let (chi2, batch) = (
        r["final_chi2"].as_f64().unwrap(),
        r["batch_chi2"].as_f64().unwrap(),
    );
    assert!(
        chi2 >= batch * (1.0 - 1e-9) && chi2 < batch * 1.001,
        "replay {chi2} vs batch {batch}"
    );
    // The written estimate has the final chi2.
    let written = tether::io::load(&out, &tether::io::LoadOptions::default())
        .unwrap()
        .0;
    let problem =
        tether::pipeline::build_problem(&written, tether::factors::ResidualConvention::G2o)
            .unwrap();
    let rechecked = problem.graph.chi2(&problem.values).unwrap();
    assert!(
        (rechecked / chi2 - 1.0).abs() < 1e-6,
        "{rechecked} vs {chi2}"
    );
}

#[test]
fn replay_refuses_a_missing_file_with_a_message() {
    let run = tether(&["replay", &repo("datasets/no-such-file.g2o")]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("no-such-file.g2o"), "{stderr}");
}

#[test]
fn chordal_and_odometry_initialisation_work_on_landmark_graphs() {
    let dir = temp_dir("landmark-init");
    let graph = dir.join("sim.g2o");
    let sim = tether(&[
        "simulate",
        "--landmarks",
        "15",
        "--steps",
        "150",
        "-o",
        graph.to_str().unwrap(),
    ]);
    assert!(sim.status.success());
    let final_chi2 = |init: &str| {
        let report = dir.join(format!("{init}.json"));
        let run = tether(&[
            "optimize",
            graph.to_str().unwrap(),
            "--init",
            init,
            "--report",
            report.to_str().unwrap(),
        ]);
        assert!(
            run.status.success(),
            "--init {init}: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        r["final_chi2"].as_f64().unwrap()
    };
    let reference = final_chi2("none");
    for init in ["odometry", "chordal"] {
        let chi2 = final_chi2(init);
        assert!(
            (chi2 / reference - 1.0).abs() < 1e-6,
            "--init {init}: {chi2} vs {reference}"
        );
    }
}

#[test]
fn filter_seif_runs_and_reports_its_method() {
    let dir = temp_dir("filter-seif");
    let (run, report) = (dir.join("run.json"), dir.join("seif.json"));
    let sim = tether(&[
        "simulate",
        "--landmarks",
        "20",
        "--steps",
        "200",
        "-o",
        run.to_str().unwrap(),
    ]);
    assert!(sim.status.success());
    let out = tether(&[
        "filter",
        "seif",
        run.to_str().unwrap(),
        "--active",
        "6",
        "--report",
        report.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.starts_with("SEIF, known correspondences"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["method"], "seif");
    let ate = r["accuracy"]["ate"].as_f64().unwrap();
    assert!(ate > 0.0 && ate < 0.5, "SEIF's ATE {ate}");
}

#[test]
fn filter_fastslam_reports_its_particles_and_refuses_bad_settings_before_running() {
    let dir = temp_dir("filter-fastslam");
    let (run, report, plot) = (
        dir.join("run.json"),
        dir.join("fastslam.json"),
        dir.join("fastslam.svg"),
    );
    let sim = tether(&[
        "simulate",
        "--landmarks",
        "20",
        "--steps",
        "200",
        "-o",
        run.to_str().unwrap(),
    ]);
    assert!(sim.status.success());
    let out = tether(&[
        "filter",
        "fastslam2",
        run.to_str().unwrap(),
        "--particles",
        "30",
        "--report",
        report.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.starts_with("FastSLAM 2.0, known correspondences"),
        "{stdout}"
    );
    let r = json(&report);
    assert_eq!(r["method"], "fastslam2");
    let ate = r["accuracy"]["ate"].as_f64().unwrap();
    assert!(ate > 0.0 && ate < 0.5, "FastSLAM 2.0's ATE {ate}");
    let ess = r["mean_effective_sample_size"].as_f64().unwrap();
    assert!(ess > 1.0 && ess <= 30.0, "{ess}");
    assert!(
        std::fs::read_to_string(&plot)
            .unwrap()
            .contains("particles at steps")
    );
    for (flag, value, expected) in [
        ("--particles", "0", "at least one particle"),
        ("--resample-threshold", "0", "(0, 1]"),
        ("--resample-threshold", "1.5", "(0, 1]"),
    ] {
        let bad = dir.join("bad.json");
        let out = tether(&[
            "filter",
            "fastslam1",
            run.to_str().unwrap(),
            flag,
            value,
            "--report",
            bad.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{flag} {value}: {stderr}");
        assert!(stderr.contains(expected), "{flag} {value}: {stderr}");
        assert!(!bad.exists(), "no report from a refused run");
    }
    let out = tether(&[
        "compare",
        "--landmarks",
        "20",
        "--steps",
        "150",
        "--methods",
        "ekf,fastslam1,fastslam2",
        "--particles",
        "20",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("FastSLAM 1.0") && stdout.contains("FastSLAM 2.0"),
        "{stdout}"
    );
    assert!(
        stdout.contains("effective sample size 1/Σw² of 20 particles"),
        "{stdout}"
    );
}

#[test]
fn localize_reports_convergence_and_refuses_bad_maps_and_settings() {
    let dir = temp_dir("localize");
    let (run, report) = (dir.join("kidnap.json"), dir.join("mcl.json"));
    let sim = tether(&[
        "simulate",
        "--steps",
        "250",
        "--kidnap",
        "120",
        "-o",
        run.to_str().unwrap(),
    ]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let out = tether(&[
        "localize",
        run.to_str().unwrap(),
        "--method",
        "mcl",
        "--unknown-correspondences",
        "--particles",
        "500",
        "--report",
        report.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    let r = json(&report);
    let converged = r["converged_at_step"].as_u64().expect("recovered") as usize;
    assert!(converged > 120 && converged < 220, "{converged}");
    assert!(r["final_position_error_m"].as_f64().unwrap() < 0.3);
    assert!(r["final_heading_error_rad"].as_f64().is_some());
    let out = tether(&[
        "localize",
        run.to_str().unwrap(),
        "--method",
        "mcl",
        "--unknown-correspondences",
        "--particles",
        "500",
        "--no-injection",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    assert!(
        json(&report)["converged_at_step"].is_null(),
        "lost without injection"
    );

    let bad_map = dir.join("bad.txt");
    std::fs::write(&bad_map, "1 2.0 3.0\n2 four 5.0\n").unwrap();
    let cases: [(&[&str], &str); 5] = [
        (
            &["--method", "mcl", "--particles", "0"],
            "at least one particle",
        ),
        (
            &["--method", "markov", "--global", "--resolution", "0"],
            "positive length",
        ),
        (&["--method", "markov"], "add --global"),
        (
            &["--method", "ekf", "--map", bad_map.to_str().unwrap()],
            "bad.txt:2",
        ),
        (
            &["--method", "ekf", "--range-sigma=-1"],
            "positive standard deviation",
        ),
    ];
    for (flags, expected) in cases {
        let bad_report = dir.join("bad.json");
        let mut argv = vec!["localize", run.to_str().unwrap()];
        argv.extend_from_slice(flags);
        argv.extend_from_slice(&["--report", bad_report.to_str().unwrap()]);
        let out = tether(&argv);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{flags:?}: {stderr}");
        assert!(stderr.contains(expected), "{flags:?}: {stderr}");
        assert!(!bad_report.exists());
    }
    let out = tether(&[
        "simulate",
        "--kidnap",
        "0",
        "-o",
        dir.join("k.json").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected a step in 1..=500"));
}

#[test]
fn localize_by_laser_on_a_simulated_floor_and_its_occupancy_map() {
    let dir = temp_dir("localize-laser");
    let p = |name: &str| dir.join(name).display().to_string();
    let sim = tether(&[
        "simulate",
        "--world",
        "rooms",
        "--steps",
        "150",
        "--seed",
        "2",
        "-o",
        &p("floor.log"),
    ]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    // The map beside the log, in map_server's format.
    let yaml = std::fs::read_to_string(dir.join("floor.yaml")).unwrap();
    assert!(
        yaml.starts_with("image: floor.pgm\nresolution: 0.1\n"),
        "{yaml}"
    );
    assert!(
        std::fs::read(dir.join("floor.pgm"))
            .unwrap()
            .starts_with(b"P5\n")
    );
    let out = tether(&[
        "localize",
        &p("floor.log"),
        "--map",
        &p("floor.yaml"),
        "--method",
        "mcl",
        "--global",
        "--particles",
        "20000",
        "--kld",
        "--report",
        &p("mcl.json"),
        "--plot",
        &p("mcl.svg"),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("an occupancy map of 151 × 101 cells"),
        "{stdout}"
    );
    let r = json(&dir.join("mcl.json"));
    assert!(r["converged_at_step"].as_u64().is_some(), "{stdout}");
    assert!(r["final_position_error_m"].as_f64().unwrap() < 0.3);
    let sizes = r["belief_sizes"].as_array().unwrap();
    assert_eq!(sizes[0].as_u64(), Some(20000));
    assert!(
        sizes.last().unwrap().as_u64().unwrap() < 1000,
        "KLD shrank the cloud"
    );
    assert!(dir.join("mcl.svg").exists());
    let out = tether(&[
        "localize",
        &p("floor.log"),
        "--map",
        &p("floor.yaml"),
        "--method",
        "markov",
        "--global",
        "--report",
        &p("markov.json"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = json(&dir.join("markov.json"));
    assert!(r["converged_at_step"].as_u64().is_some_and(|k| k < 100));
    assert!(r["final_position_error_m"].as_f64().unwrap() < 0.3);

    // A landmark log has no scans; landmark methods need landmarks; a map that does not parse.
    let landmarks = p("landmarks.log");
    assert!(
        tether(&["simulate", "--steps", "20", "-o", &landmarks])
            .status
            .success()
    );
    std::fs::write(dir.join("bad.yaml"), "image: floor.pgm\nresolution: -1\n").unwrap();
    let cases: [(&[&str], &str); 5] = [
        (&[&landmarks, "--method", "mcl"], "no laser scans"),
        (
            &[&p("floor.log"), "--method", "ekf"],
            "--method ekf localises against landmarks",
        ),
        (
            &[&p("floor.log"), "--method", "mcl", "--tempering", "0"],
            "--tempering",
        ),
        (&[&p("floor.log"), "--method", "markov"], "add --global"),
        (
            &[&p("floor.log"), "--method", "mcl", "--map", &p("bad.yaml")],
            "bad.yaml:2:1: the resolution must be a positive length",
        ),
    ];
    let (map, bad_report) = (p("floor.yaml"), p("bad.json"));
    for (flags, expected) in cases {
        let mut argv = vec!["localize"];
        argv.extend_from_slice(flags);
        if !flags.contains(&"--map") {
            argv.extend_from_slice(&["--map", &map]);
        }
        argv.extend_from_slice(&["--report", &bad_report]);
        let out = tether(&argv);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{flags:?}: {stderr}");
        assert!(stderr.contains(expected), "{flags:?}: {stderr}");
        assert!(!dir.join("bad.json").exists());
    }
    // A laser run is a log, and a kidnapping needs a step of the run.
    for (flags, expected) in [
        (
            vec!["--world", "symmetric", "-o", &p("floor.json")],
            "expected a .log output",
        ),
        (
            vec!["--world", "rooms", "--kidnap", "900", "-o", &p("k.log")],
            "--kidnap 900: expected a step in 1..=500",
        ),
    ] {
        let mut argv = vec!["simulate"];
        argv.extend(flags);
        let out = tether(&argv);
        assert_eq!(out.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(expected), "{stderr}");
    }
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_log_goes_through_filter_export_and_eval_with_the_same_errors() {
    let dir = temp_dir("log-round-trip");
    let p = |name: &str| dir.join(name).display().to_string();
    let ok = |args: &[&str]| {
        let out = tether(args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    ok(&[
        "simulate",
        "--steps",
        "200",
        "--log-rate",
        "30",
        "-o",
        &p("run.log"),
    ]);
    ok(&[
        "filter",
        "ekf",
        &p("run.log"),
        "--report",
        &p("filter.json"),
        "--export-trajectory",
        &p("est.tum"),
        "--export-map",
        &p("map.json"),
    ]);
    // The truth as TUM, from the log's truth records.
    let text = std::fs::read_to_string(dir.join("run.log")).unwrap();
    let truth: String = text
        .lines()
        .filter_map(|l| l.strip_prefix("truth "))
        .map(|l| {
            let v: Vec<f64> = l.split(' ').map(|f| f.parse().unwrap()).collect();
            let h = v[3] / 2.0;
            format!("{} {} {} 0 0 0 {} {}\n", v[0], v[1], v[2], h.sin(), h.cos())
        })
        .collect();
    std::fs::write(dir.join("gt.tum"), truth).unwrap();
    ok(&[
        "eval",
        &p("est.tum"),
        &p("gt.tum"),
        "--map-est",
        &p("map.json"),
        "--map-gt",
        &p("run.log"),
        "--report",
        &p("eval.json"),
    ]);
    let (f, e) = (json(&dir.join("filter.json")), json(&dir.join("eval.json")));
    for key in ["ate_rmse", "rpe_rmse", "map_rmse"] {
        let (a, b) = (f[key].as_f64().unwrap(), e[key].as_f64().unwrap());
        assert!(
            a > 0.0 && (a - b).abs() < 1e-12 * a.max(1.0),
            "{key}: filter {a}, eval {b}"
        );
    }
    assert_eq!(
        e["alignment"], "se2",
        "planar trajectories are aligned in the plane"
    );
    // The graph of the same log: the log's landmark ids survive optimisation, and the
    // exported trajectory carries the log's times.
    ok(&["graph", &p("run.log"), "-o", &p("g.g2o")]);
    ok(&[
        "optimize",
        &p("g.g2o"),
        "--export-trajectory",
        &p("g.tum"),
        "--export-map",
        &p("gmap.json"),
    ]);
    let stdout = ok(&[
        "eval",
        &p("g.tum"),
        &p("gt.tum"),
        "--map-est",
        &p("gmap.json"),
        "--map-gt",
        &p("run.log"),
        "--report",
        &p("geval.json"),
    ]);
    let g = json(&dir.join("geval.json"));
    assert!(g["ate_rmse"].as_f64().unwrap() < 0.5, "{stdout}");
    let ids: Vec<u64> = json(&dir.join("gmap.json"))["landmarks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["id"].as_u64().unwrap())
        .collect();
    let filter_ids: std::collections::BTreeSet<u64> = json(&dir.join("map.json"))["landmarks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["id"].as_u64().unwrap())
        .collect();
    assert_eq!(
        ids.into_iter().collect::<std::collections::BTreeSet<_>>(),
        filter_ids
    );
}

#[test]
fn eval_refuses_a_malformed_tum_line_and_a_map_with_unknown_ids() {
    let dir = temp_dir("eval-bad");
    let good = "1 0 0 0 0 0 0 1\n2 1 0 0 0 0 0 1\n3 2 0 0 0 0 0 1\n";
    std::fs::write(dir.join("gt.tum"), good).unwrap();
    std::fs::write(dir.join("bad.tum"), "1 0 0 0 0 0 0 1\n2 1 0 0 0 0 1\n").unwrap();
    let out = tether(&[
        "eval",
        dir.join("bad.tum").to_str().unwrap(),
        dir.join("gt.tum").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("bad.tum:2:1: expected 8 values"),
        "{stderr}"
    );
    std::fs::write(dir.join("est.tum"), good).unwrap();
    std::fs::write(dir.join("world.dat"), "1 0 0\n2 1 1\n").unwrap();
    std::fs::write(
        dir.join("map.json"),
        r#"{"landmarks":[{"id":1,"position":[0,0],"covariance":null,"label":null},{"id":5,"position":[1,1],"covariance":null,"label":null}]}"#,
    )
    .unwrap();
    let out = tether(&[
        "eval",
        dir.join("est.tum").to_str().unwrap(),
        dir.join("gt.tum").to_str().unwrap(),
        "--map-est",
        dir.join("map.json").to_str().unwrap(),
        "--map-gt",
        dir.join("world.dat").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("has no landmark with id 5 (it has 1, 2)"),
        "{stderr}"
    );
}

#[test]
fn compare_exports_what_eval_scores_as_the_table_does() {
    let dir = temp_dir("compare-export");
    let p = |name: &str| dir.join(name).display().to_string();
    let out = tether(&[
        "compare",
        "--steps",
        "150",
        "--landmarks",
        "30",
        "--methods",
        "ekf,graph",
        "--export-dir",
        &p("x"),
        "--report",
        &p("cmp.json"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = json(&dir.join("cmp.json"));
    for (k, method) in ["ekf", "graph"].iter().enumerate() {
        let out = tether(&[
            "eval",
            &p(&format!("x/{method}.tum")),
            &p("x/truth.tum"),
            "--map-est",
            &p(&format!("x/{method}.map.json")),
            "--map-gt",
            &p("x/run.log"),
            "--report",
            &p("e.json"),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let e = json(&dir.join("e.json"));
        let acc = &report["results"][k]["accuracy"];
        for (ours, theirs) in [("ate_rmse", "ate"), ("map_rmse", "landmark_rmse")] {
            let (a, b) = (e[ours].as_f64().unwrap(), acc[theirs].as_f64().unwrap());
            assert!(
                (a - b).abs() < 1e-9,
                "{method} {ours}: eval {a}, compare {b}"
            );
        }
    }
}

#[test]
fn the_progress_line_stays_off_piped_output() {
    // No delay, so the line would be drawn at once if stderr were treated as a terminal;
    // here stderr is a pipe, and it carries only the run's own messages.
    let out = Command::new(env!("CARGO_BIN_EXE_tether"))
        .args(["optimize", &repo("datasets/manhattan1000.g2o")])
        .env("TETHER_PROGRESS_DELAY_MS", "0")
        .output()
        .expect("run tether");
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains('\u{1b}') && !stderr.contains('\r') && !stderr.contains("iteration "),
        "progress output on a pipe: {stderr:?}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("iteration= 1 ") && !stdout.contains('\u{1b}'));
}

#[test]
fn certify_shows_its_stages_on_a_terminal() {
    // `script` runs the command on a pseudo-terminal and keeps what it drew; the progress
    // line must name the stage running (optimising F, then certifying), as `optimize` does.
    let Ok(script) = Command::new("script").arg("--version").output() else {
        eprintln!("skipped: no `script` (util-linux) to run tether on a terminal");
        return;
    };
    assert!(script.status.success());
    let dir = temp_dir("certify-progress");
    let graph = dir.join("m.g2o");
    let tether = env!("CARGO_BIN_EXE_tether");
    let generated = Command::new(tether)
        .args(["generate", "manhattan", "--poses", "3000", "-o"])
        .arg(&graph)
        .output()
        .expect("run tether generate");
    assert!(generated.status.success());
    let command = format!("{tether} certify {} --start file", graph.display());
    let out = Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .env("TETHER_PROGRESS_DELAY_MS", "0")
        .output()
        .expect("run script");
    assert!(out.status.success());
    let drawn = String::from_utf8_lossy(&out.stdout);
    assert!(
        drawn.contains("optimising F (Levenberg-Marquardt)") && drawn.contains("CERTIFIED"),
        "{drawn:?}"
    );
}

#[test]
fn certify_runs_on_the_threads_it_is_given_and_refuses_a_bad_count() {
    // `--threads 1` caps faer's global parallelism, which the certificate's and the staircase's
    // solves use: the verdict and F are those of the default (every core), to rounding.
    let input = repo("datasets/manhattan1000.g2o");
    let dir = temp_dir("certify-threads");
    let mut reports = Vec::new();
    for threads in [None, Some("1")] {
        let report = dir.join(format!("r-{}.json", threads.unwrap_or("all")));
        let mut args = vec!["certify", &input, "--report", report.to_str().unwrap()];
        args.extend(threads.iter().flat_map(|t| ["--threads", *t]));
        let out = tether(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r = json(&report);
        assert_eq!(r["certified"], true, "{r}");
        reports.push(r["sesync_f"].as_f64().unwrap());
    }
    assert!(
        (reports[0] - reports[1]).abs() <= 1e-9 * reports[0],
        "{reports:?}"
    );
    let out = tether(&["certify", &input, "--threads", "0"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("threads must be between 1"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).is_empty());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn simulate_inertial_fuse_and_eval_end_to_end() {
    let dir = temp_dir("fuse");
    let (log, est, report) = (
        dir.join("run.log"),
        dir.join("est.tum"),
        dir.join("fuse.json"),
    );
    let (log_s, est_s, report_s) = (
        log.to_str().unwrap(),
        est.to_str().unwrap(),
        report.to_str().unwrap(),
    );
    let sim = tether(&[
        "simulate",
        "--inertial",
        "--duration",
        "20",
        "--seed",
        "4",
        "-o",
        log_s,
    ]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let fuse = tether(&["fuse", log_s, "-o", est_s, "--report", report_s]);
    assert!(
        fuse.status.success(),
        "{}",
        String::from_utf8_lossy(&fuse.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(json["keyframes"], 21);
    assert_eq!(json["imu_samples"], 4000);
    let ate = json["errors"]["ate_rmse"].as_f64().unwrap();
    assert!(ate > 0.0 && ate < 0.5, "ATE {ate}");
    // tether eval reads the inertial log's 3D truth and agrees with fuse's own figure.
    let eval = tether(&["eval", est_s, log_s, "--align", "none"]);
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(text.contains(&format!("RMSE {ate:.6} m")), "{text}");

    // A sample out of order: refused with its line, and no output written.
    let bad = dir.join("bad.log");
    let mut lines: Vec<String> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    let imu: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].starts_with("imu "))
        .collect();
    lines.swap(imu[10], imu[11]);
    std::fs::write(&bad, lines.join("\n") + "\n").unwrap();
    let out = dir.join("none.tum");
    let run = tether(&["fuse", bad.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        err.contains(&format!(
            "bad.log:{}:1: IMU times must increase",
            imu[11] + 1
        )),
        "{err}"
    );
    assert!(!out.exists());
    // An inertial log is not a planar robot's.
    let filter = tether(&["filter", "ekf", log_s]);
    assert!(String::from_utf8_lossy(&filter.stderr).contains("is a record of an inertial log"));
}

#[test]
fn import_gtsam_kitti_reads_the_example_files_format() {
    let dir = temp_dir("kitti");
    let (imu, gps, meta, out) = (
        dir.join("imu.txt"),
        dir.join("gps.txt"),
        dir.join("meta.txt"),
        dir.join("k.log"),
    );
    let mut imu_text =
        String::from("Time dt accelX accelY accelZ omegaX omegaY omegaZ\n100 100 0 0 9.8 0 0 0\n");
    for k in 1..=300 {
        let t = 100.0 + 0.01 * k as f64;
        imu_text.push_str(&format!("{t} 0.01 0.5 0 9.8 0 0 0.01\n"));
    }
    std::fs::write(&imu, imu_text).unwrap();
    std::fs::write(
        &gps,
        "Time,X,Y,Z\n100,0,0,0\n101,1,0.5,0\n102,2,1,0\n103,3,1.5,0\n",
    )
    .unwrap();
    let metadata = "BodyPtx BodyPty BodyPtz BodyPrx BodyPry BodyPrz AccelerometerSigma GyroscopeSigma IntegrationSigma AccelerometerBiasSigma GyroscopeBiasSigma AverageDeltaT\n";
    std::fs::write(
        &meta,
        format!("{metadata}0 0 0 0 0 0 0.01 0.000175 0 0.000167 2.91e-006 0.01\n"),
    )
    .unwrap();
    let paths = [&imu, &gps, &meta].map(|p| p.to_str().unwrap().to_string());
    let run = tether(&[
        "import",
        "gtsam-kitti",
        &paths[0],
        &paths[1],
        &paths[2],
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let said = String::from_utf8_lossy(&run.stdout);
    // The first line (no sample period) and the 99 samples ending before the fix at 101 s;
    // the one ending at 101 s starts before it (it holds from the start).
    assert!(
        said.contains("201 IMU samples, 3 GPS fixes; skipped 100 samples and 1 fixes"),
        "{said}"
    );
    let log = tether::io::load_inertial_log(&out).unwrap();
    let fixes = log.local_fixes();
    assert!((fixes[1].position - nalgebra::Vector3::new(2.0, 1.0, 0.0)).norm() < 1e-6);
    // The start: the fix at 101 s, heading along the next displacement, its velocity.
    let (t0, start) = log.start;
    assert_eq!(t0, 101.0);
    assert!((start.velocity - nalgebra::Vector3::new(1.0, 0.5, 0.0)).norm() < 1e-12);
    assert!((log.imu[0].t - 100.99).abs() < 1e-9 && (log.noise[2] - 0.00167).abs() < 1e-12);
    // A body pose other than the identity is refused with its line.
    std::fs::write(
        &meta,
        format!("{metadata}0 0 0.5 0 0 0 0.01 0.000175 0 0.000167 2.91e-006 0.01\n"),
    )
    .unwrap();
    let run = tether(&[
        "import",
        "gtsam-kitti",
        &paths[0],
        &paths[1],
        &paths[2],
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&run.stderr)
            .contains("meta.txt:2:1: expected the IMU at the body's origin")
    );
}
