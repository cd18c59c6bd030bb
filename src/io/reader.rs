//! Reading a pose-graph file: each line lexed ([`super::lexer`]) and parsed by its format's
//! `parse_record` ([`super::g2o`], [`super::toro`], [`super::isam`]); then the file's format
//! decided from its tags, the entries that depend on it resolved, and the whole graph
//! validated (unique ids, endpoints of the right kind, positive-definite information).

use std::collections::BTreeMap;

use rustc_hash::FxHashMap as HashMap;
use std::path::Path;

use nalgebra::{DMatrix, SMatrix, SymmetricEigen};

use super::error::LoadError;
use super::lexer::{Deferred, Fields, Line, Record, file_lines, text_lines};
use super::{g2o, isam, toro};
use crate::dataset::{
    Dataset, Edge, Format, InformationPolicy, LoadOptions, LoadReport, Measurement, SensorOffset,
    Vertex, symmetric_from_upper, upper_from_symmetric,
};

/// Reads and parses a pose-graph file, line by line: memory grows with the graph, not the file.
pub fn load(path: &Path, options: &LoadOptions) -> Result<(Dataset, LoadReport), LoadError> {
    let file = std::fs::File::open(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_lines(file_lines(file, path), path, options)
}

/// Parses the text of a g2o, TORO or iSAM file. `path` is used in messages only.
pub fn parse(
    text: &str,
    path: &Path,
    options: &LoadOptions,
) -> Result<(Dataset, LoadReport), LoadError> {
    parse_lines(text_lines(text), path, options)
}

/// A known tag, by the format that defines it.
#[derive(Clone, Copy)]
enum Tag {
    G2o(g2o::Tag),
    Toro(toro::Tag),
    Isam(isam::Tag),
}

impl Tag {
    fn from_str(s: &str) -> Option<Tag> {
        g2o::Tag::from_str(s)
            .map(Tag::G2o)
            .or_else(|| toro::Tag::from_str(s).map(Tag::Toro))
            .or_else(|| isam::Tag::from_str(s).map(Tag::Isam))
    }

    fn fields(self) -> Fields {
        match self {
            Tag::G2o(t) => t.fields(),
            Tag::Toro(t) => t.fields(),
            Tag::Isam(t) => t.fields(),
        }
    }

    fn parse_record(self, line: &Line) -> Result<Record, LoadError> {
        match self {
            Tag::G2o(t) => g2o::parse_record(t, line),
            Tag::Toro(t) => toro::parse_record(t, line),
            Tag::Isam(t) => isam::parse_record(t, line),
        }
    }
}

/// How many lines of each kind point to a format.
#[derive(Default)]
struct FormatVotes {
    g2o: usize,
    toro: usize,
    isam: usize,
    /// `EDGE2`/`EDGE3`: TORO or iSAM.
    ambiguous: usize,
}

impl FormatVotes {
    fn count(&mut self, tag: Tag) {
        match tag {
            // GTSAM's addition to TORO files: says nothing about the format.
            Tag::Toro(toro::Tag::BearingRange) => {}
            Tag::Toro(t) if t.is_ambiguous() => self.ambiguous += 1,
            Tag::Toro(_) => self.toro += 1,
            Tag::Isam(_) => self.isam += 1,
            Tag::G2o(_) => self.g2o += 1,
        }
    }

    /// The format the tags say, or an error when only ambiguous lines decide.
    fn decide(&self, path: &Path) -> Result<Format, LoadError> {
        if self.isam > 0 {
            Ok(Format::Isam)
        } else if self.toro > 0 {
            Ok(Format::Toro)
        } else if self.ambiguous > 0 {
            Err(LoadError::Invalid {
                path: path.to_owned(),
                message: format!(
                    "{} EDGE2/EDGE3 line(s) and no VERTEX2/VERTEX3 or ODOMETRY/LANDMARK lines: the file may be TORO \
                     (information entries) or iSAM (square-root information entries); say which with --format toro or --format isam",
                    self.ambiguous
                ),
            })
        } else {
            Ok(Format::G2o)
        }
    }
}

/// Everything the lines say, before the format is known.
#[derive(Default)]
struct Collected {
    vertices: Vec<Vertex>,
    edges: Vec<Edge>,
    fixed: Vec<u64>,
    offsets: Vec<SensorOffset>,
    tag_counts: BTreeMap<String, usize>,
    /// Unknown tags: how many lines, and the first one.
    unknown_tags: BTreeMap<String, (usize, usize)>,
    votes: FormatVotes,
    /// EDGE2/EDGE3 entries (edge index, raw entries), interpreted once the format is known.
    pending2: Vec<(usize, [f64; 6])>,
    pending3: Vec<(usize, [f64; 21])>,
    /// LANDMARK and POINT3 edges, whose landmark numbers get their own id range once the
    /// poses are known.
    isam_points: Vec<usize>,
}

impl Collected {
    /// Lexes and parses every line; unknown tags are counted and skipped.
    fn read(
        lines: impl Iterator<Item = Result<(usize, String), LoadError>>,
        path: &Path,
    ) -> Result<Collected, LoadError> {
        let mut out = Collected::default();
        for item in lines {
            let (number, raw) = item?;
            let raw = raw.trim_end_matches(['\n', '\r']);
            let content = raw.trim();
            if content.is_empty() || content.starts_with('#') {
                continue;
            }
            let tokens: Vec<&str> = raw.split_ascii_whitespace().collect();
            let Some(tag) = Tag::from_str(tokens[0]) else {
                let entry = out
                    .unknown_tags
                    .entry(tokens[0].to_owned())
                    .or_insert((0, number));
                entry.0 += 1;
                continue;
            };
            *out.tag_counts.entry(tokens[0].to_owned()).or_default() += 1;
            out.votes.count(tag);
            let line = Line {
                text: raw,
                number,
                tokens: &tokens,
                path,
            };
            line.check_fields(tag.fields())?;
            out.add(tag.parse_record(&line)?, &line)?;
        }
        Ok(out)
    }

    fn add(&mut self, record: Record, line: &Line) -> Result<(), LoadError> {
        match record {
            Record::Vertex(v) => self.vertices.push(v),
            Record::Edge(e, deferred) => {
                let k = self.edges.len();
                match deferred {
                    Deferred::Nothing => {}
                    Deferred::Edge2Information(raw) => self.pending2.push((k, raw)),
                    Deferred::Edge3Information(raw) => self.pending3.push((k, raw)),
                    Deferred::IsamLandmark => self.isam_points.push(k),
                }
                self.edges.push(e);
            }
            Record::Offset(o) => {
                if let Some(first) = self.offsets.iter().find(|f| f.id == o.id) {
                    return Err(line.error(
                        2,
                        format!(
                            "duplicate PARAMS_SE3OFFSET id {} (first defined at line {})",
                            o.id, first.line
                        ),
                    ));
                }
                self.offsets.push(o);
            }
            Record::Fix(ids) => self.fixed.extend(ids),
        }
        Ok(())
    }

    /// Interprets the entries that depend on the format: EDGE2/EDGE3 information (TORO's or
    /// iSAM's square root) and iSAM's landmark numbers.
    fn resolve(&mut self, format: Format, path: &Path) -> Result<(), LoadError> {
        for &(k, raw) in &self.pending2 {
            if let Measurement::SE2 { information, .. } = &mut self.edges[k].measurement {
                *information = match format {
                    Format::Isam => isam::information_from_sqrt::<3, 6>(&raw),
                    _ => toro::information_from_toro_order(&raw),
                };
            }
        }
        let point_base = crate::dataset::isam_point_base(&self.edges);
        for &k in &self.isam_points {
            let edge = &mut self.edges[k];
            edge.to = edge
                .to
                .checked_add(point_base)
                .ok_or_else(|| LoadError::Parse {
                    path: path.to_owned(),
                    line: edge.line,
                    column: 3,
                    message: "the point number does not fit beside the pose ids".into(),
                })?;
        }
        for (k, raw) in &self.pending3 {
            if let (Format::Isam, Measurement::SE3 { information, .. }) =
                (format, &mut self.edges[*k].measurement)
            {
                *information = isam::information_from_sqrt::<6, 21>(raw);
            }
        }
        Ok(())
    }
}

/// The parser over numbered lines.
fn parse_lines(
    lines: impl Iterator<Item = Result<(usize, String), LoadError>>,
    path: &Path,
    options: &LoadOptions,
) -> Result<(Dataset, LoadReport), LoadError> {
    let mut collected = Collected::read(lines, path)?;
    let invalid = |message: String| LoadError::Invalid {
        path: path.to_owned(),
        message,
    };
    if collected.vertices.is_empty() && collected.edges.is_empty() {
        return Err(invalid("expected g2o or TORO vertex or edge lines (VERTEX_SE2, EDGE_SE2, VERTEX_SE3:QUAT, EDGE_SE3:QUAT, VERTEX2, EDGE2, ...), found none".into()));
    }
    let mut warnings: Vec<String> = collected
        .unknown_tags
        .iter()
        .map(|(tag, (count, first))| {
            format!("skipped {count} line(s) with unknown tag {tag} (first at line {first})")
        })
        .collect();
    let format = match options.format {
        Some(f) => f,
        None => collected.votes.decide(path)?,
    };
    collected.resolve(format, path)?;
    let votes = &collected.votes;
    if votes.toro > 0 && votes.g2o > 0 {
        warnings.push(format!(
            "the file mixes TORO tags ({} lines) and g2o tags ({} lines)",
            votes.toro, votes.g2o
        ));
    }
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if format == Format::Toro && extension == "g2o" {
        warnings.push("the file is named .g2o but holds TORO tags (VERTEX2/EDGE2): read as TORO, with TORO's information order".into());
    }

    let Collected {
        vertices,
        edges,
        fixed,
        offsets,
        tag_counts,
        unknown_tags,
        ..
    } = collected;
    let vertex_kinds = check_vertices(&vertices, &fixed, path)?;
    let checked = check_edges(edges, &vertex_kinds, &offsets, options, path)?;
    if checked.non_positive_definite > 0 {
        warnings.push(format!(
            "{} information matrices were not positive definite (first at line {}); policy: {:?}",
            checked.non_positive_definite,
            checked.first_non_positive_definite,
            options.information_policy
        ));
    }
    if checked.kept.is_empty() && vertices.is_empty() {
        return Err(invalid("no edges left after dropping".into()));
    }
    let report = LoadReport {
        path: path.display().to_string(),
        format,
        tag_counts,
        unknown_tags: unknown_tags
            .into_iter()
            .map(|(tag, (count, _))| (tag, count))
            .collect(),
        non_positive_definite: checked.non_positive_definite,
        information_policy: options.information_policy,
        dropped_edges: checked.dropped,
        vertices_from_odometry: vertices.is_empty(),
        warnings,
    };
    Ok((
        Dataset {
            format,
            offsets,
            vertices,
            edges: checked.kept,
            fixed,
        },
        report,
    ))
}

/// Vertex kinds by id, after checking that ids are unique and that `FIX` names defined
/// vertices.
fn check_vertices(
    vertices: &[Vertex],
    fixed: &[u64],
    path: &Path,
) -> Result<HashMap<u64, &'static str>, LoadError> {
    let mut first_line: HashMap<u64, (usize, &'static str)> =
        HashMap::with_capacity_and_hasher(vertices.len(), Default::default());
    for v in vertices {
        if let Some((first, _)) = first_line.insert(v.id, (v.line, v.value.kind_name())) {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: v.line,
                column: 1,
                message: format!(
                    "duplicate vertex id {} (first defined at line {first})",
                    v.id
                ),
            });
        }
    }
    for &id in fixed {
        if !vertices.is_empty() && !first_line.contains_key(&id) {
            return Err(LoadError::Invalid {
                path: path.to_owned(),
                message: format!("FIX names vertex {id}, which is not defined"),
            });
        }
    }
    Ok(first_line
        .into_iter()
        .map(|(id, (_, kind))| (id, kind))
        .collect())
}

