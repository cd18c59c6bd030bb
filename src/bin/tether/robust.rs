//! `--robust` values: a kernel for every edge (`huber:1.345`), for one factor type
//! (`PointInPoseSE2=cauchy`, with the type names the summary prints), or for the loop closures
//! (`loop-closures=dcs:1`: every relative-pose edge between non-consecutive pose ids, so that
//! odometry of the same type keeps plain least squares).

use std::str::FromStr;

use tether::factors::RobustKernel;
use tether::graph::FactorGraph;
use tether::pipeline::Problem;

/// The selector of the loop closures.
const LOOP_CLOSURES: &str = "loop-closures";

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
            kernel: kernel
                .parse()
                .map_err(|e: tether::graph::ParseKernelError| e.to_string())?,
        })
    }
}

/// Applies the specs in order (a later one overrides an earlier one on the same factors);
/// returns a warning for each spec that matched no factor (`loop-closures` on a graph without
/// any). A type the graph does not have is an error.
pub fn apply(problem: &mut Problem, specs: &[RobustSpec]) -> Result<Vec<String>, String> {
    let graph: &mut FactorGraph = &mut problem.graph;
    let mut warnings = Vec::new();
    for spec in specs {
        match &spec.factor_type {
            None => graph.set_robust_kernel_all(Some(spec.kernel)),
            Some(name) if name == LOOP_CLOSURES => {
                if problem.loop_closures.is_empty() {
                    warnings.push(format!(
                        "--robust {LOOP_CLOSURES}={}: the graph has no loop closures (relative-pose edges between non-consecutive ids): the kernel is on no factor",
                        spec.kernel
                    ));
                }
                for &id in &problem.loop_closures {
                    graph
                        .set_factor_kernel(id, Some(spec.kernel))
                        .expect("the problem's loop closures are in its graph");
                }
            }
            Some(name) => {
                if !graph.set_robust_kernel_by_name(name, Some(spec.kernel)) {
                    return Err(format!(
                        "--robust {name}=…: the graph has no factor of type {name} (its types: {}, or {LOOP_CLOSURES})",
                        graph.type_names().join(", ")
                    ));
                }
            }
        }
    }
    Ok(warnings)
}
