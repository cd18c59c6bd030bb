//! The line parser for g2o and TORO/HOG-Man files.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use nalgebra::{DMatrix, SMatrix, SymmetricEigen, UnitQuaternion};

use super::error::LoadError;
use crate::dataset::{
    Dataset, Edge, Format, InformationPolicy, LoadOptions, LoadReport, Measurement, SensorOffset,
    Vertex, VertexValue, symmetric_from_upper, upper_from_symmetric,
};

/// The longest line accepted. A g2o `EDGE_SE3:QUAT` line takes about 300 bytes; a longer line
/// is an error rather than an unbounded allocation.
pub const MAX_LINE_BYTES: usize = 1 << 16;

/// Reads and parses a pose-graph file, line by line: memory grows with the graph, not the file.
pub fn load(path: &Path, options: &LoadOptions) -> Result<(Dataset, LoadReport), LoadError> {
    let file = std::fs::File::open(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut reader = std::io::BufReader::new(file);
    let mut buf = Vec::new();
    let mut number = 0;
    let lines = std::iter::from_fn(move || {
        use std::io::{BufRead, Read};
        buf.clear();
        number += 1;
        let read = (&mut reader)
            .take(MAX_LINE_BYTES as u64 + 1)
            .read_until(b'\n', &mut buf);
        match read {
            Err(source) => Some(Err(LoadError::Io {
                path: path.to_owned(),
                source,
            })),
            Ok(0) => None,
            Ok(_) if buf.len() > MAX_LINE_BYTES && buf.last() != Some(&b'\n') => {
                Some(Err(LoadError::Parse {
                    path: path.to_owned(),
                    line: number,
                    column: MAX_LINE_BYTES + 1,
                    message: format!("expected a line of at most {MAX_LINE_BYTES} bytes"),
                }))
            }
            Ok(_) => Some(
                String::from_utf8(std::mem::take(&mut buf))
                    .map(|text| (number, text))
                    .map_err(|e| LoadError::Parse {
                        path: path.to_owned(),
                        line: number,
                        column: e.utf8_error().valid_up_to() + 1,
                        message: "expected UTF-8 text".into(),
                    }),
            ),
        }
    });
    parse_lines(lines, path, options)
}

/// Parses the text of a g2o or TORO file. `path` is used in messages only.
pub fn parse(
    text: &str,
    path: &Path,
    options: &LoadOptions,
) -> Result<(Dataset, LoadReport), LoadError> {
    parse_lines(
        text.lines()
            .enumerate()
            .map(|(i, l)| Ok((i + 1, l.to_owned()))),
        path,
        options,
    )
}

/// The tags this reader understands.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Tag {
    VertexSe2,
    EdgeSe2,
    VertexSe3Quat,
    EdgeSe3Quat,
    Fix,
    VertexXy,
    EdgeSe2Xy,
    Odometry,
    Landmark,
    Vertex2,
    Edge2,
    Vertex3,
    Edge3,
    BearingRange,
    PriorSe2,
    PriorSe2Xy,
    BearingSe2Xy,
    ParamsSe3Offset,
    VertexTrackXyz,
    EdgeSe3TrackXyz,
    EdgeSe3Prior,
    Point3,
}

