//! The networks of the paper (Section III) on the DenseFusion architecture
//! (`reference_spec.md` §2–§8, §16):
//!
//! * [`pspnet`]: the colour branch, PSPNet on a modified ResNet-18 (§2);
//! * [`posenet`]: `PoseNetFeat`, the estimator heads and [`PoseNet`] (§3–§5);
//! * [`mmcl`]: IntraMCM, InterMCM and the fusion variants (paper III-B/C, §16);
//! * [`refiner`]: `PoseRefineNetFeat`, [`PoseRefineNet`] and one refinement step (§8);
//! * [`segnet`]: the semantic segmentation of frames, a vanilla [`SegNet`] (paper III-A, §18);
//! * [`unet`]: the U-Net body a [`SegNetConfig`] can select instead (the CPU default).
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
pub mod mmcl;
pub mod posenet;
pub mod pspnet;
pub mod refiner;
pub mod segnet;
pub mod unet;

pub use config::{Fusion, MmclLevel, ModelConfig, Widths};
pub use mmcl::Mmcl;
pub use posenet::{Estimation, PoseNet, PoseNetFeat, PoseNetOutput, StageTimes};
pub use pspnet::PspNet;
pub use refiner::{BatchPose, PoseRefineNet, PoseRefineNetFeat, RefineDelta};
pub use segnet::{SegArch, SegNet, SegNetConfig};
pub use unet::UNet;

use tch::nn;

/// PyTorch's default initialisation of Conv and Linear layers: weights and biases uniform in
/// ±1/sqrt(fan_in) (kaiming_uniform with a = sqrt(5) gives the same bound for the weights).
/// tch's own default (Kaiming with the ReLU gain) would be sqrt(6) times wider.
fn torch_default_init(fan_in: i64) -> nn::Init {
    let bound = 1.0 / (fan_in as f64).sqrt();
    nn::Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// A kernel-1 Conv1d with bias (a per-point linear map), PyTorch-initialised.
/// Weight (out, in, 1), bias (out).
fn conv1x1(vs: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Conv1D {
    let init = torch_default_init(in_dim);
    let cfg = nn::ConvConfig {
        ws_init: init,
        bs_init: init,
        ..Default::default()
    };
    nn::conv1d(vs, in_dim, out_dim, 1, cfg)
}

/// A Linear layer with bias, PyTorch-initialised. Weight (out, in), bias (out).
fn linear(vs: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Linear {
    let init = torch_default_init(in_dim);
    let cfg = nn::LinearConfig {
        ws_init: init,
        bs_init: Some(init),
        bias: true,
    };
    nn::linear(vs, in_dim, out_dim, cfg)
}

/// Sum of the element counts of a `VarStore`'s trainable variables.
pub fn count_parameters(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum()
}
