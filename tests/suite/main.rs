//! The integration tests, one binary: each module was once a file of its own under `tests/`.
//! One binary links the crate once, where 32 linked it 32 times (a fresh clone's build of the
//! tests took most of its `cargo test`). The tests that set process-wide state (`thread_limit`),
//! include the build script (`build_script`) or need feature `sdp` (`certify_sdp`) keep their own.

mod common;

mod certify;
mod cli;
mod ekf_slam;
mod fastslam;
mod fuzz_replay;
mod gauge;
mod gnc;
mod graph_editing;
mod graph_slam;
mod incremental;
mod incremental_shared;
mod inertial;
mod init_auto;
mod io_formats;
mod linear_system;
mod localize;
mod localize_laser;
mod loop_closure_backend;
mod observability;
mod ordering;
mod pinned_optima;
mod pipeline;
mod properties;
mod recorded_logs;
mod robust;
mod seif;
mod shared_datasets;
mod solver;
mod step_strategies;
mod ukf_slam;
mod unscented;
mod user_factor;
mod user_variable;
