//! The library's error type and its mapping to the documented exit codes (DESIGN.md §2):
//! 2 for bad usage or bad input, 1 for work that failed on good input.

use std::path::Path;

/// Every error the library returns. Each message names the file and, where known, the field or
/// record, and says what was expected.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad usage or bad input: an unreadable file, a schema violation, a missing field (exit 2).
    #[error("{0}")]
    Input(String),
    /// A manifest or file with several problems, one line each (exit 2).
    #[error("{}", .0.join("\n"))]
    Invalid(Vec<String>),
    /// The work failed on good input: a solver diverged, a model failed (exit 1).
    #[error("{0}")]
    Failed(String),
}

impl Error {
    /// `PATH: message` as an input error.
    pub fn input(path: &Path, message: impl std::fmt::Display) -> Self {
        Error::Input(format!("{}: {message}", path.display()))
    }

    /// The process exit code for this error (DESIGN.md §2).
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input(_) | Error::Invalid(_) => 2,
            Error::Failed(_) => 1,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
