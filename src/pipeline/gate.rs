//! Gate-then-add: the smoother as a loop-closure back end that survives false closures.
//!
//! A candidate loop closure `z` between poses already in the smoother is tested by its
//! innovation against the joint marginal `Σ` of the poses it names, at the current estimate:
//!
//! `d² = rᵀ (J Σ Jᵀ + Ω⁻¹)⁻¹ r`,
//!
//! with `r`, `J` the factor's residual and Jacobian and `Ω` its information. A true closure has
//! `d² ~ χ²(dim r)`; one beyond the `probability` quantile is held back. Accepted closures enter
//! with a robust kernel (DCS by default), so that a false one that falls inside the gate — two
//! poses far apart, whose relative uncertainty is large — cannot pull the estimate far and make
//! true closures fail the gate after it. Held-back closures are tested again every
//! `retest_every` updates and by [`ClosureGate::finish`], so a true closure refused while the
//! estimate was off (or before the loop that explains it was closed) is admitted once the
//! evidence agrees.
//!
//! ```
//! use tether::incremental::{Smoother, SmootherOptions};
//! use tether::pipeline::{ClosureGate, GateOptions, Replay};
//!
//! let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
//! let (mut dataset, _) = tether::io::load(&path, &Default::default()).unwrap();
//! let real = dataset.edges.len();
//! tether::sim::add_false_loop_closures(&mut dataset, 0.02, 1);
//! let replay = Replay::new(&dataset, Default::default()).unwrap();
//! let mut smoother = Smoother::new(SmootherOptions::default());
//! let mut gate = ClosureGate::new(GateOptions::default()).unwrap();
//! for n in 0..replay.len() {
//!     let step = replay.step_parts(n, &smoother).unwrap();
//!     smoother.update(step.factors, step.values, &[]).unwrap();
//!     for (edge, closure) in step.closures {
//!         gate.offer(edge, closure);
//!     }
//!     gate.update(&mut smoother).unwrap();
//! }
//! let report = gate.finish(&mut smoother).unwrap();
//! // The planted closures (the edges past `real`) are held back, every true one is admitted.
//! assert!(report.admitted.iter().all(|&e| e < real));
//! assert!(!report.held_back.is_empty() && report.held_back.iter().all(|&e| e >= real));
//! ```

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

use crate::eval::chi_square_quantile;
use crate::graph::{FactorError, FactorGraph, RobustKernel};
use crate::incremental::{Smoother, SmootherError};

/// Settings of the [`ClosureGate`].
#[derive(Clone, Debug)]
pub struct GateOptions {
    /// The χ² probability whose quantile (of the residual's dimension) bounds `d²`.
    pub probability: f64,
    /// The kernel an admitted closure enters with.
    pub kernel: AdmittedKernel,
    /// Held-back closures are tested again every this many [`ClosureGate::update`]s (0: only
    /// by [`ClosureGate::finish`]).
    pub retest_every: usize,
}

impl Default for GateOptions {
    fn default() -> Self {
        GateOptions {
            probability: 0.9999,
            kernel: AdmittedKernel::DcsPerDimension(2.0),
            retest_every: 50,
        }
    }
}

/// The robust kernel of an admitted closure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AdmittedKernel {
    /// Plain least squares.
    None,
    /// DCS with `φ` this many times the closure's residual dimension: full weight while its
    /// `s = rᵀΩr` stays below `φ`, `(2φ/(φ + s))²` beyond.
    DcsPerDimension(f64),
    /// This kernel.
    Kernel(RobustKernel),
}

/// Why the gate cannot be built or cannot test a closure.
#[derive(Debug, Error)]
pub enum GateError {
    /// `probability` outside (0, 1).
    #[error("gate probability {0}: expected a value in (0, 1)")]
    Probability(f64),
    /// A candidate graph does not hold exactly one factor.
    #[error("a candidate closure is one factor, found a graph of {0}")]
    NotOneFactor(usize),
    /// A candidate names a variable the smoother has no value for.
    #[error("a candidate closure names variable {0}, which the smoother does not have")]
    UnknownVariable(crate::graph::Key),
    /// The candidate could not be linearised.
    #[error("the candidate closure cannot be linearised: {0}")]
    Factor(#[from] FactorError),
    /// The smoother refused the marginal or the update.
    #[error(transparent)]
    Smoother(#[from] SmootherError),
    /// `J Σ Jᵀ + Ω⁻¹` is singular (a zero information, or a degenerate marginal).
    #[error("the innovation covariance of a candidate closure is singular")]
    Singular,
}

/// What the gate decided over the whole run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GateReport {
    /// The tags of the admitted closures, in order of admission.
    pub admitted: Vec<usize>,
    /// The tags of the closures still held back.
    pub held_back: Vec<usize>,
    /// Closures admitted on a retest after being held back once.
    pub readmitted: usize,
    /// Innovation tests run.
    pub tests: usize,
}

/// `d² = rᵀ (J Σ Jᵀ + Ω⁻¹)⁻¹ r` of the one factor in `candidate` at `smoother`'s estimate,
/// `Σ` the joint marginal of the variables it names (module docs).
pub fn innovation_distance(smoother: &Smoother, candidate: &FactorGraph) -> Result<f64, GateError> {
    let factor = match candidate.len() {
        1 => candidate.factors().next().expect("one factor"),
        n => return Err(GateError::NotOneFactor(n)),
    };
    let keys = factor.keys();
    let vars = keys
        .iter()
        .map(|&k| smoother.value(k).ok_or(GateError::UnknownVariable(k)))
        .collect::<Result<Vec<_>, _>>()?;
    let d = factor.residual_dim();
    let n: usize = vars.iter().map(|v| v.dim()).sum();
    let (mut r, mut j) = (vec![0.0; d], vec![0.0; d * n]);
    factor.linearize(&vars, &mut r, &mut j)?;
    let j = DMatrix::from_column_slice(d, n, &j);
    let sigma = smoother.joint_marginal(keys)?;
    let covariance = DMatrix::from_column_slice(d, d, factor.information())
        .try_inverse()
        .ok_or(GateError::Singular)?;
    let s = &j * sigma * j.transpose() + covariance;
    let r = DVector::from_vec(r);
    let d2 = s.cholesky().ok_or(GateError::Singular)?.solve(&r).dot(&r);
    Ok(d2)
}

/// The gate-then-add recipe as a type: candidates are [`offer`](Self::offer)ed with a tag of
/// the caller's choice (an edge index, say), [`update`](Self::update) tests them against the
/// smoother and adds the admitted ones (module docs).
pub struct ClosureGate {
    options: GateOptions,
    /// Offered since the last update: (tag, the closure).
    fresh: Vec<(usize, FactorGraph)>,
    /// Held back, with whether they were tested before.
    held: Vec<(usize, FactorGraph)>,
    updates: usize,
    report: GateReport,
}

impl ClosureGate {
    /// A gate with `options`, checked.
    pub fn new(options: GateOptions) -> Result<Self, GateError> {
        if !(options.probability > 0.0 && options.probability < 1.0) {
            return Err(GateError::Probability(options.probability));
        }
        Ok(ClosureGate {
            options,
            fresh: Vec::new(),
            held: Vec::new(),
            updates: 0,
            report: GateReport::default(),
        })
    }