impl Tag {
    fn from_str(s: &str) -> Option<Tag> {
        Some(match s {
            "VERTEX_SE2" => Tag::VertexSe2,
            "EDGE_SE2" => Tag::EdgeSe2,
            "VERTEX_SE3:QUAT" => Tag::VertexSe3Quat,
            "EDGE_SE3:QUAT" => Tag::EdgeSe3Quat,
            "FIX" => Tag::Fix,
            "VERTEX_XY" => Tag::VertexXy,
            "EDGE_SE2_XY" => Tag::EdgeSe2Xy,
            "ODOMETRY" => Tag::Odometry,
            "LANDMARK" => Tag::Landmark,
            "VERTEX2" => Tag::Vertex2,
            "EDGE2" => Tag::Edge2,
            "VERTEX3" => Tag::Vertex3,
            "EDGE3" => Tag::Edge3,
            "BR" => Tag::BearingRange,
            "EDGE_PRIOR_SE2" => Tag::PriorSe2,
            "EDGE_PRIOR_SE2_XY" => Tag::PriorSe2Xy,
            "EDGE_BEARING_SE2_XY" => Tag::BearingSe2Xy,
            "PARAMS_SE3OFFSET" => Tag::ParamsSe3Offset,
            "VERTEX_TRACKXYZ" => Tag::VertexTrackXyz,
            "EDGE_SE3_TRACKXYZ" => Tag::EdgeSe3TrackXyz,
            "EDGE_SE3_PRIOR" => Tag::EdgeSe3Prior,
            "POINT3" => Tag::Point3,
            _ => return None,
        })
    }

    fn is_toro(self) -> bool {
        matches!(self, Tag::Vertex2 | Tag::Edge2 | Tag::Vertex3 | Tag::Edge3)
    }

    /// `EDGE2`/`EDGE3` mean information in TORO and square-root information in iSAM.
    fn is_ambiguous(self) -> bool {
        matches!(self, Tag::Edge2 | Tag::Edge3)
    }

    fn is_isam(self) -> bool {
        matches!(self, Tag::Odometry | Tag::Landmark | Tag::Point3)
    }

    /// Number of fields after the tag, and what they are.
    fn arity(self) -> (usize, &'static str) {
        match self {
            Tag::VertexSe2 | Tag::Vertex2 => (4, "id x y theta"),
            Tag::EdgeSe2 => (
                11,
                "i j dx dy dtheta and 6 information entries I11 I12 I13 I22 I23 I33",
            ),
            Tag::Edge2 => (
                11,
                "i j dx dy dtheta and 6 information entries Ixx Ixy Iyy Itt Ixt Iyt",
            ),
            Tag::VertexSe3Quat => (8, "id x y z qx qy qz qw"),
            Tag::EdgeSe3Quat => (
                30,
                "i j x y z qx qy qz qw and 21 upper-triangle information entries",
            ),
            Tag::Vertex3 => (7, "id x y z roll pitch yaw"),
            Tag::Edge3 => (
                29,
                "i j x y z roll pitch yaw and 21 upper-triangle information entries",
            ),
            Tag::Fix => (1, "one or more vertex ids"),
            Tag::VertexXy => (3, "id x y"),
            Tag::Odometry => (
                11,
                "i j dx dy dtheta and 6 square-root information entries sxx sxy sxt syy syt stt",
            ),
            Tag::Landmark => (
                7,
                "i l x y and 3 square-root information entries sxx sxy syy",
            ),
            Tag::EdgeSe2Xy => (7, "i j x y and 3 information entries I11 I12 I22"),
            Tag::BearingRange => (6, "i l bearing range sigma_bearing sigma_range"),
            Tag::PriorSe2 => (
                10,
                "id x y theta and 6 information entries I11 I12 I13 I22 I23 I33",
            ),
            Tag::PriorSe2Xy => (6, "id x y and 3 information entries I11 I12 I22"),
            Tag::BearingSe2Xy => (4, "i l bearing and its information"),
            Tag::ParamsSe3Offset => (8, "id x y z qx qy qz qw"),
            Tag::VertexTrackXyz => (4, "id x y z"),
            Tag::EdgeSe3TrackXyz => (
                12,
                "i l offset_id x y z and 6 information entries I11 I12 I13 I22 I23 I33",
            ),
            Tag::Point3 => (
                11,
                "i p x y z and 6 square-root information entries sxx sxy sxz syy syz szz",
            ),
            Tag::EdgeSe3Prior => (
                30,
                "id offset_id x y z qx qy qz qw and 21 upper-triangle information entries",
            ),
        }
    }
}