/// The edges that pass the checks, and what the information policy did.
struct CheckedEdges {
    kept: Vec<Edge>,
    non_positive_definite: usize,
    first_non_positive_definite: usize,
    dropped: Vec<String>,
}

/// Checks each edge: endpoints exist and are of the edge's kinds (a landmark without a vertex
/// line is allowed: it starts at its first sighting), sensor offsets are defined, no edge but a
/// prior joins a vertex to itself, and the information is positive definite — or is repaired
/// or dropped as `options.information_policy` says.
fn check_edges(
    edges: Vec<Edge>,
    vertex_kinds: &HashMap<u64, &'static str>,
    offsets: &[SensorOffset],
    options: &LoadOptions,
    path: &Path,
) -> Result<CheckedEdges, LoadError> {
    let error_at = |line, message| LoadError::Parse {
        path: path.to_owned(),
        line,
        column: 1,
        message,
    };
    let mut out = CheckedEdges {
        kept: Vec::with_capacity(edges.len()),
        non_positive_definite: 0,
        first_non_positive_definite: 0,
        dropped: Vec::new(),
    };
    for mut e in edges {
        let expected = e.measurement.endpoint_kinds();
        if !vertex_kinds.is_empty() {
            for (id, want) in [(e.from, expected.0), (e.to, expected.1)] {
                match vertex_kinds.get(&id) {
                    None if want == "XY" || want == "XYZ" => {}
                    None => {
                        return Err(error_at(
                            e.line,
                            format!("edge refers to vertex {id}, which is not defined"),
                        ));
                    }
                    Some(&kind) if kind != want => {
                        return Err(error_at(
                            e.line,
                            format!(
                                "expected vertex {id} to be a {want} vertex, but it is a {kind} vertex"
                            ),
                        ));
                    }
                    _ => {}
                }
            }
        }
        if let Some(offset) = e.measurement.offset_parameter()
            && !offsets.iter().any(|o| o.id == offset)
        {
            return Err(error_at(
                e.line,
                format!(
                    "the edge refers to sensor offset {offset}, but no PARAMS_SE3OFFSET line defines it"
                ),
            ));
        }
        if e.from == e.to && !e.measurement.is_prior() {
            return Err(error_at(
                e.line,
                format!("edge connects vertex {} to itself", e.from),
            ));
        }
        if !information_is_positive_definite(&e.measurement) {
            out.non_positive_definite += 1;
            if out.first_non_positive_definite == 0 {
                out.first_non_positive_definite = e.line;
            }
            match options.information_policy {
                InformationPolicy::Reject => {}
                InformationPolicy::Repair => repair_information(&mut e.measurement),
                InformationPolicy::Drop => {
                    out.dropped.push(format!(
                        "line {}: information matrix not positive definite",
                        e.line
                    ));
                    continue;
                }
            }
        }
        out.kept.push(e);
    }
    if out.non_positive_definite > 0 && options.information_policy == InformationPolicy::Reject {
        return Err(error_at(
            out.first_non_positive_definite,
            format!(
                "expected a positive-definite information matrix; {} of the file's edges have one that is not (first here). \
                 If the file stores square-root information (iSAM format) it is not a TORO/g2o file. \
                 To load it anyway choose a policy: --information repair (nearest PD matrix) or --information drop",
                out.non_positive_definite
            ),
        ));
    }
    Ok(out)
}

