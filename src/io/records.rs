//! The line handling that tether's simple text formats share (TUM, maps, pose times, MRCLAM's
//! `.dat` files): blank lines and `#` comments skipped, fields split on whitespace, numbers
//! required finite.

use std::path::Path;

use super::error::LoadError;

/// The non-blank, non-comment lines of `text` as (1-based line number, fields).
pub(crate) fn records(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(idx, raw)| {
        let content = raw.split('#').next().unwrap_or("").trim();
        (!content.is_empty()).then(|| (idx + 1, content.split_ascii_whitespace().collect()))
    })
}

/// A parse error at `line` of `path`.
pub(crate) fn error_at(path: &Path, line: usize, message: String) -> LoadError {
    LoadError::Parse {
        path: path.to_owned(),
        line,
        column: 1,
        message,
    }
}

/// `field` as a finite number, or an error naming it.
pub(crate) fn finite(path: &Path, line: usize, field: &str) -> Result<f64, LoadError> {
    field
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| {
            error_at(
                path,
                line,
                format!("expected a finite number, found `{field}`"),
            )
        })
}
