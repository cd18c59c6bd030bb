//! TORO/HOG-Man's records: `VERTEX2`, `EDGE2`, `VERTEX3`, `EDGE3` (3D poses as `x y z roll
//! pitch yaw`), and GTSAM's `BR` bearing-range sightings in TORO files.
//!
//! iSAM reuses `EDGE2`/`EDGE3` with square-root information entries, so those two records keep
//! their raw entries ([`Deferred`]) until the file's format is known.

use nalgebra::UnitQuaternion;

use super::error::LoadError;
use super::lexer::{Deferred, Fields, Line, Record};
use crate::dataset::{Measurement, Vertex, VertexValue};

/// The TORO tags this reader understands.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Tag {
    Vertex2,
    Edge2,
    Vertex3,
    Edge3,
    BearingRange,
}

impl Tag {
    /// The tag named by a line's first token.
    pub fn from_str(s: &str) -> Option<Tag> {
        Some(match s {
            "VERTEX2" => Tag::Vertex2,
            "EDGE2" => Tag::Edge2,
            "VERTEX3" => Tag::Vertex3,
            "EDGE3" => Tag::Edge3,
            "BR" => Tag::BearingRange,
            _ => return None,
        })
    }

    /// `EDGE2`/`EDGE3` mean information in TORO and square-root information in iSAM.
    pub fn is_ambiguous(self) -> bool {
        matches!(self, Tag::Edge2 | Tag::Edge3)
    }

    /// The fields after the tag.
    pub fn fields(self) -> Fields {
        match self {
            Tag::Vertex2 => Fields::exactly(4, "id x y theta"),
            Tag::Edge2 => Fields::exactly(
                11,
                "i j dx dy dtheta and 6 information entries Ixx Ixy Iyy Itt Ixt Iyt",
            ),
            Tag::Vertex3 => Fields::exactly(7, "id x y z roll pitch yaw"),
            Tag::Edge3 => Fields::exactly(
                29,
                "i j x y z roll pitch yaw and 21 upper-triangle information entries",
            ),
            Tag::BearingRange => Fields::exactly(6, "i l bearing range sigma_bearing sigma_range"),
        }
    }
}

/// `x y z roll pitch yaw` → `x y z qx qy qz qw` with `R = Rz(yaw) Ry(pitch) Rx(roll)`.
fn euler_pose_to_quaternion(p: &[f64; 6]) -> [f64; 7] {
    let q = UnitQuaternion::from_euler_angles(p[3], p[4], p[5]);
    [p[0], p[1], p[2], q.i, q.j, q.k, q.w]
}

/// TORO's `EDGE2` information order `xx xy yy tt xt yt` → g2o's row-major upper triangle
/// `xx xy xt yy yt tt`.
pub(super) fn information_from_toro_order(raw: &[f64; 6]) -> [f64; 6] {
    [raw[0], raw[1], raw[4], raw[2], raw[5], raw[3]]
}

/// One TORO line, its field count checked, as a record.
pub(super) fn parse_record(tag: Tag, line: &Line) -> Result<Record, LoadError> {
    Ok(match tag {
        Tag::Vertex2 => Record::Vertex(Vertex {
            id: line.id(1)?,
            value: VertexValue::SE2(line.numbers::<3>(2, "the pose")?),
            line: line.number,
        }),
        Tag::Vertex3 => {
            let p = line.numbers::<6>(2, "the pose")?;
            Record::Vertex(Vertex {
                id: line.id(1)?,
                value: VertexValue::SE3(euler_pose_to_quaternion(&p)),
                line: line.number,
            })
        }
        Tag::Edge2 => {
            let pose = line.numbers::<3>(3, "the measurement")?;
            let information = line.numbers::<6>(6, "an information entry")?;
            line.edge(
                line.id(1)?,
                line.id(2)?,
                Measurement::SE2 { pose, information },
                Deferred::Edge2Information(information),
            )
        }
        Tag::Edge3 => {
            let p = line.numbers::<6>(3, "the measurement")?;
            let information = line.numbers::<21>(9, "an information entry")?;
            let pose = euler_pose_to_quaternion(&p);
            line.edge(
                line.id(1)?,
                line.id(2)?,
                Measurement::SE3 { pose, information },
                Deferred::Edge3Information(information),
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
            let measurement = Measurement::BearingRange {
                bearing,
                range,
                sigma_bearing,
                sigma_range,
            };
            line.edge(line.id(1)?, line.id(2)?, measurement, Deferred::Nothing)
        }
    })
}
