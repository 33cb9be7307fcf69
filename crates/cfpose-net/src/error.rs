//! The one error type of `cfpose-net`, grouped by cause.

/// What can go wrong selecting devices, building, loading or running networks.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A device string that is not `cpu`, `cuda` or `cuda:N`.
    #[error("device {given:?}: {reason}")]
    Device { given: String, reason: String },
    /// An error raised by libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Result alias of this crate.
pub type Result<T, E = NetError> = std::result::Result<T, E>;