/// One line being parsed: its tokens and enough context for error messages.
struct Line<'a> {
    text: &'a str,
    number: usize,
    tokens: &'a [&'a str],
    path: &'a Path,
}

impl Line<'_> {
    fn column_of(&self, k: usize) -> usize {
        self.tokens
            .get(k)
            .map(|t| t.as_ptr() as usize - self.text.as_ptr() as usize + 1)
            .unwrap_or(self.text.len() + 1)
    }

    fn error(&self, k: usize, message: String) -> LoadError {
        LoadError::Parse {
            path: self.path.to_owned(),
            line: self.number,
            column: self.column_of(k),
            message,
        }
    }

    fn number(&self, k: usize, what: &str) -> Result<f64, LoadError> {
        let tok = self.tokens[k];
        match tok.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.error(
                k,
                format!("expected a finite number for {what}, found `{tok}`"),
            )),
            Err(_) => Err(self.error(k, format!("expected a number for {what}, found `{tok}`"))),
        }
    }

    fn id(&self, k: usize) -> Result<u64, LoadError> {
        let tok = self.tokens[k];
        tok.parse::<u64>().map_err(|_| {
            self.error(
                k,
                format!("expected a vertex id (a non-negative integer below 2^64), found `{tok}`"),
            )
        })
    }

    fn numbers<const N: usize>(&self, first: usize, what: &str) -> Result<[f64; N], LoadError> {
        let mut out = [0.0; N];
        for (i, v) in out.iter_mut().enumerate() {
            *v = self.number(first + i, what)?;
        }
        Ok(out)
    }
}

/// `x y z roll pitch yaw` → `x y z qx qy qz qw` with `R = Rz(yaw) Ry(pitch) Rx(roll)`.
fn euler_pose_to_quaternion(p: &[f64; 6]) -> [f64; 7] {
    let q = UnitQuaternion::from_euler_angles(p[3], p[4], p[5]);
    [p[0], p[1], p[2], q.i, q.j, q.k, q.w]
}

fn quaternion_norm(p: &[f64; 7]) -> f64 {
    (p[3] * p[3] + p[4] * p[4] + p[5] * p[5] + p[6] * p[6]).sqrt()
}

/// `Ω = Rᵀ R` from the row-major upper triangle of the square-root information `R` (iSAM),
/// returned as the row-major upper triangle of `Ω`.
fn information_from_sqrt<const N: usize, const U: usize>(upper: &[f64; U]) -> [f64; U] {
    let r = symmetric_from_upper::<N>(upper).upper_triangle();
    let mut out = [0.0; U];
    upper_from_symmetric::<N>(&(r.transpose() * r), &mut out);
    out
}

/// Whether the symmetric matrix given by its row-major upper triangle is positive definite.
fn is_positive_definite<const N: usize>(upper: &[f64]) -> bool {
    symmetric_from_upper::<N>(upper).cholesky().is_some()
}

