//! Gauss-Newton and Levenberg-Marquardt over a [`FactorGraph`](crate::graph::FactorGraph):
//! linearise every factor, assemble `H δ = −g`, factor with the reused symbolic Cholesky,
//! retract `x ⊞ δ`, and repeat until a stopping rule holds.

mod gauge;
mod optimizer;
mod options;
mod step;
mod summary;

pub use gauge::{Gauge, GaugeChoice, PinnedDirections, choose_gauge};
pub use optimizer::{SolveError, Solver, marginal_covariances, optimize, optimize_with};
pub use options::{Algorithm, NonFinitePolicy, Options, OptionsError};
pub use summary::{DroppedFactor, IterationRecord, StopReason, Summary, Timings};
