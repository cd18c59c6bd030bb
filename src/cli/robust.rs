//! `--robust` values: a kernel for every edge (`huber:1.345`) or for one factor type
//! (`PointInPoseSE2=cauchy`, with the type names the summary prints).

use std::str::FromStr;

use tether::factors::RobustKernel;
use tether::graph::FactorGraph;

#[derive(Clone, Debug)]
pub struct RobustSpec {
    /// `None`: every factor.
    pub factor_type: Option<String>,
    pub kernel: RobustKernel,
}

impl FromStr for RobustSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (factor_type, kernel) = match s.split_once('=') {
            Some((t, k)) if !t.is_empty() => (Some(t.to_owned()), k),
            Some(_) => return Err(format!("expected TYPE=KERNEL, found `{s}`")),
            None => (None, s),
        };
        Ok(Self {
            factor_type,
            kernel: kernel.parse()?,
        })
    }
}

/// Applies the specs in order (a later one overrides an earlier one on the same factors).
pub fn apply(graph: &mut FactorGraph, specs: &[RobustSpec]) -> Result<(), String> {
    for spec in specs {
        match &spec.factor_type {
            None => graph.set_robust_kernel_all(Some(spec.kernel)),
            Some(name) => {
                if !graph.set_robust_kernel_by_name(name, Some(spec.kernel)) {
                    return Err(format!(
                        "--robust {name}=…: the graph has no factor of type {name} (its types: {})",
                        graph.type_names().join(", ")
                    ));
                }
            }
        }
    }
    Ok(())
}
