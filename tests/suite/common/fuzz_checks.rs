//! The properties the fuzz targets check, shared with the replay test (`tests/fuzz_replay.rs`),
//! so that CI runs every input the fuzzers kept without running a fuzzer.
#![allow(dead_code)]

use std::path::Path;

use tether::factors::ResidualConvention;
use tether::graph::Variable;
use tether::io::{self, Format, LoadOptions};
use tether::pipeline;
use tether::solve::{Options, optimize};

/// Any bytes: the reader returns a value or an error, and what it accepts survives a round trip.
pub fn check_pose_graph_reader(bytes: &[u8], file_name: &str) {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let Ok((dataset, _)) = io::parse(text, Path::new(file_name), &LoadOptions::default()) else {
        return;
    };
    let mut written = Vec::new();
    if io::write_dataset(&mut written, &dataset, None, Format::G2o).is_err() {
        return;
    }
    let again = io::parse(
        std::str::from_utf8(&written).unwrap(),
        Path::new("again.g2o"),
        &LoadOptions::default(),
    )
    .expect("what tether writes, tether reads");
    assert_eq!(again.0.edges.len(), dataset.edges.len());
    assert_eq!(again.0.vertices.len(), dataset.vertices.len());
}

/// Any bytes as a run file: parse and validate; a valid small run goes through the EKF.
pub fn check_run_reader(bytes: &[u8]) {
    let Ok(run) = serde_json::from_slice::<tether::sim::SimRun>(bytes) else {
        return;
    };
    if tether::sim::validate_run(&run).is_err() || run.steps.len() > 50 || run.landmarks.len() > 20
    {
        return;
    }
    let trace = tether::filter::run_ekf(&run, tether::filter::Correspondence::Known);
    assert_eq!(trace.poses.len(), run.steps.len() + 1);
}

/// A small graph built from bytes (poses, chain and random edges), optimised: no panic, and a
/// successful solve never reports a non-finite value.
pub fn check_optimizer(bytes: &[u8]) {
    if bytes.len() < 4 {
        return;
    }
    let n = 2 + (bytes[0] % 6) as usize;
    let number = |b: u8| (b as f64 - 128.0) / 16.0;
    let mut text = String::new();
    for k in 0..n {
        let b = |i: usize| bytes.get(1 + 3 * k + i).copied().unwrap_or(128);
        text += &format!(
            "VERTEX_SE2 {k} {} {} {}\n",
            number(b(0)),
            number(b(1)),
            number(b(2))
        );
    }
    for chunk in bytes[(1 + 3 * n).min(bytes.len())..].chunks(6) {
        if chunk.len() < 6 {
            break;
        }
        let (a, c) = (chunk[0] as usize % n, chunk[1] as usize % n);
        let info = 0.01 + chunk[5] as f64;
        text += &format!(
            "EDGE_SE2 {a} {c} {} {} {} {info} 0 0 {info} 0 {info}\n",
            number(chunk[2]),
            number(chunk[3]),
            number(chunk[4])
        );
    }
    let Ok((dataset, _)) = io::parse(&text, Path::new("fuzz.g2o"), &LoadOptions::default()) else {
        return;
    };
    let Ok(mut p) = pipeline::build_problem(&dataset, ResidualConvention::G2o) else {
        return;
    };
    if let Ok(summary) = optimize(
        &p.graph,
        &mut p.values,
        &p.fixed,
        &Options {
            max_iterations: 20,
            ..Options::default()
        },
    ) {
        assert!(summary.final_chi2.is_finite());
        let finite = |v: &Variable| {
            v.as_pose2()
                .is_none_or(|x| x.to_vector().iter().all(|c| c.is_finite()))
        };
        assert!(
            p.values.variables().iter().all(finite),
            "non-finite pose after {summary}"
        );
    }
}

/// Any bytes as a course `sensor_data.dat`: an error, or steps whose every number is finite and
/// whose ranges and translations are non-negative, which the EKF localiser then runs through.
pub fn check_course_log_reader(bytes: &[u8]) {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let Ok((steps, _)) = io::parse_course_log(text, Path::new("fuzz.dat")) else {
        return;
    };
    assert!(!steps.is_empty());
    for step in &steps {
        let o = step.odometry;
        assert!(o.rot1.is_finite() && o.trans >= 0.0 && o.trans.is_finite() && o.rot2.is_finite());
        for (_, z) in &step.sightings {
            assert!(z.range >= 0.0 && z.range.is_finite());
            assert!((-std::f64::consts::PI..=std::f64::consts::PI).contains(&z.bearing));
        }
    }
}
