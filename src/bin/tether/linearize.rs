//! `tether linearize`: the linear system of a graph at the file's values or at the optimum,
//! written as Matrix Market files (general coordinate form) for SciPy, MATLAB or Julia.

use std::path::{Path, PathBuf};

use tether::factors::ResidualConvention;
use tether::io::{self, Format, InformationPolicy};
use tether::pipeline;
use tether::solve::{Gauge, LinearSystem, Options, column_matrix, optimize, write_matrix_market};

use crate::load;

/// Arguments of `tether linearize`.
#[derive(clap::Args)]
pub struct LinearizeArgs {
    input: PathBuf,
    /// Write `H = JᵀΩJ` (both triangles) here.
    #[arg(long)]
    hessian: Option<PathBuf>,
    /// Write the Jacobian `J` (residual rows × free unknowns) here.
    #[arg(long)]
    jacobian: Option<PathBuf>,
    /// Write the gradient `g = JᵀΩr` (n × 1) here.
    #[arg(long)]
    gradient: Option<PathBuf>,
    /// Write the block-diagonal information `Ω` of the residual rows here.
    #[arg(long)]
    omega: Option<PathBuf>,
    /// Linearise at the optimum (Levenberg-Marquardt from the file's values) instead of at
    /// the file's values.
    #[arg(long)]
    at_optimum: bool,
    #[arg(long, value_enum, default_value_t = ResidualConvention::G2o)]
    residual: ResidualConvention,
    /// What to do with information matrices that are not positive definite.
    #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
    information: InformationPolicy,
    /// The input's format when its content cannot tell (EDGE2 lines alone: TORO or iSAM).
    #[arg(long, value_enum)]
    format: Option<Format>,
}

/// Loads, linearises, and writes the requested matrices (each atomically, after all of them
/// were computed: a file that does not load writes nothing).
pub fn run(args: &LinearizeArgs) -> Result<(), String> {
    let input = args.input.as_path();
    let at = |e: &dyn std::fmt::Display| format!("{}: {e}", input.display());
    let (dataset, _) = load(input, args.information, args.format)?;
    let mut problem = pipeline::build_problem(&dataset, args.residual).map_err(|e| at(&e))?;
    if args.at_optimum {
        let s = optimize(
            &problem.graph,
            &mut problem.values,
            &problem.fixed,
            &Options::default(),
        )
        .map_err(|e| at(&e))?;
        say!(
            "optimised: chi2 {:.10e} in {} iterations",
            s.final_chi2,
            s.iterations
        );
    }
    let system = LinearSystem::at(
        &problem.graph,
        &problem.values,
        &problem.fixed,
        &Gauge::Auto,
    )
    .map_err(|e| at(&e))?;
    say!(
        "{}: {} residual rows, {} unknowns, H {} nonzeros (both triangles)",
        input.display(),
        system.jacobian.rows(),
        system.hessian.cols(),
        system.hessian.nnz()
    );
    let gradient = column_matrix(&system.gradient);
    let outputs = [
        (&args.hessian, &system.hessian, "H"),
        (&args.jacobian, &system.jacobian, "J"),
        (&args.gradient, &gradient, "g"),
        (&args.omega, &system.information, "Ω"),
    ];
    for (path, matrix, name) in outputs {
        let Some(path) = path else { continue };
        write(path, matrix)?;
        say!(
            "wrote {name} ({} × {}, {} entries) to {}",
            matrix.rows(),
            matrix.cols(),
            matrix.nnz(),
            path.display()
        );
    }
    Ok(())
}

fn write(path: &Path, matrix: &sprs::CsMat<f64>) -> Result<(), String> {
    io::write_atomically(path, |out| write_matrix_market(out, matrix))
        .map_err(|e| format!("{}: cannot write: {e}", path.display()))
}
