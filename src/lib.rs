//! tether: full SLAM as sparse nonlinear least squares on a factor graph.
pub mod compare;
pub mod eval;
pub mod factors;
pub mod filter;
pub mod geometry;
pub mod graph;
pub mod graph_slam;
pub mod init;
pub mod io;
pub mod linear;
pub mod models;
pub mod sim;
pub mod solve;

#[cfg(test)]
mod test_support;
