//! Errors of the grasp experiment, grouped by cause.

use std::path::PathBuf;

/// What can go wrong in `cfpose-sim`.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A mesh the physics or the planner cannot use (no faces, degenerate hull).
    #[error("object {name}: {field}: {reason}")]
    Mesh {
        name: String,
        field: &'static str,
        reason: String,
    },
    /// A configuration value out of range.
    #[error("{field}: {reason}")]
    Config { field: &'static str, reason: String },
    /// Reading or writing a file failed.
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that does not parse or contradicts itself; names the field.
    #[error("{}: {field}: {reason}", .path.display())]
    Parse {
        path: PathBuf,
        field: String,
        reason: String,
    },
    /// The perception (a pose estimator behind [`crate::Perception`]) failed.
    #[error("perception {name}: {reason}")]
    Perception { name: String, reason: String },
    /// Rendering, plotting or another cfpose-data step failed.
    #[error(transparent)]
    Data(#[from] cfpose_data::DataError),
}

/// `Result` with [`SimError`].
pub type Result<T> = std::result::Result<T, SimError>;
