//! Writing g2o and TORO files: the vertices (with new values if given) and every edge.

use std::io::{self, Write};
use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion};

use super::atomic::write_atomically;
use crate::dataset::{
    Dataset, Edge, Format, Measurement, Vertex, VertexValue, symmetric_from_upper,
    upper_from_symmetric,
};
use crate::graph::{FactorGraph, Key, Values, Variable};

/// Shortest text that reads back to the same f64 (exponent form for very small/large magnitudes).
fn num(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-5..1e16).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn join(values: &[f64]) -> String {
    values.iter().map(|&v| num(v)).collect::<Vec<_>>().join(" ")
}

fn variable_value(v: &Variable) -> Option<VertexValue> {
    match v {
        // g2o has no vertex of a free vector: such values are not written back.
        Variable::Vector(_) => None,
        Variable::Pose2(p) => Some(VertexValue::SE2([p.t.x, p.t.y, p.theta])),
        Variable::Point2(p) => Some(VertexValue::XY([p.x, p.y])),
        Variable::Point3(p) => Some(VertexValue::XYZ([p.x, p.y, p.z])),
        Variable::Pose3(p) => {
            let q = p.rotation;
            Some(VertexValue::SE3([
                p.translation.x,
                p.translation.y,
                p.translation.z,
                q.i,
                q.j,
                q.k,
                q.w,
            ]))
        }
    }
}

/// `x y z qx qy qz qw` → `x y z roll pitch yaw`.
fn quaternion_pose_to_euler(p: &[f64; 7]) -> [f64; 6] {
    let q = UnitQuaternion::new_normalize(Quaternion::new(p[6], p[3], p[4], p[5]));
    let (r, pi, y) = q.euler_angles();
    [p[0], p[1], p[2], r, pi, y]
}

fn write_vertex(w: &mut dyn Write, format: Format, id: u64, value: &VertexValue) -> io::Result<()> {
    match (format, value) {
        (Format::G2o, VertexValue::SE2(p)) => writeln!(w, "VERTEX_SE2 {id} {}", join(p)),
        (Format::G2o, VertexValue::SE3(p)) => writeln!(w, "VERTEX_SE3:QUAT {id} {}", join(p)),
        (Format::G2o, VertexValue::XY(p)) => writeln!(w, "VERTEX_XY {id} {}", join(p)),
        (Format::G2o, VertexValue::XYZ(p)) => writeln!(w, "VERTEX_TRACKXYZ {id} {}", join(p)),
        (Format::Toro, VertexValue::XYZ(_)) => Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "TORO has no 3D point vertices (VERTEX_TRACKXYZ): write g2o instead",
        )),
        (Format::Toro, VertexValue::XY(_)) => Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "TORO has no landmark vertices (VERTEX_XY): write g2o instead",
        )),
        (Format::Toro, VertexValue::SE2(p)) => writeln!(w, "VERTEX2 {id} {}", join(p)),
        (Format::Isam, _) => Ok(()), // iSAM files carry measurements only
        (Format::Toro, VertexValue::SE3(p)) => {
            writeln!(w, "VERTEX3 {id} {}", join(&quaternion_pose_to_euler(p)))
        }
    }
}

/// The row-major upper triangle of `R` with `Ω = Rᵀ R` (iSAM's square-root information).
fn sqrt_information<const N: usize, const U: usize>(upper: &[f64; U]) -> io::Result<[f64; U]> {
    let l = symmetric_from_upper::<N>(upper)
        .cholesky()
        .ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                "an information matrix is not positive definite",
            )
        })?
        .l();
    let mut out = [0.0; U];
    upper_from_symmetric::<N>(&l.transpose(), &mut out); // reads the upper triangle only
    Ok(out)
}

/// How a dataset's ids are written: iSAM numbers landmarks and points apart from the poses.
struct Numbering {
    /// The first id past the poses' ([`Dataset::isam_point_base`]).
    point_base: u64,
    /// Whether the landmarks' ids are past the poses' (a dataset read from iSAM), so that
    /// iSAM gets its numbers back; otherwise (a g2o file) the ids are the numbers.
    landmarks_past_poses: bool,
    /// The identity sensor offset g2o's `EDGE_SE3_TRACKXYZ` needs for iSAM's points.
    identity_offset: Option<u64>,
}

