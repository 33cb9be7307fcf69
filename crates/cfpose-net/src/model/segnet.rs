//! The segmentation network of paper III-A: a vanilla SegNet (`reference_spec.md` §18), a
//! VGG-style encoder–decoder with BatchNorm, 2×2 max-pool indices and unpooling.
//!
//! Frame [B, 3, H, W] (normalised on the 0–255 scale as the pose net's crops, §12.4) →
//! per-pixel class logits [B, C, H, W], class 0 = background. The frame is first area-downscaled
//! by `input_downscale` (so a 640×480 frame can run at 320×240 or less) and the logits are
//! upsampled back bilinearly, so the output always has the input's size.
//!
//! Encoder stage s (1-based) has `convs(s)` 3×3 conv + BatchNorm + ReLU layers at width
//! `width(s) = min(base_channels · 2^(s−1), max_channels)`, then a 2×2 max-pool that keeps its
//! indices. Decoder stage s unpools with those indices and mirrors the convs; its last conv
//! maps to `width(s−1)`, and that of stage 1 to the C classes, without BatchNorm or ReLU.
//! Variables are named like DenseFusion's `vanilla_segmentation/segnet.py` (`conv11`, `bn11`,
//! …, `conv53d`, `bn53d`, …, `conv11d`; inferred from the reference layout, not checked
//! against a released checkpoint, which §18 does not list).
//!
//! ```no_run
//! use cfpose_net::model::{SegNet, SegNetConfig};
//! let cfg = SegNetConfig::small(9);
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let net = SegNet::new(&vs.root(), &cfg).unwrap();
//! let img = tch::Tensor::zeros([1, 3, 240, 320], (tch::Kind::Float, tch::Device::Cpu));
//! let logits = net.forward_t(&img, false).unwrap(); // [1, 9, 240, 320]
//! # let _ = logits;
//! ```

use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use super::layers::torch_default_init;
use super::segclass::SegmentNet;
use super::unet::UNet;
use crate::{NetError, Result};

/// BatchNorm momentum of the reference (`batchNorm_momentum = 0.1`).
pub const BN_MOMENTUM: f64 = 0.1;
/// PyTorch's BatchNorm epsilon.
pub const BN_EPS: f64 = 1e-5;
/// Side of the 3×3 convolutions.
pub const CONV_KERNEL: i64 = 3;
/// Channels of the network input (RGB).
pub const IMAGE_CHANNELS: i64 = 3;
/// Side and stride of the max-pool / unpool.
pub const POOL: i64 = 2;
/// Stages whose conv count is fixed at [`SHALLOW_STAGE_CONVS`] (VGG-16's first two).
pub const SHALLOW_STAGES: usize = 2;
/// Convs in each of the first [`SHALLOW_STAGES`] stages (VGG-16).
pub const SHALLOW_STAGE_CONVS: usize = 2;
/// Most stages and convs per stage: the variable names (`conv{stage}{conv}`) use one digit each.
pub const MAX_STAGES: usize = 9;
pub const MAX_STAGE_CONVS: usize = 9;
/// Classes of the reference network on YCB-Video: 21 objects + background.
pub const REFERENCE_NUM_CLASSES: i64 = 22;
/// The preset names [`SegNetConfig::preset`] accepts.
pub const SEG_PRESETS: [&str; 4] = ["segments", "unet", "small", "reference"];

/// The network body a [`SegNetConfig`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SegArch {
    /// The vanilla SegNet of §18: max-pool indices, unpooling, no skip connections.
    #[default]
    #[serde(rename = "segnet")]
    SegNet,
    /// A U-Net: bilinear upsampling and concatenated encoder features ([`super::unet`]).
    #[serde(rename = "unet")]
    UNet,
    /// Depth segments named by a crop classifier ([`super::segclass`]): crops
    /// [N, 5, S, S] → [N, C].
    #[serde(rename = "segments")]
    Segments,
}