/// The measurement's information matrix (row-major upper triangle) and its size, to repair;
/// `None` for the scalar and σ-parametrised kinds.
fn information_upper(measurement: &mut Measurement) -> Option<(&mut [f64], usize)> {
    Some(match measurement {
        Measurement::SE2 { information, .. } => (information, 3),
        Measurement::SE3 { information, .. } | Measurement::PriorSE3 { information, .. } => {
            (information, 6)
        }
        Measurement::SE2XY { information, .. } | Measurement::PriorSE2XY { information, .. } => {
            (information, 2)
        }
        Measurement::PriorSE2 { information, .. }
        | Measurement::SE3XYZ { information, .. }
        | Measurement::PointInPose3 { information, .. } => (information, 3),
        Measurement::BearingSE2XY { .. } | Measurement::BearingRange { .. } => return None,
    })
}

/// Whether the measurement's information matrix is positive definite.
fn information_is_positive_definite(measurement: &Measurement) -> bool {
    if let Measurement::BearingSE2XY { information, .. } = measurement {
        return *information > 0.0;
    }
    measurement
        .information2()
        .map(|i| i.cholesky().is_some())
        .or_else(|| measurement.information3().map(|i| i.cholesky().is_some()))
        .or_else(|| measurement.information6().map(|i| i.cholesky().is_some()))
        .unwrap_or(true)
}

