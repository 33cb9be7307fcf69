//! The one error type of `cfpose-data`, grouped by cause. Every variant names the file (or,
//! for in-memory input, the field).

use std::path::PathBuf;

use cfpose_geom::GeomError;

/// `" line N"` when a line is known, else nothing.
fn at_line(line: &Option<usize>) -> String {
    line.map(|l| format!(" line {l}")).unwrap_or_default()
}

/// What can go wrong reading or writing meshes, datasets, results and reports.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file system refused (missing file, permissions, disk full).
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Text or binary content that does not parse: names the line (when known) and the field.
    #[error("{}{}: {field}: {reason}", .path.display(), at_line(.line))]
    Parse {
        path: PathBuf,
        line: Option<usize>,
        field: String,
        reason: String,
    },
    /// An image that cannot be decoded or has the wrong size, depth or channel count.
    #[error("{}: image: {reason}", .path.display())]
    Image { path: PathBuf, reason: String },
    /// Content that parses but contradicts itself or another file (sizes, counts, ids).
    #[error("{}: {field}: {reason}", .path.display())]
    Invalid {
        path: PathBuf,
        field: String,
        reason: String,
    },
    /// An object id that the dataset does not define.
    #[error("{}{}: unknown object id {obj_id}", .path.display(), at_line(.line))]
    UnknownObject {
        path: PathBuf,
        line: Option<usize>,
        obj_id: u32,
    },
    /// A pose, camera or model rejected by the geometry checks (e.g. a non-orthonormal rotation).
    #[error("{}{}: {field}: {source}", .path.display(), at_line(.line))]
    Geometry {
        path: PathBuf,
        line: Option<usize>,
        field: String,
        #[source]
        source: GeomError,
    },
    /// A setting, or an in-memory input (sample builder, loader), that cannot work: no file
    /// is involved, so it names the field.
    #[error("{field}: {reason}")]
    Config { field: String, reason: String },
    /// A dataset folder whose layout matches none of the known formats.
    #[error("{}: not a recognised dataset ({reason})", .path.display())]
    UnknownFormat { path: PathBuf, reason: String },
}

/// Result alias of this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;

impl DataError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// A parse error on `path` at an optional line, naming the field.
    pub fn parse(
        path: impl Into<PathBuf>,
        line: Option<usize>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Parse {
            path: path.into(),
            line,
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// An inconsistency in `path`, naming the field.
    pub fn invalid(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }
}
