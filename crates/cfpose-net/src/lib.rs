//! The Correlation Fusion network in tch/libtorch (paper Section III, `reference_spec.md`).
//!
//! Tensor, device and optimiser calls go through [`engine`], so the models do not depend on
//! the engine's API directly (DESIGN.md engine notes).

pub mod checkpoint;
pub mod engine;
pub mod error;
pub mod infer;
pub mod loss;
pub mod model;
pub mod optim;
pub mod pth;
pub mod seg;
pub mod train;
pub mod weights;

pub use engine::{DeviceSpec, EngineInfo};
pub use error::{NetError, Result};
