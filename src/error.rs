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

    /// `PATH: what: error` for an I/O error while making an output (`what` says what failed:
    /// "cannot write", "cannot create folder"): the work failed (exit 1) when the machine ran out
    /// of room for it — a full disk, a quota, a file-size limit — since the input was good; any
    /// other error (no permission, not a folder, a read-only file system) means an output path
    /// that cannot be written, bad usage (exit 2).
    pub fn io(path: &Path, what: &str, error: &std::io::Error) -> Self {
        use std::io::ErrorKind::{FileTooLarge, QuotaExceeded, StorageFull};
        let message = format!("{}: {what}: {error}", path.display());
        match error.kind() {
            StorageFull | QuotaExceeded | FileTooLarge => Error::Failed(message),
            _ => Error::Input(message),
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::ErrorKind;

    #[test]
    fn an_output_that_runs_out_of_room_is_a_failure_and_one_that_cannot_be_written_bad_usage() {
        let path = Path::new("out/map.ply");
        for (kind, code) in [
            (ErrorKind::StorageFull, 1),
            (ErrorKind::QuotaExceeded, 1),
            (ErrorKind::FileTooLarge, 1),
            (ErrorKind::PermissionDenied, 2),
            (ErrorKind::NotADirectory, 2),
            (ErrorKind::ReadOnlyFilesystem, 2),
        ] {
            let error = Error::io(path, "cannot write", &std::io::Error::from(kind));
            assert_eq!(error.exit_code(), code, "{kind:?}");
            assert!(
                error.to_string().starts_with("out/map.ply: cannot write: "),
                "{error}"
            );
        }
    }
}