/// Every shape-determining choice of the SegNet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegNetConfig {
    /// The body; cards written before it existed are SegNets.
    #[serde(default)]
    pub arch: SegArch,
    /// Output classes: background (index 0) plus the objects.
    pub num_classes: i64,
    /// Width of stage 1; stage s has `min(base_channels · 2^(s−1), max_channels)`.
    pub base_channels: i64,
    pub max_channels: i64,
    /// Encoder stages (each ends in a max-pool; the decoder mirrors them).
    pub stages: usize,
    /// Convs of every stage after the second (VGG-16: 3; the first two always have 2).
    pub deep_stage_convs: usize,
    /// The frame is area-downscaled by this factor before the network; 1 = full resolution.
    pub input_downscale: u32,
    /// [`SegArch::Segments`]: side of the square crops the classifier takes, pixels (unused,
    /// 0, by the per-pixel bodies).
    #[serde(default)]
    pub crop_px: u32,
}

impl SegNetConfig {
    /// §18's network: VGG-16 widths 64–128–256–512–512, 2-2-3-3-3 convs, full resolution.
    pub fn reference(num_classes: i64) -> Self {
        Self {
            arch: SegArch::SegNet,
            num_classes,
            base_channels: 64,
            max_channels: 512,
            stages: 5,
            deep_stage_convs: 3,
            input_downscale: 1,
            crop_px: 0,
        }
    }

    /// A CPU-sized network (about 290 thousand parameters): widths 16–32–64–64, two convs
    /// per stage, at half the frame's resolution.
    pub fn small(num_classes: i64) -> Self {
        Self {
            arch: SegArch::SegNet,
            num_classes,
            base_channels: 16,
            max_channels: 64,
            stages: 4,
            deep_stage_convs: 2,
            input_downscale: 2,
            crop_px: 0,
        }
    }

    /// The CPU default (BENCHMARKS.md, segmentation): a U-Net with widths 16–32–64–128 (three
    /// poolings), two convs per level, at half the frame's resolution.
    pub fn unet(num_classes: i64) -> Self {
        Self {
            arch: SegArch::UNet,
            num_classes,
            base_channels: 16,
            max_channels: 128,
            stages: 3,
            deep_stage_convs: 2,
            input_downscale: 2,
            crop_px: 0,
        }
    }

    /// The segment classifier, the CPU default (BENCHMARKS.md, segmentation): 32×32 crops,
    /// widths 16–32–64–64 (four poolings), one conv per stage after the first two.
    pub fn segments(num_classes: i64) -> Self {
        Self {
            arch: SegArch::Segments,
            num_classes,
            base_channels: 16,
            max_channels: 64,
            stages: 4,
            deep_stage_convs: 1,
            input_downscale: 1,
            crop_px: 32,
        }
    }

    /// A named preset (`segments`, `unet`, `small`, `reference`) for `num_classes` classes.
    pub fn preset(name: &str, num_classes: i64) -> Result<Self> {
        match name.trim().to_ascii_lowercase().as_str() {
            "segments" => Ok(Self::segments(num_classes)),
            "unet" => Ok(Self::unet(num_classes)),
            "small" => Ok(Self::small(num_classes)),
            "reference" | "paper" => Ok(Self::reference(num_classes)),
            _ => Err(NetError::config(
                "preset",
                format!(
                    "segmentation preset {name:?}: expected one of {}",
                    SEG_PRESETS.join(", ")
                ),
            )),
        }
    }

