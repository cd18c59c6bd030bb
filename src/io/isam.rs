//! iSAM's records: `ODOMETRY`, `LANDMARK` and `POINT3`, whose information entries are the
//! row-major upper triangle of the square-root information `R` (`Ω = RᵀR`). iSAM also writes
//! `EDGE2`/`EDGE3` (parsed in [`super::toro`]) with square-root entries.
//!
//! iSAM numbers landmarks apart from poses, as its loader keeps two maps: a landmark or point
//! number `l` becomes the id `Dataset::isam_point_base() + l` once all pose ids are known
//! ([`Deferred::IsamLandmark`]); the writer takes it back.

use super::error::LoadError;
use super::lexer::{Deferred, Fields, Line, Record};
use crate::dataset::{Measurement, symmetric_from_upper, upper_from_symmetric};

/// The iSAM tags this reader understands (beside TORO's `EDGE2`/`EDGE3`).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Tag {
    Odometry,
    Landmark,
    Point3,
}

impl Tag {
    /// The tag named by a line's first token.
    pub fn from_str(s: &str) -> Option<Tag> {
        Some(match s {
            "ODOMETRY" => Tag::Odometry,
            "LANDMARK" => Tag::Landmark,
            "POINT3" => Tag::Point3,
            _ => return None,
        })
    }

    /// The fields after the tag.
    pub fn fields(self) -> Fields {
        match self {
            Tag::Odometry => Fields::exactly(
                11,
                "i j dx dy dtheta and 6 square-root information entries sxx sxy sxt syy syt stt",
            ),
            Tag::Landmark => Fields::exactly(
                7,
                "i l x y and 3 square-root information entries sxx sxy syy",
            ),
            Tag::Point3 => Fields::exactly(
                11,
                "i p x y z and 6 square-root information entries sxx sxy sxz syy syz szz",
            ),
        }
    }
}

/// `Ω = Rᵀ R` from the row-major upper triangle of the square-root information `R`, returned
/// as the row-major upper triangle of `Ω`.
pub(super) fn information_from_sqrt<const N: usize, const U: usize>(upper: &[f64; U]) -> [f64; U] {
    let r = symmetric_from_upper::<N>(upper).upper_triangle();
    let mut out = [0.0; U];
    upper_from_symmetric::<N>(&(r.transpose() * r), &mut out);
    out
}

/// One iSAM line, its field count checked, as a record.
pub(super) fn parse_record(tag: Tag, line: &Line) -> Result<Record, LoadError> {
    Ok(match tag {
        Tag::Odometry => {
            let pose = line.numbers::<3>(3, "the measurement")?;
            let sqrt = line.numbers::<6>(6, "an information entry")?;
            let information = information_from_sqrt::<3, 6>(&sqrt);
            let measurement = Measurement::SE2 { pose, information };
            line.edge(line.id(1)?, line.id(2)?, measurement, Deferred::Nothing)
        }
        Tag::Landmark => {
            let point = line.numbers::<2>(3, "the measurement")?;
            let sqrt = line.numbers::<3>(5, "an information entry")?;
            let information = information_from_sqrt::<2, 3>(&sqrt);
            let measurement = Measurement::SE2XY { point, information };
            line.edge(
                line.id(1)?,
                line.id(2)?,
                measurement,
                Deferred::IsamLandmark,
            )
        }
        Tag::Point3 => {
            let sqrt = line.numbers::<6>(6, "a square-root information entry")?;
            let (from, to) = (line.id(1)?, line.id(2)?);
            let measurement = Measurement::PointInPose3 {
                point: line.numbers::<3>(3, "the point")?,
                information: information_from_sqrt::<3, 6>(&sqrt),
            };
            line.edge(from, to, measurement, Deferred::IsamLandmark)
        }
    })
}
