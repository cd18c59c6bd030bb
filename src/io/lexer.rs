//! The lexer the pose-graph formats share (g2o, TORO/HOG-Man, iSAM): numbered lines read with
//! a length bound, tokens with their columns, numbers and ids checked where they are read, and
//! the [`Record`] a line contributes before the file's format is known.

use std::io::{BufRead, Read};
use std::path::Path;

use super::error::LoadError;
use crate::dataset::{Edge, Measurement, SensorOffset, Vertex};

/// The longest line accepted. A g2o `EDGE_SE3:QUAT` line takes about 300 bytes; a longer line
/// is an error rather than an unbounded allocation.
pub const MAX_LINE_BYTES: usize = 1 << 16;

/// The lines of a file as (1-based number, text), read one at a time so that memory grows with
/// the graph, not the file; a line longer than [`MAX_LINE_BYTES`] or not UTF-8 is an error.
pub(super) fn file_lines(
    file: std::fs::File,
    path: &Path,
) -> impl Iterator<Item = Result<(usize, String), LoadError>> + '_ {
    let mut reader = std::io::BufReader::new(file);
    let mut buf = Vec::new();
    let mut number = 0;
    std::iter::from_fn(move || {
        buf.clear();
        number += 1;
        let read = (&mut reader)
            .take(MAX_LINE_BYTES as u64 + 1)
            .read_until(b'\n', &mut buf);
        let error = |column, message| LoadError::Parse {
            path: path.to_owned(),
            line: number,
            column,
            message,
        };
        match read {
            Err(source) => Some(Err(LoadError::Io {
                path: path.to_owned(),
                source,
            })),
            Ok(0) => None,
            Ok(_) if buf.len() > MAX_LINE_BYTES && buf.last() != Some(&b'\n') => Some(Err(error(
                MAX_LINE_BYTES + 1,
                format!("expected a line of at most {MAX_LINE_BYTES} bytes"),
            ))),
            Ok(_) => Some(
                String::from_utf8(std::mem::take(&mut buf))
                    .map(|text| (number, text))
                    .map_err(|e| {
                        error(
                            e.utf8_error().valid_up_to() + 1,
                            "expected UTF-8 text".into(),
                        )
                    }),
            ),
        }
    })
}

/// The lines of an in-memory text as (1-based number, text).
pub(super) fn text_lines(text: &str) -> impl Iterator<Item = Result<(usize, String), LoadError>> {
    text.lines()
        .enumerate()
        .map(|(i, l)| Ok((i + 1, l.to_owned())))
}

/// How many fields follow a tag, and what they are (for the message when the count is wrong).
#[derive(Clone, Copy, Debug)]
pub(super) struct Fields {
    /// The field count, or the least count when `variadic`.
    pub count: usize,
    /// Whether more than `count` fields are allowed (`FIX id…`).
    pub variadic: bool,
    /// The fields in words, e.g. `"id x y theta"`.
    pub what: &'static str,
}

impl Fields {
    /// Exactly `count` fields.
    pub const fn exactly(count: usize, what: &'static str) -> Fields {
        Fields {
            count,
            variadic: false,
            what,
        }
    }
}

/// One line being parsed: its tokens and enough context for error messages.
pub(super) struct Line<'a> {
    pub text: &'a str,
    pub number: usize,
    pub tokens: &'a [&'a str],
    pub path: &'a Path,
}

impl Line<'_> {
    /// The 1-based column of token `k` (one past the end for a missing token).
    fn column_of(&self, k: usize) -> usize {
        self.tokens
            .get(k)
            .map(|t| t.as_ptr() as usize - self.text.as_ptr() as usize + 1)
            .unwrap_or(self.text.len() + 1)
    }

    /// A parse error at token `k`.
    pub fn error(&self, k: usize, message: String) -> LoadError {
        LoadError::Parse {
            path: self.path.to_owned(),
            line: self.number,
            column: self.column_of(k),
            message,
        }
    }

    /// An error unless the tag's field count is met.
    pub fn check_fields(&self, fields: Fields) -> Result<(), LoadError> {
        let found = self.tokens.len() - 1;
        let ok = if fields.variadic {
            found >= fields.count
        } else {
            found == fields.count
        };
        if ok {
            return Ok(());
        }
        let Fields { count, what, .. } = fields;
        let found = if found < count {
            format!("the line ends after {found}")
        } else {
            format!("found {found}")
        };
        Err(self.error(
            self.tokens.len().min(count + 1),
            format!(
                "{} expects {count} fields ({what}); {found}",
                self.tokens[0]
            ),
        ))
    }

    /// Token `k` as a finite number; `what` names it in the error.
    pub fn number(&self, k: usize, what: &str) -> Result<f64, LoadError> {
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

    /// Token `k` as a vertex id.
    pub fn id(&self, k: usize) -> Result<u64, LoadError> {
        let tok = self.tokens[k];
        tok.parse::<u64>().map_err(|_| {
            self.error(
                k,
                format!("expected a vertex id (a non-negative integer below 2^64), found `{tok}`"),
            )
        })
    }

    /// The edge record of this line from `from` to `to`, with what remains to be done with it
    /// once the whole file is read.
    pub fn edge(&self, from: u64, to: u64, measurement: Measurement, deferred: Deferred) -> Record {
        Record::Edge(
            Edge {
                from,
                to,
                measurement,
                line: self.number,
            },
            deferred,
        )
    }

    /// Tokens `first..first + N` as finite numbers.
    pub fn numbers<const N: usize>(&self, first: usize, what: &str) -> Result<[f64; N], LoadError> {
        let mut out = [0.0; N];
        for (i, v) in out.iter_mut().enumerate() {
            *v = self.number(first + i, what)?;
        }
        Ok(out)
    }
}

/// What one line contributes, before the file's format is known.
// A record lives for one line and is moved into the collections at once: boxing the large
// edge variant would only add an allocation per line.
#[allow(clippy::large_enum_variant)]
pub(super) enum Record {
    Vertex(Vertex),
    /// An edge, and what remains to be done with it once the whole file is read.
    Edge(Edge, Deferred),
    Offset(SensorOffset),
    Fix(Vec<u64>),
}

/// The part of an edge that depends on the whole file.
pub(super) enum Deferred {
    Nothing,
    /// EDGE2's six entries: TORO's information order or iSAM's square root.
    Edge2Information([f64; 6]),
    /// EDGE3's 21 entries: TORO's information or iSAM's square root.
    Edge3Information([f64; 21]),
    /// An iSAM landmark or point number, moved past the pose ids.
    IsamLandmark,
}