/// Replaces the information by the nearest positive-definite matrix in the Frobenius norm
/// (eigenvalues clamped to 1e-9 of the largest); a scalar bearing information becomes 1e-9.
fn repair_information(measurement: &mut Measurement) {
    if let Measurement::BearingSE2XY { information, .. } = measurement {
        *information = 1e-9;
        return;
    }
    match information_upper(measurement) {
        Some((upper, 2)) => repair_upper::<2>(upper),
        Some((upper, 3)) => repair_upper::<3>(upper),
        Some((upper, _)) => repair_upper::<6>(upper),
        None => {}
    }
}

fn repair_upper<const N: usize>(upper: &mut [f64]) {
    let m = symmetric_from_upper::<N>(upper);
    let eig = SymmetricEigen::new(DMatrix::from_fn(N, N, |r, c| m[(r, c)]));
    let max = eig
        .eigenvalues
        .iter()
        .fold(0.0f64, |a, &b| a.max(b.abs()))
        .max(1.0);
    let clamped = eig.eigenvalues.map(|l| l.max(1e-9 * max));
    let repaired =
        &eig.eigenvectors * DMatrix::from_diagonal(&clamped) * eig.eigenvectors.transpose();
    upper_from_symmetric::<N>(
        &SMatrix::<f64, N, N>::from_fn(|r, c| repaired[(r, c)]),
        upper,
    );
}
