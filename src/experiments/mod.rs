//! The lazy-against-proactive experiments of the lecture notes, built on the library's parts:
//! batch and incremental GraphSLAM over a simulated run ([`graph_slam`]), and the comparison
//! of GraphSLAM with the filters on identical data ([`compare`]).

pub mod compare;
pub mod graph_slam;
