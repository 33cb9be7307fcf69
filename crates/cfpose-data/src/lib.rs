//! Data for cfpose: meshes (PLY, OBJ, YCB `points.xyz`), datasets (BOP scenewise, original
//! YCB-Video, DenseFusion's preprocessed LineMOD) behind one [`Dataset`] view, pose results
//! (BOP19 CSV, DenseFusion's YCB layout), and the evaluation behind `cfpose eval`.
//!
//! Units: metres inside. Millimetres appear only where a format stores them (BOP, LineMOD,
//! results CSV), converted at the reader/writer. Nothing here depends on libtorch.

pub mod dataset;
pub mod depth_seg;
pub mod error;
pub mod eval;
pub mod frame_io;
pub mod imageio;
pub mod io;
pub mod masks;
pub mod mesh;
pub mod model_set;
pub mod objects;
pub mod overlay;
pub mod plot;
pub mod poses_file;
pub mod render;
pub mod results;
pub mod sample;
pub mod seed;
pub mod synth;
pub mod types;

pub use error::{DataError, Result};
/// One RGB-D frame in memory: 8-bit RGB and depth in metres (what `cfpose_net::Estimator::estimate`
/// takes).
pub type RgbdFrame = sample::FrameImages;
pub use types::{Dataset, DatasetFormat, Estimate, FrameInfo, GtInstance, ObjectInfo, Roi, Target};

/// Millimetres per metre, for the format boundaries.
pub const MM_PER_M: f64 = 1000.0;
