//! Replays every input the fuzzers kept (fuzz/corpus/TARGET and any fuzz/artifacts/TARGET) through
//! the same checks as the fuzz targets, so CI runs each past crash without running a fuzzer.

use std::path::Path;

use crate::common::fuzz_checks::{
    check_course_log_reader, check_optimizer, check_pose_graph_reader, check_run_reader,
};

fn inputs(target: &str) -> Vec<(String, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut out = Vec::new();
    for dir in ["corpus", "artifacts"] {
        let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) else {
            continue;
        };
        for e in entries.flatten() {
            if e.path().is_file() {
                out.push((
                    e.path().display().to_string(),
                    std::fs::read(e.path()).unwrap(),
                ));
            }
        }
    }
    out
}

/// A fuzz target's name and its check.
type Target = (&'static str, fn(&[u8]));

#[test]
fn replay_fuzz_corpora() {
    let targets: [Target; 5] = [
        ("g2o_reader", |b| check_pose_graph_reader(b, "fuzz.g2o")),
        ("toro_reader", |b| check_pose_graph_reader(b, "fuzz.graph")),
        ("run_reader", check_run_reader),
        ("optimizer", check_optimizer),
        ("course_log_reader", check_course_log_reader),
    ];
    for (target, check) in targets {
        let inputs = inputs(target);
        assert!(!inputs.is_empty(), "fuzz/corpus/{target} has no inputs");
        for (name, bytes) in &inputs {
            let result = std::panic::catch_unwind(|| check(bytes));
            assert!(result.is_ok(), "{target}: {name} fails its check");
        }
    }
}