    /// The preset this config equals, if any.
    pub fn preset_name(&self) -> Option<&'static str> {
        SEG_PRESETS
            .into_iter()
            .find(|p| Self::preset(p, self.num_classes).is_ok_and(|c| &c == self))
    }

    /// Width of 1-based stage `s`.
    pub fn width(&self, s: usize) -> i64 {
        let doubled = u32::try_from(s - 1)
            .ok()
            .and_then(|e| self.base_channels.checked_mul(1i64 << e.min(32)));
        doubled.map_or(self.max_channels, |w| w.min(self.max_channels))
    }

    /// Convs of 1-based stage `s`.
    pub fn convs(&self, s: usize) -> usize {
        if s <= SHALLOW_STAGES {
            SHALLOW_STAGE_CONVS
        } else {
            self.deep_stage_convs
        }
    }

    /// The smallest frame (or, for [`SegArch::Segments`], crop) side the network takes:
    /// every stage must keep at least one pixel.
    pub fn min_input_side(&self) -> i64 {
        i64::from(self.input_downscale) << self.stages
    }

    /// Channels of the network input: RGB, or RGB and the segment mask.
    pub fn input_channels(&self) -> i64 {
        match self.arch {
            SegArch::Segments => super::segclass::SEGMENT_CHANNELS,
            SegArch::SegNet | SegArch::UNet => IMAGE_CHANNELS,
        }
    }

    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| Err(NetError::config(field, reason));
        if self.num_classes < 2 {
            return bad(
                "num_classes",
                format!("{} (background plus at least one object)", self.num_classes),
            );
        }
        if self.base_channels < 1 || self.max_channels < self.base_channels {
            return bad(
                "base_channels",
                format!(
                    "{} with max_channels {}: need 1 <= base_channels <= max_channels",
                    self.base_channels, self.max_channels
                ),
            );
        }
        if !(1..=MAX_STAGES).contains(&self.stages) {
            return bad(
                "stages",
                format!("{} is not in 1..={MAX_STAGES}", self.stages),
            );
        }
        if !(1..=MAX_STAGE_CONVS).contains(&self.deep_stage_convs) {
            return bad(
                "deep_stage_convs",
                format!("{} is not in 1..={MAX_STAGE_CONVS}", self.deep_stage_convs),
            );
        }
        if self.input_downscale == 0 {
            return bad("input_downscale", "must be at least 1".into());
        }
        if self.arch == SegArch::Segments && self.input_downscale != 1 {
            return bad(
                "input_downscale",
                format!(
                    "{}: the segment classifier takes its crops at 1",
                    self.input_downscale
                ),
            );
        }
        if self.arch == SegArch::Segments && i64::from(self.crop_px) < self.min_input_side() {
            return bad(
                "crop_px",
                format!(
                    "{} is below {} (2^{} stages): the segment classifier needs crops that \
                     survive every pooling",
                    self.crop_px,
                    self.min_input_side(),
                    self.stages
                ),
            );
        }
        Ok(())
    }
}

/// A 3×3 conv with bias, PyTorch-initialised. Weight (out, in, 3, 3), bias (out).
fn conv3x3(vs: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Conv2D {
    let init = torch_default_init(in_dim * CONV_KERNEL * CONV_KERNEL);
    let cfg = nn::ConvConfig {
        padding: CONV_KERNEL / 2,
        ws_init: init,
        bs_init: init,
        ..Default::default()
    };
    nn::conv2d(vs, in_dim, out_dim, CONV_KERNEL, cfg)
}

/// 3×3 conv → BatchNorm → ReLU, the unit of every stage. Variables `{conv}.weight`,
/// `{conv}.bias` and `{bn}.{weight,bias,running_mean,running_var}`.
#[derive(Debug)]
pub struct ConvBnRelu {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
}

impl ConvBnRelu {
    pub fn new(vs: &nn::Path, conv: &str, bn: &str, in_dim: i64, out_dim: i64) -> Self {
        let cfg = nn::BatchNormConfig {
            momentum: BN_MOMENTUM,
            eps: BN_EPS,
            // PyTorch starts the scale at 1; tch's default draws it from U(0, 1).
            ws_init: nn::Init::Const(1.0),
            bs_init: nn::Init::Const(0.0),
            ..Default::default()
        };
        Self {
            conv: conv3x3(&(vs / conv), in_dim, out_dim),
            bn: nn::batch_norm2d(vs / bn, out_dim, cfg),
        }
    }

    /// [B, in, h, w] → [B, out, h, w]; `train` uses batch statistics and updates the running
    /// ones.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        x.apply(&self.conv).apply_t(&self.bn, train).relu()
    }
}

