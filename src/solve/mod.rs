//! Gauss-Newton and Levenberg-Marquardt over a [`FactorGraph`](crate::graph::FactorGraph):
//! linearise every factor, assemble `H δ = −g`, factor with the reused symbolic Cholesky,
//! retract `x ⊞ δ`, and repeat until a stopping rule holds.

mod error;
mod export;
mod gauge;
mod iteration;
mod linearization;
mod marginals;
mod observability;
mod optimizer;
mod options;
mod step;
mod summary;
mod workspace;

pub use crate::linear::available_cores;
pub use error::SolveError;
pub use export::{LinearSystem, column_matrix, write_matrix_market};
pub use gauge::{Gauge, GaugeChoice, PinnedDirections, choose_gauge};
pub use linearization::WeightedLinearization;
pub use marginals::{Marginals, marginal_covariances};
pub use observability::{FreeDirection, free_directions};
pub use optimizer::{Solver, optimize, optimize_with};
pub use options::{Algorithm, NonFinitePolicy, Options, OptionsError};
pub use summary::{DroppedFactor, IterationRecord, OrderingReport, StopReason, Summary, Timings};
