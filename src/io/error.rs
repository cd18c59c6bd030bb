//! Load errors that name the file, the line, the column and what was expected.

use std::path::PathBuf;

use thiserror::Error;

/// Why a file could not be loaded; the message names the file and, for a parse error, the line and column.
#[derive(Debug, Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        source: std::io::Error,
    },
    /// A line does not say what its record needs.
    #[error("{}:{line}:{column}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The 1-based line.
        line: usize,
        /// The 1-based column of the offending token.
        column: usize,
        /// What was expected and what was found.
        message: String,
    },
    /// The file as a whole is not valid (no records, an undecidable format, a dangling reference).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
}
