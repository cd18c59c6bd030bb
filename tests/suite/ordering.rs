//! Fill-reducing orderings: nested dissection reaches AMD's optimum in as many iterations,
//! and `Ordering::Auto` analyses both on a large graph and keeps the cheaper factor.

use tether::factors::ResidualConvention;
use tether::linear::{ND_MIN_BLOCKS, Ordering};
use tether::pipeline::build_problem;
use tether::sim::{PoseGraphWorld, generate_pose_graph};
use tether::solve::{Options, Summary, optimize};

fn solve(world: PoseGraphWorld, poses: usize, ordering: Ordering) -> Summary {
    solve_on(world, poses, ordering, 1)
}

fn solve_on(world: PoseGraphWorld, poses: usize, ordering: Ordering, threads: usize) -> Summary {
    let dataset = generate_pose_graph(world, poses, 7);
    let mut p = build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let options = Options {
        ordering,
        threads,
        ..Options::default()
    };
    optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap()
}

#[test]
fn nested_dissection_reaches_the_optimum_of_amd() {
    for world in [PoseGraphWorld::Manhattan, PoseGraphWorld::Sphere] {
        let amd = solve(world, 2000, Ordering::Amd);
        let nd = solve(world, 2000, Ordering::NestedDissection);
        let used = |s: &Summary| s.ordering.as_ref().unwrap().used;
        assert_eq!(
            (used(&amd), used(&nd)),
            (Ordering::Amd, Ordering::NestedDissection)
        );
        assert_eq!(amd.iterations, nd.iterations, "{world:?}");
        let relative = (amd.final_chi2 - nd.final_chi2).abs() / amd.final_chi2;
        assert!(
            relative < 1e-9,
            "{world:?}: {} against {}",
            amd.final_chi2,
            nd.final_chi2
        );
        // A different elimination order, a different factor.
        assert_ne!(amd.factor_nonzeros, nd.factor_nonzeros, "{world:?}");
    }
}

#[test]
fn auto_analyses_both_orderings_on_a_large_graph_and_keeps_the_cheaper() {
    let large = solve(
        PoseGraphWorld::Manhattan,
        ND_MIN_BLOCKS + 5000,
        Ordering::Auto,
    );
    let report = large.ordering.unwrap();
    let [amd, nd] = report.candidates[..] else {
        panic!("two candidates: {:?}", report.candidates)
    };
    assert_eq!(
        (amd.ordering, nd.ordering),
        (Ordering::Amd, Ordering::NestedDissection)
    );
    let (amd_len, amd_flops, nd_len, nd_flops) =
        (amd.factor_entries, amd.flops, nd.factor_entries, nd.flops);
    eprintln!("AMD L {amd_len} ({amd_flops:.3e} flops), ND L {nd_len} ({nd_flops:.3e} flops)");
    // A planar graph of 25000 poses: nested dissection's factor is the far cheaper one.
    assert!(nd_flops < 0.5 * amd_flops);
    assert_eq!(report.used, Ordering::NestedDissection);
    // The estimate from the block graph's column counts against the factor kept (whose
    // supernodal storage also holds the zeros of its dense blocks).
    let kept = large.factor_nonzeros as f64;
    assert!(
        (nd_len as f64) < kept && nd_len as f64 > 0.7 * kept,
        "{nd_len} against {kept}"
    );
    // Below the threshold, AMD alone.
    let small = solve(PoseGraphWorld::Manhattan, 3000, Ordering::Auto);
    let report = small.ordering.unwrap();
    assert_eq!(report.used, Ordering::Amd);
    assert_eq!(report.candidates.len(), 1);
}

#[test]
fn a_parallel_factorisation_reaches_the_same_optimum() {
    let threads = tether::solve::available_cores().min(2);
    let one = solve(PoseGraphWorld::Sphere, 2000, Ordering::Amd);
    let many = solve_on(PoseGraphWorld::Sphere, 2000, Ordering::Amd, threads);
    assert_eq!(one.iterations, many.iterations);
    assert!((one.final_chi2 - many.final_chi2).abs() < 1e-9 * one.final_chi2);
}

#[test]
fn thread_counts_the_machine_cannot_run_are_refused_before_any_work() {
    let cores = tether::solve::available_cores();
    for threads in [0, cores + 1] {
        let options = Options {
            threads,
            ..Options::default()
        };
        assert_eq!(
            options.validate(),
            Err(tether::solve::OptionsError::Threads { threads, cores })
        );
    }
}

#[test]
fn a_factor_larger_than_the_memory_limit_is_refused_before_it_is_allocated() {
    let dataset = generate_pose_graph(PoseGraphWorld::Manhattan, 1000, 7);
    let mut p = build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let before = p.values.clone();
    let options = Options {
        memory_limit_bytes: Some(100_000),
        ..Options::default()
    };
    let error = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap_err();
    let tether::solve::SolveError::Linear(tether::linear::LinearError::FactorTooLarge {
        entries,
        factor_bytes,
        available_bytes,
    }) = error
    else {
        panic!("{error}")
    };
    assert_eq!(factor_bytes, 8 * entries as u64);
    assert_eq!(available_bytes, 100_000);
    assert!(factor_bytes > available_bytes);
    assert!(
        error.to_string().contains("more than the 100000 bytes"),
        "{error}"
    );
    // Nothing was changed.
    assert_eq!(p.values.variables(), before.variables());
    // The same problem under a limit it fits in solves.
    let fits = Options {
        memory_limit_bytes: Some(factor_bytes),
        ..Options::default()
    };
    assert!(
        optimize(&p.graph, &mut p.values, &p.fixed, &fits)
            .unwrap()
            .converged
    );
}
