//! tether: full SLAM as sparse nonlinear least squares on a factor graph.
pub mod factors;
pub mod geometry;
pub mod graph;
pub mod linear;

#[cfg(test)]
mod test_support;
