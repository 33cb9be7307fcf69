//! The networks of the paper (Section III) on the DenseFusion architecture
//! (`reference_spec.md` §2–§8, §16):
//!
//! * [`pspnet`]: the colour branch, PSPNet on a modified ResNet-18 (§2);
//! * [`posenet`]: `PoseNetFeat`, the estimator heads and [`PoseNet`] (§3–§5);
//! * [`mmcl`]: IntraMCM, InterMCM and the fusion variants (paper III-B/C, §16);
//! * [`refiner`]: `PoseRefineNetFeat`, [`PoseRefineNet`] and one refinement step (§8);
//! * [`pose`]: [`BatchPose`], [`RefineDelta`] and [`quaternion_to_matrix`] (§6–§8);
//! * `layers`: the layers the estimator and the refiner share (1×1 conv, linear, the first
//!   per-point levels, the per-object slice);
//! * [`segnet`]: the semantic segmentation of frames, a vanilla [`SegNet`] (paper III-A, §18);
//! * [`unet`]: the U-Net body a [`SegNetConfig`] can select instead;
//! * [`segclass`]: the depth-segment classifier it can select (the CPU default).
//!
//! Build one from a [`ModelConfig`] preset:
//!
//! ```no_run
//! use cfpose_net::model::{ModelConfig, PoseNet, PoseRefineNet};
//! let cfg = ModelConfig::paper_ycbv();
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let estimator = PoseNet::new(&vs.root(), &cfg).unwrap();
//! let rvs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let refiner = PoseRefineNet::new(&rvs.root(), &cfg).unwrap();
//! # let _ = (estimator, refiner);
//! ```
//!
//! Variable names equal the keys of DenseFusion's released checkpoints (§17.1), so the estimator
//! and the refiner each live at the root of their own `VarStore`.

pub mod config;
mod layers;
pub mod mmcl;
pub mod pose;
pub mod posenet;
pub mod pspnet;
pub mod refiner;
pub mod segclass;
pub mod segnet;
pub mod unet;

pub use config::{Fusion, MmclLevel, ModelConfig, Widths};
pub use mmcl::Mmcl;
pub use pose::{BatchPose, RefineDelta, quaternion_to_matrix};
pub use posenet::{InputDims, PoseNet, PoseNetFeat, PoseNetOutput};
pub use pspnet::PspNet;
pub use refiner::{PoseRefineNet, PoseRefineNetFeat};
pub use segnet::{SegArch, SegNet, SegNetConfig};
pub use unet::UNet;

use tch::nn;

/// Sum of the element counts of a `VarStore`'s trainable variables.
pub fn count_parameters(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum()
}