    /// Queues `closure` (a graph of one factor between variables the smoother has, or will
    /// have by the next [`update`](Self::update)) under `tag`.
    pub fn offer(&mut self, tag: usize, closure: FactorGraph) {
        self.fresh.push((tag, closure));
    }

    /// Tests the closures offered since the last update (and, every `retest_every` updates,
    /// the held-back ones) and adds the admitted ones to `smoother` in one update. A test that
    /// fails (a candidate on a variable the smoother lacks, a singular innovation) changes
    /// nothing and keeps every candidate queued; an update the smoother refuses leaves the
    /// smoother as it was but drops this round's admitted closures (they moved into it).
    pub fn update(&mut self, smoother: &mut Smoother) -> Result<(), GateError> {
        self.updates += 1;
        let retest =
            self.options.retest_every > 0 && self.updates.is_multiple_of(self.options.retest_every);
        self.test(smoother, retest)
    }

    /// Tests every held-back closure once more (and any offered since the last update), adds
    /// the admitted ones, and reports the whole run.
    pub fn finish(mut self, smoother: &mut Smoother) -> Result<GateReport, GateError> {
        self.test(smoother, true)?;
        self.report.held_back = self.held.iter().map(|(tag, _)| *tag).collect();
        Ok(self.report)
    }

    /// What was decided so far (`held_back` is filled by [`finish`](Self::finish)).
    pub fn report(&self) -> &GateReport {
        &self.report
    }

    fn test(&mut self, smoother: &mut Smoother, retest: bool) -> Result<(), GateError> {
        let (probability, kernel) = (self.options.probability, self.options.kernel);
        // The verdict, and the kernel the closure enters with.
        let gate = |candidate: &FactorGraph| -> Result<Option<Option<RobustKernel>>, GateError> {
            let dim = candidate.factors().next().map_or(1, |f| f.residual_dim());
            let bound = chi_square_quantile(probability, dim as f64);
            let admitted = innovation_distance(smoother, candidate)? <= bound;
            Ok(admitted.then_some(match kernel {
                AdmittedKernel::None => None,
                AdmittedKernel::DcsPerDimension(k) => Some(RobustKernel::Dcs(k * dim as f64)),
                AdmittedKernel::Kernel(k) => Some(k),
            }))
        };
        // Decide first (nothing changes on an error), then add.
        let mut verdicts = Vec::new();
        for (_, c) in &self.fresh {
            verdicts.push(gate(c)?);
        }
        let mut old_verdicts = Vec::new();
        if retest {
            for (_, c) in &self.held {
                old_verdicts.push(gate(c)?);
            }
        }
        let mut admitted = FactorGraph::new();
        let mut tags = Vec::new();
        let mut readmitted = 0;
        let fresh = std::mem::take(&mut self.fresh);
        let mut held = Vec::new();
        for ((tag, c), verdict) in fresh.into_iter().zip(verdicts.iter().copied()) {
            if let Some(kernel) = verdict {
                admitted.append(with_kernel(c, kernel));
                tags.push(tag);
            } else {
                held.push((tag, c));
            }
        }
        let previously = std::mem::take(&mut self.held);
        if retest {
            for ((tag, c), verdict) in previously.into_iter().zip(old_verdicts.iter().copied()) {
                if let Some(kernel) = verdict {
                    admitted.append(with_kernel(c, kernel));
                    tags.push(tag);
                    readmitted += 1;
                } else {
                    held.push((tag, c));
                }
            }
        } else {
            held.extend(previously);
        }
        let tests = verdicts.len() + old_verdicts.len();
        if !admitted.is_empty() {
            smoother.update(admitted, Default::default(), &[])?;
        }
        self.held = held;
        self.report.admitted.extend(tags);
        self.report.readmitted += readmitted;
        self.report.tests += tests;
        Ok(())
    }
}

/// `closure` with `kernel` as its factors' own (it travels with them into the smoother).
fn with_kernel(mut closure: FactorGraph, kernel: Option<RobustKernel>) -> FactorGraph {
    let ids: Vec<_> = closure.ids().collect();
    for id in ids {
        closure
            .set_factor_kernel(id, kernel)
            .expect("the id is the graph's");
    }
    closure
}
