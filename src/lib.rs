//! tether: full SLAM as sparse nonlinear least squares on a factor graph.
#![warn(missing_docs)]
pub use nalgebra;
pub use sprs;

pub mod calibrate;
pub mod certify;
pub mod dataset;
pub mod eval;
pub mod experiments;
pub mod factors;
pub mod filter;
pub mod geometry;
pub mod graph;
pub mod guide;
pub mod incremental;
pub mod init;
pub mod io;
pub mod linear;
pub mod localize;
pub mod models;
pub mod pipeline;
pub mod sim;
pub mod solve;

#[cfg(test)]
mod test_support;

/// The README's Rust examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