impl Numbering {
    fn landmark_number(&self, id: u64) -> u64 {
        if self.landmarks_past_poses {
            id - self.point_base
        } else {
            id
        }
    }
}

/// One edge as its `format`'s line; an edge kind the format has no line for is an
/// `InvalidInput` error that names the format to write instead.
fn write_edge(w: &mut dyn Write, format: Format, e: &Edge, ids: &Numbering) -> io::Result<()> {
    match format {
        Format::G2o => write_g2o_edge(w, e, ids),
        Format::Toro => write_toro_edge(w, e),
        Format::Isam => write_isam_edge(w, e, ids),
    }
}

/// An `InvalidInput` error: `message` says which format to write instead.
fn unwritable(message: &'static str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message)
}

/// One edge as a g2o line (g2o has a line for every edge kind).
fn write_g2o_edge(w: &mut dyn Write, e: &Edge, ids: &Numbering) -> io::Result<()> {
    let (a, b) = (e.from, e.to);
    match &e.measurement {
        Measurement::SE2 { pose, information } => {
            writeln!(w, "EDGE_SE2 {a} {b} {} {}", join(pose), join(information))
        }
        Measurement::SE3 { pose, information } => writeln!(
            w,
            "EDGE_SE3:QUAT {a} {b} {} {}",
            join(pose),
            join(information)
        ),
        Measurement::SE2XY { point, information } => writeln!(
            w,
            "EDGE_SE2_XY {a} {b} {} {}",
            join(point),
            join(information)
        ),
        Measurement::BearingRange {
            bearing,
            range,
            sigma_bearing,
            sigma_range,
        } => write_bearing_range(w, a, b, [*bearing, *range, *sigma_bearing, *sigma_range]),
        Measurement::PriorSE2 { pose, information } => {
            writeln!(w, "EDGE_PRIOR_SE2 {a} {} {}", join(pose), join(information))
        }
        Measurement::PriorSE2XY { point, information } => writeln!(
            w,
            "EDGE_PRIOR_SE2_XY {a} {} {}",
            join(point),
            join(information)
        ),
        Measurement::BearingSE2XY {
            bearing,
            information,
        } => writeln!(
            w,
            "EDGE_BEARING_SE2_XY {a} {b} {}",
            join(&[*bearing, *information])
        ),
        Measurement::SE3XYZ {
            offset,
            point,
            information,
        } => writeln!(
            w,
            "EDGE_SE3_TRACKXYZ {a} {b} {offset} {} {}",
            join(point),
            join(information)
        ),
        Measurement::PriorSE3 {
            offset,
            pose,
            information,
        } => writeln!(
            w,
            "EDGE_SE3_PRIOR {a} {offset} {} {}",
            join(pose),
            join(information)
        ),
        Measurement::PointInPose3 { point, information } => writeln!(
            w,
            "EDGE_SE3_TRACKXYZ {a} {b} {} {} {}",
            ids.identity_offset
                .expect("set when the dataset has such points"),
            join(point),
            join(information)
        ),
    }
}

/// `BR a b bearing range σ_bearing σ_range` (g2o's and TORO's bearing-range line).
fn write_bearing_range(w: &mut dyn Write, a: u64, b: u64, values: [f64; 4]) -> io::Result<()> {
    writeln!(w, "BR {a} {b} {}", join(&values))
}

/// One edge as a TORO line: poses (`EDGE2`, `EDGE3`) and bearing-range sightings.
fn write_toro_edge(w: &mut dyn Write, e: &Edge) -> io::Result<()> {
    let (a, b) = (e.from, e.to);
    match &e.measurement {
        Measurement::SE2 {
            pose,
            information: i,
        } => writeln!(
            w,
            "EDGE2 {a} {b} {} {}",
            join(pose),
            join(&[i[0], i[1], i[3], i[5], i[2], i[4]])
        ),
        Measurement::SE3 { pose, information } => writeln!(
            w,
            "EDGE3 {a} {b} {} {}",
            join(&quaternion_pose_to_euler(pose)),
            join(information)
        ),
        Measurement::BearingRange {
            bearing,
            range,
            sigma_bearing,
            sigma_range,
        } => write_bearing_range(w, a, b, [*bearing, *range, *sigma_bearing, *sigma_range]),
        Measurement::PointInPose3 { .. } => Err(unwritable(
            "TORO has no 3D point edges (POINT3): write g2o or iSAM instead",
        )),
        Measurement::SE2XY { .. } => Err(unwritable(
            "TORO has no landmark edges (EDGE_SE2_XY): write g2o instead",
        )),
        Measurement::PriorSE2 { .. }
        | Measurement::PriorSE2XY { .. }
        | Measurement::BearingSE2XY { .. }
        | Measurement::SE3XYZ { .. }
        | Measurement::PriorSE3 { .. } => Err(no_prior_or_bearing()),
    }
}