/// Nearest positive-definite matrix in the Frobenius norm (eigenvalues clamped).
fn repair_information<const N: usize>(upper: &mut [f64]) {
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

/// What one line contributes, before the file's format is known.
// A record lives for one line and is moved into the collections at once: boxing the large
// edge variant would only add an allocation per line.
#[allow(clippy::large_enum_variant)]
enum Record {
    Vertex(Vertex),
    /// An edge, and what remains to be done with it once the whole file is read.
    Edge(Edge, Deferred),
    Offset(SensorOffset),
    Fix(Vec<u64>),
}

/// The part of an edge that depends on the whole file.
enum Deferred {
    Nothing,
    /// EDGE2's six entries: TORO's information order or iSAM's square root.
    Edge2Information([f64; 6]),
    /// EDGE3's 21 entries: TORO's information or iSAM's square root.
    Edge3Information([f64; 21]),
    /// An iSAM landmark or point number, moved past the pose ids.
    IsamLandmark,
}

/// One line of a known tag, with its field count checked, as a record.
fn parse_record(tag: Tag, line: &Line) -> Result<Record, LoadError> {
    Ok(match tag {
        Tag::VertexSe2 | Tag::Vertex2 => Record::Vertex(Vertex {
            id: line.id(1)?,
            value: VertexValue::SE2(line.numbers::<3>(2, "the pose")?),
            line: line.number,
        }),
        Tag::VertexSe3Quat => {
            let p = line.numbers::<7>(2, "the pose")?;
            if quaternion_norm(&p) < 1e-12 {
                return Err(line.error(
                    5,
                    "expected a unit quaternion qx qy qz qw, found one of zero norm".into(),
                ));
            }
            Record::Vertex(Vertex {
                id: line.id(1)?,
                value: VertexValue::SE3(p),
                line: line.number,
            })
        }
        Tag::Vertex3 => {
            let p = line.numbers::<6>(2, "the pose")?;
            Record::Vertex(Vertex {
                id: line.id(1)?,
                value: VertexValue::SE3(euler_pose_to_quaternion(&p)),
                line: line.number,
            })
        }
        Tag::EdgeSe2 | Tag::Edge2 | Tag::Odometry => {
            let pose = line.numbers::<3>(3, "the measurement")?;
            let information = line.numbers::<6>(6, "an information entry")?;
            // EDGE2 is TORO's or iSAM's: its entries are interpreted once the format is known.
            let deferred = match tag {
                Tag::Edge2 => Deferred::Edge2Information(information),
                _ => Deferred::Nothing,
            };
            let information = if tag == Tag::Odometry {
                information_from_sqrt::<3, 6>(&information)
            } else {
                information
            };
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?,
                    measurement: Measurement::SE2 { pose, information },
                    line: line.number,
                },
                deferred,
            )
        }
        Tag::EdgeSe3Quat => {
            let pose = line.numbers::<7>(3, "the measurement")?;
            if quaternion_norm(&pose) < 1e-12 {
                return Err(line.error(
                    6,
                    "expected a unit quaternion qx qy qz qw, found one of zero norm".into(),
                ));
            }
            let information = line.numbers::<21>(10, "an information entry")?;
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?,
                    measurement: Measurement::SE3 { pose, information },
                    line: line.number,
                },
                Deferred::Nothing,
            )
        }
        Tag::Edge3 => {
            let p = line.numbers::<6>(3, "the measurement")?;
            let information = line.numbers::<21>(9, "an information entry")?;
            let pose = euler_pose_to_quaternion(&p);
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?,
                    measurement: Measurement::SE3 { pose, information },
                    line: line.number,
                },
                Deferred::Edge3Information(information),
            )
        }
        Tag::VertexXy => Record::Vertex(Vertex {
            id: line.id(1)?,
            value: VertexValue::XY(line.numbers::<2>(2, "the point")?),
            line: line.number,
        }),
        Tag::EdgeSe2Xy | Tag::Landmark => {
            let point = line.numbers::<2>(3, "the measurement")?;
            let information = line.numbers::<3>(5, "an information entry")?;
            // iSAM numbers landmarks apart from poses: moved past the poses once they are known.
            let (information, deferred) = if tag == Tag::Landmark {
                (
                    information_from_sqrt::<2, 3>(&information),
                    Deferred::IsamLandmark,
                )
            } else {
                (information, Deferred::Nothing)
            };
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?,
                    measurement: Measurement::SE2XY { point, information },
                    line: line.number,
                },
                deferred,
            )
        }
        Tag::PriorSe2 => {
            let id = line.id(1)?;
            Record::Edge(
                Edge {
                    from: id,
                    to: id,
                    measurement: Measurement::PriorSE2 {
                        pose: line.numbers::<3>(2, "the pose")?,
                        information: line.numbers::<6>(5, "an information entry")?,
                    },
                    line: line.number,
                },
                Deferred::Nothing,
            )
        }
        Tag::PriorSe2Xy => {
            let id = line.id(1)?;
            Record::Edge(
                Edge {
                    from: id,
                    to: id,
                    measurement: Measurement::PriorSE2XY {
                        point: line.numbers::<2>(2, "the position")?,
                        information: line.numbers::<3>(4, "an information entry")?,
                    },
                    line: line.number,
                },
                Deferred::Nothing,
            )
        }
        Tag::BearingSe2Xy => {
            let [bearing, information] = line.numbers::<2>(3, "the bearing and information")?;
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?,
                    measurement: Measurement::BearingSE2XY {
                        bearing,
                        information,
                    },
                    line: line.number,
                },
                Deferred::Nothing,
            )
        }
        Tag::ParamsSe3Offset => {
            let pose = line.numbers::<7>(2, "the offset")?;
            if quaternion_norm(&pose) < 1e-12 {
                return Err(line.error(
                    6,
                    "expected a unit quaternion qx qy qz qw, found one of zero norm".into(),
                ));
            }
            Record::Offset(SensorOffset {
                id: line.id(1)?,
                pose,
                line: line.number,
            })
        }
        Tag::VertexTrackXyz => Record::Vertex(Vertex {
            id: line.id(1)?,
            value: VertexValue::XYZ(line.numbers::<3>(2, "the point")?),
            line: line.number,
        }),
        Tag::EdgeSe3TrackXyz => Record::Edge(
            Edge {
                from: line.id(1)?,
                to: line.id(2)?,
                measurement: Measurement::SE3XYZ {
                    offset: line.id(3)?,
                    point: line.numbers::<3>(4, "the point")?,
                    information: line.numbers::<6>(7, "an information entry")?,
                },
                line: line.number,
            },
            Deferred::Nothing,
        ),
        Tag::Point3 => {
            let raw = line.numbers::<6>(6, "a square-root information entry")?;
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?, // iSAM's point number, moved past the poses later
                    measurement: Measurement::PointInPose3 {
                        point: line.numbers::<3>(3, "the point")?,
                        information: information_from_sqrt::<3, 6>(&raw),
                    },
                    line: line.number,
                },
                Deferred::IsamLandmark,
            )
        }
        Tag::EdgeSe3Prior => {
            let pose = line.numbers::<7>(3, "the pose")?;
            if quaternion_norm(&pose) < 1e-12 {
                return Err(line.error(
                    7,
                    "expected a unit quaternion qx qy qz qw, found one of zero norm".into(),
                ));
            }
            let id = line.id(1)?;
            Record::Edge(
                Edge {
                    from: id,
                    to: id,
                    measurement: Measurement::PriorSE3 {
                        offset: line.id(2)?,
                        pose,
                        information: line.numbers::<21>(10, "an information entry")?,
                    },
                    line: line.number,
                },
                Deferred::Nothing,
            )
        }
        Tag::BearingRange => {
            let [bearing, range, sigma_bearing, sigma_range] =
                line.numbers::<4>(3, "the sighting")?;
            for (k, sigma) in [(5, sigma_bearing), (6, sigma_range)] {
                if sigma <= 0.0 {
                    return Err(line.error(
                        k,
                        format!("expected a positive standard deviation, found {sigma}"),
                    ));
                }
            }
            if range < 0.0 {
                return Err(line.error(4, format!("expected a non-negative range, found {range}")));
            }
            Record::Edge(
                Edge {
                    from: line.id(1)?,
                    to: line.id(2)?,
                    measurement: Measurement::BearingRange {
                        bearing,
                        range,
                        sigma_bearing,
                        sigma_range,
                    },
                    line: line.number,
                },
                Deferred::Nothing,
            )
        }
        Tag::Fix => Record::Fix(
            (1..line.tokens.len())
                .map(|k| line.id(k))
                .collect::<Result<_, _>>()?,
        ),
    })
}

