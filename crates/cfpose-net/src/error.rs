//! The one error type of `cfpose-net`, grouped by cause.

/// What can go wrong selecting devices, building, loading or running networks.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A device string that is not `cpu`, `cuda` or `cuda:N`.
    #[error("device {given:?}: {reason}")]
    Device { given: String, reason: String },
    /// A model configuration that cannot build a network (unknown preset or fusion name, a
    /// width or count that is not positive).
    #[error("model config: {0}")]
    Config(String),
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

/// Result alias of this crate.
pub type Result<T, E = NetError> = std::result::Result<T, E>;
