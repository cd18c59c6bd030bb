//! g2o's records: `VERTEX_SE2`, `EDGE_SE2`, `VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`, `FIX`, the
//! landmark types (`VERTEX_XY`, `EDGE_SE2_XY`, `EDGE_BEARING_SE2_XY`, `VERTEX_TRACKXYZ`,
//! `EDGE_SE3_TRACKXYZ` with its `PARAMS_SE3OFFSET`) and the priors (`EDGE_PRIOR_SE2`,
//! `EDGE_PRIOR_SE2_XY`, `EDGE_SE3_PRIOR`). Information matrices are the row-major upper
//! triangle in the measurement's own order.

use super::error::LoadError;
use super::lexer::{Deferred, Fields, Line, Record};
use crate::dataset::{Measurement, SensorOffset, Vertex, VertexValue};

/// The g2o tags this reader understands.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Tag {
    VertexSe2,
    EdgeSe2,
    VertexSe3Quat,
    EdgeSe3Quat,
    Fix,
    VertexXy,
    EdgeSe2Xy,
    PriorSe2,
    PriorSe2Xy,
    BearingSe2Xy,
    ParamsSe3Offset,
    VertexTrackXyz,
    EdgeSe3TrackXyz,
    EdgeSe3Prior,
}

impl Tag {
    /// The tag named by a line's first token.
    pub fn from_str(s: &str) -> Option<Tag> {
        Some(match s {
            "VERTEX_SE2" => Tag::VertexSe2,
            "EDGE_SE2" => Tag::EdgeSe2,
            "VERTEX_SE3:QUAT" => Tag::VertexSe3Quat,
            "EDGE_SE3:QUAT" => Tag::EdgeSe3Quat,
            "FIX" => Tag::Fix,
            "VERTEX_XY" => Tag::VertexXy,
            "EDGE_SE2_XY" => Tag::EdgeSe2Xy,
            "EDGE_PRIOR_SE2" => Tag::PriorSe2,
            "EDGE_PRIOR_SE2_XY" => Tag::PriorSe2Xy,
            "EDGE_BEARING_SE2_XY" => Tag::BearingSe2Xy,
            "PARAMS_SE3OFFSET" => Tag::ParamsSe3Offset,
            "VERTEX_TRACKXYZ" => Tag::VertexTrackXyz,
            "EDGE_SE3_TRACKXYZ" => Tag::EdgeSe3TrackXyz,
            "EDGE_SE3_PRIOR" => Tag::EdgeSe3Prior,
            _ => return None,
        })
    }

    /// The fields after the tag.
    pub fn fields(self) -> Fields {
        match self {
            Tag::VertexSe2 => Fields::exactly(4, "id x y theta"),
            Tag::EdgeSe2 => Fields::exactly(
                11,
                "i j dx dy dtheta and 6 information entries I11 I12 I13 I22 I23 I33",
            ),
            Tag::VertexSe3Quat => Fields::exactly(8, "id x y z qx qy qz qw"),
            Tag::EdgeSe3Quat => Fields::exactly(
                30,
                "i j x y z qx qy qz qw and 21 upper-triangle information entries",
            ),
            Tag::Fix => Fields {
                count: 1,
                variadic: true,
                what: "one or more vertex ids",
            },
            Tag::VertexXy => Fields::exactly(3, "id x y"),
            Tag::EdgeSe2Xy => Fields::exactly(7, "i j x y and 3 information entries I11 I12 I22"),
            Tag::PriorSe2 => Fields::exactly(
                10,
                "id x y theta and 6 information entries I11 I12 I13 I22 I23 I33",
            ),
            Tag::PriorSe2Xy => Fields::exactly(6, "id x y and 3 information entries I11 I12 I22"),
            Tag::BearingSe2Xy => Fields::exactly(4, "i l bearing and its information"),
            Tag::ParamsSe3Offset => Fields::exactly(8, "id x y z qx qy qz qw"),
            Tag::VertexTrackXyz => Fields::exactly(4, "id x y z"),
            Tag::EdgeSe3TrackXyz => Fields::exactly(
                12,
                "i l offset_id x y z and 6 information entries I11 I12 I13 I22 I23 I33",
            ),
            Tag::EdgeSe3Prior => Fields::exactly(
                30,
                "id offset_id x y z qx qy qz qw and 21 upper-triangle information entries",
            ),
        }
    }
}