/// TORO's and iSAM's refusal of the g2o-only edges.
fn no_prior_or_bearing() -> io::Error {
    unwritable("TORO and iSAM have no prior or bearing-only edges: write g2o instead")
}

/// One edge as an iSAM line, its information as the square-root information iSAM writes.
fn write_isam_edge(w: &mut dyn Write, e: &Edge, ids: &Numbering) -> io::Result<()> {
    let (a, b) = (e.from, e.to);
    match &e.measurement {
        Measurement::SE2 { pose, information } => writeln!(
            w,
            "ODOMETRY {a} {b} {} {}",
            join(pose),
            join(&sqrt_information::<3, 6>(information)?)
        ),
        Measurement::SE2XY { point, information } => writeln!(
            w,
            "LANDMARK {a} {} {} {}",
            ids.landmark_number(b),
            join(point),
            join(&sqrt_information::<2, 3>(information)?)
        ),
        Measurement::SE3 { pose, information } => writeln!(
            w,
            "EDGE3 {a} {b} {} {}",
            join(&quaternion_pose_to_euler(pose)),
            join(&sqrt_information::<6, 21>(information)?)
        ),
        Measurement::PointInPose3 { point, information } => writeln!(
            w,
            "POINT3 {a} {} {} {}",
            b - ids.point_base,
            join(point),
            join(&sqrt_information::<3, 6>(information)?)
        ),
        Measurement::BearingRange { .. } => Err(unwritable(
            "iSAM has no bearing-range lines (BR): write g2o or TORO instead",
        )),
        Measurement::PriorSE2 { .. }
        | Measurement::PriorSE2XY { .. }
        | Measurement::BearingSE2XY { .. }
        | Measurement::SE3XYZ { .. }
        | Measurement::PriorSE3 { .. } => Err(no_prior_or_bearing()),
    }
}

/// Writes `dataset` in `format`; vertices take their value from `values` where it has them.
/// A dataset without vertex lines gets one vertex per variable of `values`.
pub fn write_dataset(
    w: &mut dyn Write,
    dataset: &Dataset,
    values: Option<&Values>,
    format: Format,
) -> io::Result<()> {
    // iSAM's offset-free points become g2o points seen through an identity sensor offset.
    let identity_offset = (format == Format::G2o
        && dataset
            .edges
            .iter()
            .any(|e| matches!(e.measurement, Measurement::PointInPose3 { .. })))
    .then(|| dataset.offsets.iter().map(|o| o.id + 1).max().unwrap_or(0));
    if let Some(id) = identity_offset {
        writeln!(w, "PARAMS_SE3OFFSET {id} 0 0 0 0 0 0 1")?;
    }
    let point_base = dataset.isam_point_base();
    // iSAM numbers landmarks apart from poses: a dataset read from iSAM has them past the
    // poses (id = base + number) and gets its numbers back; one whose landmarks have ids
    // among the poses' (a g2o file) keeps those ids as the numbers.
    let ids = Numbering {
        point_base,
        landmarks_past_poses: dataset
            .edges
            .iter()
            .filter(|e| matches!(e.measurement, Measurement::SE2XY { .. }))
            .all(|e| e.to >= point_base),
        identity_offset,
    };
    if !dataset.offsets.is_empty() {
        if format != Format::G2o {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "only g2o has sensor offsets (PARAMS_SE3OFFSET): write g2o instead",
            ));
        }
        for o in &dataset.offsets {
            writeln!(w, "PARAMS_SE3OFFSET {} {}", o.id, join(&o.pose))?;
        }
    }
    if dataset.vertices.is_empty()
        && let Some(values) = values
    {
        let mut keys: Vec<Key> = values.keys().to_vec();
        keys.sort();
        for k in keys {
            if let Some(v) = values.get(k).and_then(variable_value) {
                write_vertex(w, format, k.0, &v)?;
            }
        }
    }
    for v in &dataset.vertices {
        let value = values
            .and_then(|vals| vals.get(Key(v.id)))
            .and_then(variable_value)
            .unwrap_or(v.value);
        write_vertex(w, format, v.id, &value)?;
    }
    // Landmarks the file left to their first sighting: g2o gets their values as VERTEX_XY;
    // TORO has no point vertex (readers start them from the sightings again).
    if !dataset.vertices.is_empty()
        && format == Format::G2o
        && let Some(values) = values
    {
        let listed: std::collections::HashSet<u64> =
            dataset.vertices.iter().map(|v| v.id).collect();
        let mut extra: Vec<u64> = dataset
            .edges
            .iter()
            .filter(|e| e.measurement.is_landmark() && !listed.contains(&e.to))
            .map(|e| e.to)
            .collect();
        extra.sort_unstable();
        extra.dedup();
        for id in extra {
            if let Some(v) = values.get(Key(id)).and_then(variable_value) {
                write_vertex(w, format, id, &v)?;
            }
        }
    }
    for e in &dataset.edges {
        write_edge(w, format, e, &ids)?;
    }
    if !dataset.fixed.is_empty() && format == Format::G2o {
        let ids: Vec<String> = dataset.fixed.iter().map(|id| id.to_string()).collect();
        writeln!(w, "FIX {}", ids.join(" "))?;
    }
    Ok(())
}