/// What an encoder stage hands to its decoder stage.
#[derive(Debug)]
pub struct PoolState {
    /// Argmax positions of the 2×2 max-pool, [B, w, h/2, w/2].
    pub indices: Tensor,
    /// Height and width before pooling (the unpool's output size).
    pub size: [i64; 2],
}

/// One encoder stage: `convs` units, then a 2×2 max-pool with indices.
#[derive(Debug)]
pub struct EncoderStage {
    units: Vec<ConvBnRelu>,
}

impl EncoderStage {
    /// Stage `s` (1-based) from `in_dim` to `width` channels: `conv{s}1` … `conv{s}{convs}`.
    pub fn new(vs: &nn::Path, s: usize, convs: usize, in_dim: i64, width: i64) -> Self {
        let units = (1..=convs)
            .map(|k| {
                let i = if k == 1 { in_dim } else { width };
                ConvBnRelu::new(vs, &format!("conv{s}{k}"), &format!("bn{s}{k}"), i, width)
            })
            .collect();
        Self { units }
    }

    /// [B, in, h, w] → pooled [B, width, ⌊h/2⌋, ⌊w/2⌋] and the pool state.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> (Tensor, PoolState) {
        let mut y = x.shallow_clone();
        for u in &self.units {
            y = u.forward_t(&y, train);
        }
        let s = y.size();
        let (pooled, indices) =
            y.max_pool2d_with_indices([POOL, POOL], [POOL, POOL], [0, 0], [1, 1], false);
        (
            pooled,
            PoolState {
                indices,
                size: [s[2], s[3]],
            },
        )
    }
}

/// One decoder stage: unpool, `convs − 1` units at the stage width, then a unit to `out_dim`
/// (for stage 1 a plain conv to the class logits).
#[derive(Debug)]
pub struct DecoderStage {
    units: Vec<ConvBnRelu>,
    /// Stage 1's last layer: conv to the logits, no BatchNorm, no ReLU.
    logits: Option<nn::Conv2D>,
}

impl DecoderStage {
    /// Decoder of stage `s`: `conv{s}{convs}d` … `conv{s}1d`, `width` → `out_dim`.
    pub fn new(vs: &nn::Path, s: usize, convs: usize, width: i64, out_dim: i64) -> Self {
        let mut units = Vec::with_capacity(convs);
        let mut logits = None;
        for k in (1..=convs).rev() {
            let o = if k == 1 { out_dim } else { width };
            if s == 1 && k == 1 {
                logits = Some(conv3x3(&(vs / format!("conv{s}{k}d")), width, o));
            } else {
                units.push(ConvBnRelu::new(
                    vs,
                    &format!("conv{s}{k}d"),
                    &format!("bn{s}{k}d"),
                    width,
                    o,
                ));
            }
        }
        Self { units, logits }
    }

    /// [B, width, h, w] and the encoder's pool state → [B, out_dim, H, W] (H, W the size
    /// before that pool).
    pub fn forward_t(&self, x: &Tensor, pool: &PoolState, train: bool) -> Tensor {
        let mut y = x.max_unpool2d(&pool.indices, pool.size); // [B, width, H, W]
        for u in &self.units {
            y = u.forward_t(&y, train);
        }
        match &self.logits {
            Some(c) => y.apply(c),
            None => y,
        }
    }
}

/// The segmentation network: its body ([`SegArch`]) and the resolution change around it.
#[derive(Debug)]
pub struct SegNet {
    cfg: SegNetConfig,
    body: SegBody,
}

#[derive(Debug)]
enum SegBody {
    SegNet {
        encoder: Vec<EncoderStage>,
        /// Decoder stages from the deepest (stage `stages`) to stage 1.
        decoder: Vec<DecoderStage>,
    },
    UNet(UNet),
    Segments(SegmentNet),
}