/// `x y z qx qy qz qw` from tokens `first..first + 7`, refusing a quaternion of zero norm (at
/// its `qx`).
fn pose3(line: &Line, first: usize, what: &str) -> Result<[f64; 7], LoadError> {
    let p = line.numbers::<7>(first, what)?;
    if (p[3] * p[3] + p[4] * p[4] + p[5] * p[5] + p[6] * p[6]).sqrt() < 1e-12 {
        return Err(line.error(
            first + 3,
            "expected a unit quaternion qx qy qz qw, found one of zero norm".into(),
        ));
    }
    Ok(p)
}

/// A vertex record.
fn vertex(line: &Line, id: u64, value: VertexValue) -> Record {
    Record::Vertex(Vertex {
        id,
        value,
        line: line.number,
    })
}

/// One g2o line, its field count checked, as a record.
pub(super) fn parse_record(tag: Tag, line: &Line) -> Result<Record, LoadError> {
    Ok(match tag {
        // Each arm reads its tokens in the order the first error should be reported.
        Tag::VertexSe2 => {
            let id = line.id(1)?;
            vertex(line, id, VertexValue::SE2(line.numbers(2, "the pose")?))
        }
        Tag::VertexSe3Quat => {
            let pose = pose3(line, 2, "the pose")?;
            vertex(line, line.id(1)?, VertexValue::SE3(pose))
        }
        Tag::VertexXy => {
            let id = line.id(1)?;
            vertex(line, id, VertexValue::XY(line.numbers(2, "the point")?))
        }
        Tag::VertexTrackXyz => {
            let id = line.id(1)?;
            vertex(line, id, VertexValue::XYZ(line.numbers(2, "the point")?))
        }
        Tag::EdgeSe2 => {
            let measurement = Measurement::SE2 {
                pose: line.numbers(3, "the measurement")?,
                information: line.numbers(6, "an information entry")?,
            };
            line.edge(line.id(1)?, line.id(2)?, measurement, Deferred::Nothing)
        }
        Tag::EdgeSe3Quat => {
            let measurement = Measurement::SE3 {
                pose: pose3(line, 3, "the measurement")?,
                information: line.numbers(10, "an information entry")?,
            };
            line.edge(line.id(1)?, line.id(2)?, measurement, Deferred::Nothing)
        }
        Tag::EdgeSe2Xy => {
            let measurement = Measurement::SE2XY {
                point: line.numbers(3, "the measurement")?,
                information: line.numbers(5, "an information entry")?,
            };
            line.edge(line.id(1)?, line.id(2)?, measurement, Deferred::Nothing)
        }
        Tag::PriorSe2 => {
            let id = line.id(1)?;
            let measurement = Measurement::PriorSE2 {
                pose: line.numbers(2, "the pose")?,
                information: line.numbers(5, "an information entry")?,
            };
            line.edge(id, id, measurement, Deferred::Nothing)
        }
        Tag::PriorSe2Xy => {
            let id = line.id(1)?;
            let measurement = Measurement::PriorSE2XY {
                point: line.numbers(2, "the position")?,
                information: line.numbers(4, "an information entry")?,
            };
            line.edge(id, id, measurement, Deferred::Nothing)
        }
        Tag::BearingSe2Xy => {
            let [bearing, information] = line.numbers(3, "the bearing and information")?;
            let measurement = Measurement::BearingSE2XY {
                bearing,
                information,
            };
            line.edge(line.id(1)?, line.id(2)?, measurement, Deferred::Nothing)
        }
        Tag::EdgeSe3TrackXyz => {
            let (from, to) = (line.id(1)?, line.id(2)?);
            let measurement = Measurement::SE3XYZ {
                offset: line.id(3)?,
                point: line.numbers(4, "the point")?,
                information: line.numbers(7, "an information entry")?,
            };
            line.edge(from, to, measurement, Deferred::Nothing)
        }
        Tag::EdgeSe3Prior => {
            let pose = pose3(line, 3, "the pose")?;
            let id = line.id(1)?;
            let measurement = Measurement::PriorSE3 {
                offset: line.id(2)?,
                pose,
                information: line.numbers(10, "an information entry")?,
            };
            line.edge(id, id, measurement, Deferred::Nothing)
        }
        Tag::ParamsSe3Offset => Record::Offset(SensorOffset {
            pose: pose3(line, 2, "the offset")?,
            id: line.id(1)?,
            line: line.number,
        }),
        Tag::Fix => Record::Fix(
            (1..line.tokens.len())
                .map(|k| line.id(k))
                .collect::<Result<_, _>>()?,
        ),
    })
}