/// Writes the dataset to `path` atomically (temporary file + rename).
pub fn save(
    path: &Path,
    dataset: &Dataset,
    values: Option<&Values>,
    format: Format,
) -> io::Result<()> {
    write_atomically(path, |w| write_dataset(w, dataset, values, format))
}

/// Why a graph built in code cannot be written as a file.
#[derive(Debug, thiserror::Error)]
pub enum SaveGraphError {
    /// Factors whose type has no g2o record.
    #[error(
        "{count} factor(s) have no g2o record and cannot be written (types: {})",
        types.join(", ")
    )]
    NotWritable {
        /// How many.
        count: usize,
        /// Their type names.
        types: Vec<&'static str>,
    },
    /// A variable g2o has no vertex for (a [`Variable::Vector`]).
    #[error("variable {key} is a vector, for which g2o has no vertex type")]
    NotWritableVariable {
        /// Its key.
        key: Key,
    },
    /// Writing failed.
    #[error("{path}: cannot write: {source}")]
    Io {
        /// The output.
        path: std::path::PathBuf,
        /// What went wrong.
        source: io::Error,
    },
}

/// The file model of a graph built in code: a vertex for every value, an edge for every
/// factor of a type g2o has a record for; refused, naming the types, if a factor has none.
pub fn graph_dataset(graph: &FactorGraph, values: &Values) -> Result<Dataset, SaveGraphError> {
    let mut types: Vec<&'static str> = Vec::new();
    let mut count = 0;
    let mut edges = Vec::with_capacity(graph.len());
    for f in graph.factors() {
        match super::factor_records::record_of(f) {
            Some(measurement) => {
                let keys = f.keys();
                edges.push(Edge {
                    from: keys[0].0,
                    to: keys.get(1).unwrap_or(&keys[0]).0,
                    measurement,
                    line: 0,
                });
            }
            None => {
                count += 1;
                if !types.contains(&f.type_name()) {
                    types.push(f.type_name());
                }
            }
        }
    }
    if count > 0 {
        return Err(SaveGraphError::NotWritable { count, types });
    }
    let vertices = values
        .iter()
        .map(|(key, v)| {
            Ok(Vertex {
                id: key.0,
                value: variable_value(v).ok_or(SaveGraphError::NotWritableVariable { key })?,
                line: 0,
            })
        })
        .collect::<Result<_, _>>()?;
    Ok(Dataset {
        format: Format::G2o,
        offsets: Vec::new(),
        vertices,
        edges,
        fixed: Vec::new(),
    })
}

/// Writes a graph built in code, with `values` as its vertices, as a g2o file (atomically).
pub fn save_graph(path: &Path, graph: &FactorGraph, values: &Values) -> Result<(), SaveGraphError> {
    let dataset = graph_dataset(graph, values)?;
    save(path, &dataset, None, Format::G2o).map_err(|source| SaveGraphError::Io {
        path: path.to_owned(),
        source,
    })
}
