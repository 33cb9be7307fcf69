//! The one error type of `cfpose-net`, grouped by cause.

/// What can go wrong selecting devices, building, loading or running networks.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A device string that is not `cpu`, `cuda` or `cuda:N`.
    #[error("device {given:?}: {reason}")]
    Device { given: String, reason: String },
    /// A configuration value that cannot build a network or start a run (unknown preset or
    /// fusion name, a width or count that is not positive, a schedule number out of range).
    /// `field` is the dotted config path (`num_points`, `train.lr`, `model.stages`).
    #[error("config {field}: {reason}")]
    Config { field: String, reason: String },
    /// A config file (`config.toml`, `seg_train.toml`) that cannot be parsed or written;
    /// `reason` names the field and the line.
    #[error("config file {}: {reason}", path.display())]
    ConfigFile {
        path: std::path::PathBuf,
        reason: String,
    },
    /// A run folder that cannot start or resume a run (it already holds one, or it has no
    /// checkpoint to resume from).
    #[error("run folder {}: {reason}", path.display())]
    RunDir {
        path: std::path::PathBuf,
        reason: String,
    },
    /// A training loss that became non-finite: the run stopped, and `kept` is the folder
    /// holding the last good weights (the checkpoint, or the latest epoch's weights).
    #[error(
        "{phase} training loss became {loss} at epoch {epoch}, step {step}; stopped, the last \
         good weights are kept in {}. Try a lower lr or check the data (depth scale, GT poses)",
        kept.display()
    )]
    Diverged {
        /// `estimator`, `refiner` or `segmentation`.
        phase: String,
        epoch: usize,
        step: u64,
        loss: f64,
        kept: std::path::PathBuf,
    },
    /// A JSON file of a run or a report (`state.json`, `best.json`, `seg_report.json`) that
    /// cannot be encoded or parsed.
    #[error("JSON {}: {source}", path.display())]
    Json {
        path: std::path::PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A run's `log.jsonl` that cannot be opened, written or read (`line`: the 1-based line
    /// that does not parse).
    #[error(
        "run log {}{}: {source}",
        path.display(),
        line.map_or(String::new(), |l| format!(" line {l}"))
    )]
    Log {
        path: std::path::PathBuf,
        line: Option<usize>,
        #[source]
        source: std::io::Error,
    },
    /// Network inputs whose shapes or values do not fit the model.
    #[error("model input {what}: {reason}")]
    Input { what: String, reason: String },
    /// A PyTorch checkpoint that cannot be read: not a checkpoint, truncated, corrupt, or holding
    /// something the reader does not construct (see [`crate::pth`]). `reason` names the part
    /// that broke and, where there is one, the tensor key.
    #[error("checkpoint {}: {reason}", path.display())]
    Checkpoint {
        path: std::path::PathBuf,
        reason: String,
    },
    /// A checkpoint file (PyTorch's, or our weights and model card, see [`crate::checkpoint`])
    /// that cannot be opened, read or written.
    #[error("checkpoint {}: {source}", path.display())]
    CheckpointIo {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A model card (`model.toml`) that does not parse or describes no valid model. `reason`
    /// names the field (`config.num_points`, `objects[3].obj_id`) and, when parsing, the line.
    #[error("model card {}: {reason}", path.display())]
    ModelCard {
        path: std::path::PathBuf,
        reason: String,
    },
    /// A dataset, sample or output file of the data crate (the message names the file and
    /// the field).
    #[error(transparent)]
    Data(#[from] cfpose_data::DataError),
    /// An error raised by libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

impl NetError {
    /// A [`NetError::Config`] of `field`.
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Config {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The same error with `prefix.` before a [`NetError::Config`]'s field (a nested config:
    /// `model.stages`); other errors unchanged.
    pub fn in_field(self, prefix: &str) -> Self {
        match self {
            Self::Config { field, reason } => Self::Config {
                field: format!("{prefix}.{field}"),
                reason,
            },
            other => other,
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = NetError> = std::result::Result<T, E>;
