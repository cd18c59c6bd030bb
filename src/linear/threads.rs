//! The threads of tether's own one-off work (orderings weighed side by side, the chordal
//! start's overlapped factorisations, the objectives): how many cores it may use, the cap an
//! explicit `--threads` puts on them, and running two independent jobs at once.

/// The most threads tether runs at once ([`limit_threads`]; unlimited unless set).
static THREAD_LIMIT: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(usize::MAX);

/// The cores this process may use: `std::thread::available_parallelism` (1 if unknown),
/// capped by [`limit_threads`]. The first is asked once per process: on Linux it reads the
/// cgroup quota files and the affinity mask each time (about 0.3 ms of a 6-ms solve of
/// SE-Sync's intel, whose ordering asks it).
pub fn available_cores() -> usize {
    static HARDWARE: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    let hardware =
        *HARDWARE.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    hardware.min(THREAD_LIMIT.load(std::sync::atomic::Ordering::Relaxed))
}

/// Caps, for the rest of the process, the threads of the work that does not take
/// [`crate::solve::Options::threads`]: the two orderings weighed side by side, the chordal
/// start's overlapped factorisations and the objectives evaluated together, whose results do
/// not depend on it; and faer's global parallelism, which the certificate's and the
/// staircase's sparse solves and the SDP oracle's dense path use (all cores unless capped;
/// their last digits may differ between 1 and more threads). With a limit of 1 everything
/// runs on the calling thread (the CLI sets it from an explicit `--threads`).
pub fn limit_threads(limit: usize) {
    let limit = limit.max(1);
    THREAD_LIMIT.store(limit, std::sync::atomic::Ordering::Relaxed);
    faer::set_global_parallelism(if limit > 1 {
        faer::Par::rayon(limit)
    } else {
        faer::Par::Seq
    });
}

/// Runs the independent `a` and `b` and returns both results: `a` on a second thread when
/// `concurrent` and the machine has two cores, else one after the other. For one-off work on
/// large problems (orderings, analyses, factorisations that do not depend on each other); the
/// results are the same either way.
pub(crate) fn join<A: Send, B>(
    concurrent: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B,
) -> (A, B) {
    if !concurrent || available_cores() < 2 {
        let a = a();
        return (a, b());
    }
    std::thread::scope(|scope| {
        let a = scope.spawn(a);
        let b = b();
        match a.join() {
            Ok(a) => (a, b),
            Err(panic) => std::panic::resume_unwind(panic),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::join;

    #[test]
    fn join_returns_both_results_concurrently_or_not() {
        let data: Vec<u64> = (1..=1000).collect();
        for concurrent in [false, true] {
            let (sum, max) = join(
                concurrent,
                || data.iter().sum::<u64>(),
                || data.iter().copied().max(),
            );
            assert_eq!(
                (sum, max),
                (500_500, Some(1000)),
                "concurrent: {concurrent}"
            );
        }
    }

    #[test]
    #[should_panic(expected = "from the second thread")]
    fn join_passes_on_a_panic_of_the_second_thread() {
        let fails = |x: u32| -> u32 {
            assert!(x == 0, "from the second thread");
            x
        };
        let _ = join(true, || fails(1), || 1);
    }
}
