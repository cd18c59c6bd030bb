//! Incremental smoothing: a factor graph that grows at every step of a robot's run, with its
//! estimate kept current by refactoring only what changed (the iSAM2 algorithm of Kaess et al.,
//! 2012, on a Bayes tree of dense supernodal cliques).
//!
//! - [`Smoother`] owns the graph, the linearisation point and the tree;
//!   [`Smoother::update`] adds factors and values and removes factors; [`Smoother::value`],
//!   [`Smoother::estimate`], [`Smoother::marginal_covariance`] and
//!   [`Smoother::joint_marginal`] read it.
//! - [`SmootherOptions`] carries ISAM2's knobs (relinearisation threshold and skip, wildfire
//!   threshold, extra iterations); [`UpdateReport`] says what an update did and where its time
//!   went.

mod bayes_tree;
mod front;
mod options;
mod ordering;
mod smoother;
mod tree_covariance;

pub use options::{SmootherOptions, UpdateReport, UpdateTiming};
pub use smoother::{Smoother, SmootherError, TreeStats};