/// The parser over numbered lines.
fn parse_lines(
    lines: impl Iterator<Item = Result<(usize, String), LoadError>>,
    path: &Path,
    options: &LoadOptions,
) -> Result<(Dataset, LoadReport), LoadError> {
    let mut vertices: Vec<Vertex> = Vec::new();
    let mut edges: Vec<Edge> = Vec::new();
    let mut fixed: Vec<u64> = Vec::new();
    let mut offsets: Vec<SensorOffset> = Vec::new();
    let mut tag_counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut unknown_tags: BTreeMap<String, usize> = BTreeMap::new();
    let mut first_unknown_line: BTreeMap<String, usize> = BTreeMap::new();
    let (mut toro_lines, mut g2o_lines, mut isam_lines, mut ambiguous_lines) =
        (0usize, 0usize, 0usize, 0usize);
    // EDGE2/EDGE3 information entries, interpreted once the file's format is known.
    let mut pending2: Vec<(usize, [f64; 6])> = Vec::new();
    let mut pending3: Vec<(usize, [f64; 21])> = Vec::new();
    // LANDMARK and POINT3 edges, whose landmark numbers get their own id range (as iSAM's
    // loader keeps poses and landmarks in two maps) once the poses are known.
    let mut isam_points: Vec<usize> = Vec::new();
    for item in lines {
        let (number, raw) = item?;
        let raw = raw.trim_end_matches(['\n', '\r']);
        let content = raw.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let tokens: Vec<&str> = raw.split_ascii_whitespace().collect();
        let Some(tag) = Tag::from_str(tokens[0]) else {
            *unknown_tags.entry(tokens[0].to_owned()).or_default() += 1;
            first_unknown_line
                .entry(tokens[0].to_owned())
                .or_insert(number);
            continue;
        };
        *tag_counts.entry(tokens[0].to_owned()).or_default() += 1;
        if tag == Tag::BearingRange {
            // GTSAM's addition to TORO files: says nothing about the format.
        } else if tag.is_isam() {
            isam_lines += 1
        } else if tag.is_ambiguous() {
            ambiguous_lines += 1
        } else if tag.is_toro() {
            toro_lines += 1
        } else {
            g2o_lines += 1
        }
        let line = Line {
            text: raw,
            number,
            tokens: &tokens,
            path,
        };
        let (arity, what) = tag.arity();
        let fields = tokens.len() - 1;
        if (tag == Tag::Fix && fields == 0) || (tag != Tag::Fix && fields != arity) {
            let found = if fields < arity {
                format!("the line ends after {fields}")
            } else {
                format!("found {fields}")
            };
            return Err(line.error(
                tokens.len().min(arity + 1),
                format!("{} expects {arity} fields ({what}); {found}", tokens[0]),
            ));
        }
        match parse_record(tag, &line)? {
            Record::Vertex(v) => vertices.push(v),
            Record::Edge(e, deferred) => {
                match deferred {
                    Deferred::Nothing => {}
                    Deferred::Edge2Information(raw) => pending2.push((edges.len(), raw)),
                    Deferred::Edge3Information(raw) => pending3.push((edges.len(), raw)),
                    Deferred::IsamLandmark => isam_points.push(edges.len()),
                }
                edges.push(e);
            }
            Record::Offset(o) => {
                if let Some(first) = offsets.iter().find(|f| f.id == o.id) {
                    return Err(line.error(
                        2,
                        format!(
                            "duplicate PARAMS_SE3OFFSET id {} (first defined at line {})",
                            o.id, first.line
                        ),
                    ));
                }
                offsets.push(o);
            }
            Record::Fix(ids) => fixed.extend(ids),
        }
    }

    let invalid = |message: String| LoadError::Invalid {
        path: path.to_owned(),
        message,
    };
    if vertices.is_empty() && edges.is_empty() {
        return Err(invalid("expected g2o or TORO vertex or edge lines (VERTEX_SE2, EDGE_SE2, VERTEX_SE3:QUAT, EDGE_SE3:QUAT, VERTEX2, EDGE2, ...), found none".into()));
    }
    let mut warnings = Vec::new();
    for (tag, count) in &unknown_tags {
        warnings.push(format!(
            "skipped {count} line(s) with unknown tag {tag} (first at line {})",
            first_unknown_line[tag]
        ));
    }
    let format = match options.format {
        Some(f) => f,
        None if isam_lines > 0 => Format::Isam,
        None if toro_lines > 0 => Format::Toro,
        None if ambiguous_lines > 0 => {
            return Err(invalid(format!(
                "{ambiguous_lines} EDGE2/EDGE3 line(s) and no VERTEX2/VERTEX3 or ODOMETRY/LANDMARK lines: the file may be TORO \
                 (information entries) or iSAM (square-root information entries); say which with --format toro or --format isam"
            )));
        }
        None => Format::G2o,
    };
    for (k, raw) in pending2 {
        if let Measurement::SE2 { information, .. } = &mut edges[k].measurement {
            // TORO lists xx xy yy tt xt yt; g2o lists xx xy xt yy yt tt; iSAM the square root in g2o's order.
            *information = match format {
                Format::Isam => information_from_sqrt::<3, 6>(&raw),
                _ => [raw[0], raw[1], raw[4], raw[2], raw[5], raw[3]],
            };
        }
    }
    let point_base = crate::dataset::isam_point_base(&edges);
    for k in isam_points {
        edges[k].to = edges[k]
            .to
            .checked_add(point_base)
            .ok_or_else(|| LoadError::Parse {
                path: path.to_owned(),
                line: edges[k].line,
                column: 3,
                message: "the point number does not fit beside the pose ids".into(),
            })?;
    }
    for (k, raw) in pending3 {
        if let (Format::Isam, Measurement::SE3 { information, .. }) =
            (format, &mut edges[k].measurement)
        {
            *information = information_from_sqrt::<6, 21>(&raw);
        }
    }
    if toro_lines > 0 && g2o_lines > 0 {
        warnings.push(format!(
            "the file mixes TORO tags ({toro_lines} lines) and g2o tags ({g2o_lines} lines)"
        ));
    }
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if format == Format::Toro && extension == "g2o" {
        warnings.push("the file is named .g2o but holds TORO tags (VERTEX2/EDGE2): read as TORO, with TORO's information order".into());
    }

    // Vertices: unique ids, one kind.
    let mut vertex_line: HashMap<u64, (usize, &'static str)> =
        HashMap::with_capacity(vertices.len());
    for v in &vertices {
        if let Some((first, _)) = vertex_line.insert(v.id, (v.line, v.value.kind_name())) {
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
    for &id in &fixed {
        if !vertices.is_empty() && !vertex_line.contains_key(&id) {
            return Err(invalid(format!(
                "FIX names vertex {id}, which is not defined"
            )));
        }
    }

    // Edges: endpoints exist and match the edge's dimension; information finite and PD.
    let mut non_pd = 0usize;
    let mut first_non_pd = 0usize;
    let mut dropped_edges = Vec::new();
    let mut kept = Vec::with_capacity(edges.len());
    for mut e in edges {
        let expected = e.measurement.endpoint_kinds();
        if !vertices.is_empty() {
            for (id, want) in [(e.from, expected.0), (e.to, expected.1)] {
                match vertex_line.get(&id) {
                    // A landmark without a vertex line starts at its first sighting.
                    None if want == "XY" || want == "XYZ" => {}
                    None => {
                        return Err(LoadError::Parse {
                            path: path.to_owned(),
                            line: e.line,
                            column: 1,
                            message: format!("edge refers to vertex {id}, which is not defined"),
                        });
                    }
                    Some(&(_, kind)) if kind != want => {
                        return Err(LoadError::Parse {
                            path: path.to_owned(),
                            line: e.line,
                            column: 1,
                            message: format!(
                                "expected vertex {id} to be a {want} vertex, but it is a {kind} vertex"
                            ),
                        });
                    }
                    _ => {}
                }
            }
        }
        if let Some(offset) = e.measurement.offset_parameter()
            && !offsets.iter().any(|o| o.id == offset)
        {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: e.line,
                column: 1,
                message: format!(
                    "the edge refers to sensor offset {offset}, but no PARAMS_SE3OFFSET line defines it"
                ),
            });
        }
        if e.from == e.to && !e.measurement.is_prior() {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: e.line,
                column: 1,
                message: format!("edge connects vertex {} to itself", e.from),
            });
        }
        let pd = match &e.measurement {
            Measurement::SE2 { information, .. } => is_positive_definite::<3>(information),
            Measurement::SE3 { information, .. } => is_positive_definite::<6>(information),
            Measurement::SE2XY { information, .. } => is_positive_definite::<2>(information),
            Measurement::PriorSE2 { information, .. }
            | Measurement::SE3XYZ { information, .. }
            | Measurement::PointInPose3 { information, .. } => {
                is_positive_definite::<3>(information)
            }
            Measurement::PriorSE3 { information, .. } => is_positive_definite::<6>(information),
            Measurement::PriorSE2XY { information, .. } => is_positive_definite::<2>(information),
            Measurement::BearingSE2XY { information, .. } => *information > 0.0,
            Measurement::BearingRange { .. } => true, // positive deviations, checked on reading
        };
        if !pd {
            non_pd += 1;
            if first_non_pd == 0 {
                first_non_pd = e.line;
            }
            match options.information_policy {
                InformationPolicy::Reject => {}
                InformationPolicy::Repair => match &mut e.measurement {
                    Measurement::SE2 { information, .. } => repair_information::<3>(information),
                    Measurement::SE3 { information, .. } => repair_information::<6>(information),
                    Measurement::SE2XY { information, .. } => repair_information::<2>(information),
                    Measurement::PriorSE2 { information, .. }
                    | Measurement::SE3XYZ { information, .. }
                    | Measurement::PointInPose3 { information, .. } => {
                        repair_information::<3>(information)
                    }
                    Measurement::PriorSE3 { information, .. } => {
                        repair_information::<6>(information)
                    }
                    Measurement::PriorSE2XY { information, .. } => {
                        repair_information::<2>(information)
                    }
                    Measurement::BearingSE2XY { information, .. } => *information = 1e-9,
                    Measurement::BearingRange { .. } => {}
                },
                InformationPolicy::Drop => {
                    dropped_edges.push(format!(
                        "line {}: information matrix not positive definite",
                        e.line
                    ));
                    continue;
                }
            }
        }
        kept.push(e);
    }
    if non_pd > 0 {
        if options.information_policy == InformationPolicy::Reject {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: first_non_pd,
                column: 1,
                message: format!(
                    "expected a positive-definite information matrix; {non_pd} of the file's edges have one that is not (first here). \
                     If the file stores square-root information (iSAM format) it is not a TORO/g2o file. \
                     To load it anyway choose a policy: --information repair (nearest PD matrix) or --information drop"
                ),
            });
        }
        warnings.push(format!("{non_pd} information matrices were not positive definite (first at line {first_non_pd}); policy: {:?}", options.information_policy));
    }
    if kept.is_empty() && vertices.is_empty() {
        return Err(invalid("no edges left after dropping".into()));
    }
    let report = LoadReport {
        path: path.display().to_string(),
        format,
        tag_counts,
        unknown_tags,
        non_positive_definite: non_pd,
        information_policy: options.information_policy,
        dropped_edges,
        vertices_from_odometry: vertices.is_empty(),
        warnings,
    };
    Ok((
        Dataset {
            format,
            offsets,
            vertices,
            edges: kept,
            fixed,
        },
        report,
    ))
}