impl SegNet {
    /// Builds under `vs` (variables at its root: `conv11.weight`, `bn11.running_mean`, …).
    pub fn new(vs: &nn::Path, cfg: &SegNetConfig) -> Result<Self> {
        cfg.validate()?;
        match cfg.arch {
            SegArch::UNet => {
                return Ok(Self {
                    cfg: cfg.clone(),
                    body: SegBody::UNet(UNet::new(vs, cfg, IMAGE_CHANNELS)),
                });
            }
            SegArch::Segments => {
                return Ok(Self {
                    cfg: cfg.clone(),
                    body: SegBody::Segments(SegmentNet::new(vs, cfg)),
                });
            }
            SegArch::SegNet => {}
        }
        let mut encoder = Vec::with_capacity(cfg.stages);
        let mut in_dim = IMAGE_CHANNELS;
        for s in 1..=cfg.stages {
            encoder.push(EncoderStage::new(vs, s, cfg.convs(s), in_dim, cfg.width(s)));
            in_dim = cfg.width(s);
        }
        let decoder = (1..=cfg.stages)
            .rev()
            .map(|s| {
                let out = if s == 1 {
                    cfg.num_classes
                } else {
                    cfg.width(s - 1)
                };
                DecoderStage::new(vs, s, cfg.convs(s), cfg.width(s), out)
            })
            .collect();
        Ok(Self {
            cfg: cfg.clone(),
            body: SegBody::SegNet { encoder, decoder },
        })
    }

    pub fn config(&self) -> &SegNetConfig {
        &self.cfg
    }

