//! Geometry for 6D pose estimation: rigid poses, quaternions, pinhole intrinsics, object
//! symmetries, and the pose-error metrics of bop_toolkit and the YCB-Video toolbox.
//!
//! Conventions (DESIGN.md): metres and radians, `x_cam = R x_model + t`, OpenCV camera
//! (x right, y down, z forward), pixel centres at integer coordinates, quaternions (w, x, y, z).
//! Nothing here depends on libtorch.

pub mod camera;
pub mod error;
pub mod icp;
pub mod kdtree;
pub mod metrics;
pub mod model;
pub mod pose;
pub mod symmetry;
pub mod turns;

pub use camera::{DepthView, Intrinsics};
pub use error::GeomError;
pub use model::ModelPoints;
pub use pose::Pose;
pub use symmetry::{ContinuousSymmetry, Symmetries};

/// A 3D point or vector in metres.
pub type Vec3 = [f64; 3];
