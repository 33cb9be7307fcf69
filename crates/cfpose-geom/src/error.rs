//! Errors of the geometry crate.

/// What can go wrong when building geometric objects from numbers read elsewhere.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeomError {
    /// A number that must be finite was NaN or infinite.
    #[error("{what} contains a non-finite value")]
    NonFinite { what: &'static str },
    /// A rotation matrix whose `R^T R` departs from the identity by more than the tolerance.
    #[error(
        "rotation is not orthonormal: max |R^T R - I| = {deviation:.3e} (tolerance {tolerance:.1e})"
    )]
    NotOrthonormal { deviation: f64, tolerance: f64 },
    /// A rotation matrix with determinant -1 (a reflection).
    #[error("rotation has determinant {det:.6} (a reflection, not a rotation)")]
    Reflection { det: f64 },
    /// A quaternion too close to zero to normalise.
    #[error("quaternion has zero norm")]
    ZeroQuaternion,
    /// Camera intrinsics that cannot describe a pinhole camera.
    #[error("invalid intrinsics: {reason}")]
    Intrinsics { reason: String },
    /// A depth window whose pixel count does not match its size.
    #[error("invalid depth view: {reason}")]
    DepthView { reason: String },
    /// A point set that cannot serve as an object model.
    #[error("invalid model points: {reason}")]
    Model { reason: String },
}