    /// Normalised frames [B, 3, H, W] → class logits [B, C, H, W]; for
    /// [`SegArch::Segments`], crops [N, 5, S, S] → [N, C]. `train` uses batch statistics in
    /// the BatchNorms (and updates their running averages). Errors when the input is not 4-D
    /// with [`SegNetConfig::input_channels`] channels or a side is below
    /// [`SegNetConfig::min_input_side`].
    pub fn forward_t(&self, img: &Tensor, train: bool) -> Result<Tensor> {
        let size = img.size();
        let min = self.cfg.min_input_side();
        let want = self.cfg.input_channels();
        let &[_, c, h, w] = size.as_slice() else {
            return Err(NetError::Input {
                what: "segmentation image".into(),
                reason: format!("shape {size:?}, expected [B, {want}, H, W]"),
            });
        };
        if c != want || h < min || w < min {
            return Err(NetError::Input {
                what: "segmentation image".into(),
                reason: format!(
                    "shape {size:?}: needs {want} channels and sides of at least {min} pixels \
                     (input_downscale {} × 2^{} stages)",
                    self.cfg.input_downscale, self.cfg.stages
                ),
            });
        }
        let d = i64::from(self.cfg.input_downscale);
        let mut x = if d > 1 {
            img.adaptive_avg_pool2d([h / d, w / d]) // [B, 3, H/d, W/d]
        } else {
            img.shallow_clone()
        };
        match &self.body {
            SegBody::SegNet { encoder, decoder } => {
                let mut pools = Vec::with_capacity(encoder.len());
                for stage in encoder {
                    let (y, pool) = stage.forward_t(&x, train);
                    pools.push(pool);
                    x = y;
                }
                for (stage, pool) in decoder.iter().zip(pools.iter().rev()) {
                    x = stage.forward_t(&x, pool, train);
                }
            }
            SegBody::UNet(unet) => x = unet.forward_t(&x, train),
            // input_downscale is 1 (validated): the crops as they are, [N, C] out.
            SegBody::Segments(net) => return Ok(net.forward_t(&x, train)),
        }
        // x: [B, C, H/d, W/d]
        Ok(if d > 1 {
            x.upsample_bilinear2d([h, w], false, None, None) // [B, C, H, W]
        } else {
            x
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::count_parameters;
    use tch::{Device, Kind};

    #[test]
    fn reference_segnet_has_the_vgg16_segnet_parameter_count() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = SegNetConfig::reference(REFERENCE_NUM_CLASSES);
        let _net = SegNet::new(&vs.root(), &cfg).unwrap();
        // VGG-16's 13 convs (14,714,688) + their BatchNorms (2 × 4,224) + the mirrored
        // decoder convs (14,725,142, ending in 64 → 22) + their BatchNorms (2 × 3,712).
        assert_eq!(
            count_parameters(&vs),
            14_714_688 + 8_448 + 14_725_142 + 7_424
        );
        let vars = vs.variables();
        assert_eq!(vars["conv11.weight"].size(), [64, 3, 3, 3]);
        assert_eq!(vars["conv53.weight"].size(), [512, 512, 3, 3]);
        assert_eq!(vars["conv41d.weight"].size(), [256, 512, 3, 3]);
        assert_eq!(vars["conv11d.weight"].size(), [22, 64, 3, 3]);
        assert!(vars.contains_key("bn53d.running_var"));
        assert!(
            !vars.contains_key("bn11d.weight"),
            "no BatchNorm on the logits"
        );
        assert!(!vars.contains_key("conv23.weight"), "stage 2 has two convs");
        // BatchNorm starts as PyTorch's: scale 1, shift 0.
        assert!(vars["bn32.weight"].equal(&Tensor::ones([256], (Kind::Float, Device::Cpu))));
        assert_eq!(cfg.preset_name(), Some("reference"));
    }

    #[test]
    fn small_segnet_is_small_and_keeps_the_input_size() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = SegNetConfig::small(4);
        let net = SegNet::new(&vs.root(), &cfg).unwrap();
        // Encoder 146,640 (convs 3→16→16, 16→32→32, 32→64→64, 64→64→64 and BatchNorms),
        // decoder 146,016 without the logits conv (16 → 4 classes: 580).
        assert_eq!(count_parameters(&vs), 146_640 + 146_016 + 580);
        // Sides that do not halve evenly: 75 / 2 = 37 → 18 → 9 → 4 → 2 at the bottom.
        for (h, w) in [(240, 320), (75, 101)] {
            let img = Tensor::randn([2, 3, h, w], (Kind::Float, Device::Cpu));
            let out = net.forward_t(&img, false).unwrap();
            assert_eq!(out.size(), [2, 4, h, w]);
            assert_eq!(net.forward_t(&img, true).unwrap().size(), [2, 4, h, w]);
        }
        // Eval mode is a function of the input; train mode normalises with batch statistics.
        let img = Tensor::randn([2, 3, 64, 64], (Kind::Float, Device::Cpu)) * 50.0;
        let a = net.forward_t(&img, false).unwrap();
        assert!(a.equal(&net.forward_t(&img, false).unwrap()));
        assert!(!a.allclose(&net.forward_t(&img, true).unwrap(), 1e-4, 1e-4, false));
        // Too small for 4 stages at half resolution (needs 2 · 2^4 = 32 pixels), or not RGB.
        let e = net
            .forward_t(
                &Tensor::zeros([1, 3, 31, 64], (Kind::Float, Device::Cpu)),
                false,
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 32"), "{e}");
        let grey = Tensor::zeros([1, 1, 64, 64], (Kind::Float, Device::Cpu));
        assert!(net.forward_t(&grey, false).is_err());
    }

    #[test]
    fn configs_are_validated_and_presets_named() {
        assert!(SegNetConfig::preset("tiny", 3).is_err());
        assert_eq!(
            SegNetConfig::preset("small", 3).unwrap(),
            SegNetConfig::small(3)
        );
        let mut c = SegNetConfig::small(3);
        assert_eq!(c.preset_name(), Some("small"));
        assert_eq!(
            (1..=4).map(|s| c.width(s)).collect::<Vec<_>>(),
            [16, 32, 64, 64]
        );
        let r = SegNetConfig::reference(22);
        assert_eq!(
            (1..=5)
                .map(|s| (r.width(s), r.convs(s)))
                .collect::<Vec<_>>(),
            [(64, 2), (128, 2), (256, 3), (512, 3), (512, 3)]
        );
        c.stages = 10;
        assert!(c.validate().unwrap_err().to_string().contains("stages"));
        let mut c = SegNetConfig::small(1);
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("num_classes")
        );
        c.num_classes = 3;
        c.input_downscale = 0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("input_downscale")
        );
        c.input_downscale = 3;
        assert_eq!(c.preset_name(), None);
    }
}
