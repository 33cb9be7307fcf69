//! The colour branch: PSPNet on DenseFusion's modified ResNet-18 (`reference_spec.md` §2).
//!
//! Crop [B, 3, H, W] (normalised, §12.4) → per-pixel E-way log-probabilities [B, E, H, W].
//! Deviations from torchvision kept on purpose (§15.2–3): no BatchNorm and no conv biases in the
//! backbone, output stride 8 where the first block of each dilated stage is undilated, and a
//! LogSoftmax on the embedding. H and W must be multiples of 8 (the crops are multiples of 40).
//!
//! Shapes: B batch, H×W crop, N chosen pixels, [W1, W2, W3, W4] = `cfg.widths.backbone`,
//! Q = `cfg.widths.psp_bottleneck`, [D1, D2, D3] = `cfg.widths.decoder`, E = `cfg.widths.emb`
//! (paper widths: 64–512, 1024, 256/64/64 and 32).
//!
//! Run it as the estimator's colour branch ([`super::PoseNet::colour_map`]);
//! `cargo test -p cfpose-net --lib model::pspnet` checks it.
//!
//! Variables sit under `cnn.model.module.` (the reference wraps PSPNet in DataParallel, §17.1).

use tch::{Tensor, nn};

use super::config::{ModelConfig, Widths};
use super::layers::torch_default_init;

/// Pyramid pooling bins (`sizes=(1, 2, 3, 6)`).
pub const PSP_BINS: [i64; 4] = [1, 2, 3, 6];
/// Channel-wise dropout after the pyramid pooling bottleneck.
pub const DROP_1_P: f64 = 0.3;
/// Channel-wise dropout after up_1 and up_2 (one module used twice).
pub const DROP_2_P: f64 = 0.15;
/// PyTorch's PReLU initial slope.
pub const PRELU_INIT: f64 = 0.25;
/// Dilations of the second block of layer3 and layer4 (the first block is undilated).
pub const LAYER3_DILATION: i64 = 2;
pub const LAYER4_DILATION: i64 = 4;
/// Width of the unused auxiliary classifier's hidden layer (`deep_features_size`).
pub const AUX_FEATURES: i64 = 256;
/// Output classes of the unused auxiliary classifier (PSPNet's `n_classes` default).
pub const AUX_CLASSES: i64 = 21;

/// A bias-free backbone conv with the reference's init: N(0, sqrt(2 / (k·k·out))).
fn backbone_conv(
    vs: &nn::Path,
    in_dim: i64,
    out_dim: i64,
    k: i64,
    stride: i64,
    dilation: i64,
) -> nn::Conv2D {
    let stdev = (2.0 / (k * k * out_dim) as f64).sqrt();
    let cfg = nn::ConvConfig {
        stride,
        padding: dilation * (k / 2),
        dilation,
        bias: false,
        ws_init: nn::Init::Randn { mean: 0.0, stdev },
        ..Default::default()
    };
    nn::conv2d(vs, in_dim, out_dim, k, cfg)
}

/// A conv outside the backbone with PyTorch's default init.
fn head_conv(vs: &nn::Path, in_dim: i64, out_dim: i64, k: i64, bias: bool) -> nn::Conv2D {
    let init = torch_default_init(in_dim * k * k);
    let cfg = nn::ConvConfig {
        padding: k / 2,
        bias,
        ws_init: init,
        bs_init: init,
        ..Default::default()
    };
    nn::conv2d(vs, in_dim, out_dim, k, cfg)
}

/// ResNet BasicBlock without BatchNorm: ReLU(conv2(ReLU(conv1(x))) + shortcut(x)).
#[derive(Debug)]
pub struct BasicBlock {
    conv1: nn::Conv2D,
    conv2: nn::Conv2D,
    downsample: Option<nn::Conv2D>,
}

impl BasicBlock {
    /// `stride` sits on conv1; both convs use `dilation` (padding = dilation). A 1×1 projection
    /// shortcut (`downsample.0`) is built when the stride or the width changes.
    pub fn new(vs: &nn::Path, in_dim: i64, out_dim: i64, stride: i64, dilation: i64) -> Self {
        let downsample = (stride != 1 || in_dim != out_dim)
            .then(|| backbone_conv(&(vs / "downsample" / 0), in_dim, out_dim, 1, stride, 1));
        Self {
            conv1: backbone_conv(&(vs / "conv1"), in_dim, out_dim, 3, stride, dilation),
            conv2: backbone_conv(&(vs / "conv2"), out_dim, out_dim, 3, 1, dilation),
            downsample,
        }
    }

    /// [B, in, H, W] → [B, out, H/stride, W/stride].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let out = x.apply(&self.conv1).relu().apply(&self.conv2);
        let skip = match &self.downsample {
            Some(d) => x.apply(d),
            None => x.shallow_clone(),
        };
        (out + skip).relu()
    }
}

/// The modified ResNet-18 (`feats`), output stride 8.
#[derive(Debug)]
pub struct ResNetFeats {
    conv1: nn::Conv2D,
    layers: Vec<Vec<BasicBlock>>,
}

impl ResNetFeats {
    pub fn new(vs: &nn::Path, widths: &Widths) -> Self {
        let [w1, w2, w3, w4] = widths.backbone;
        // (width, stride, dilation of the second block) per layer, spec §2.1.
        let plan = [
            (w1, 1, 1),
            (w2, 2, 1),
            (w3, 1, LAYER3_DILATION),
            (w4, 1, LAYER4_DILATION),
        ];
        let mut in_dim = w1;
        let mut layers = Vec::with_capacity(plan.len());
        for (i, (width, stride, dilation)) in plan.into_iter().enumerate() {
            let p = vs / format!("layer{}", i + 1);
            layers.push(vec![
                BasicBlock::new(&(&p / 0), in_dim, width, stride, 1),
                BasicBlock::new(&(&p / 1), width, width, 1, dilation),
            ]);
            in_dim = width;
        }
        Self {
            conv1: backbone_conv(&(vs / "conv1"), 3, w1, 7, 2, 1),
            layers,
        }
    }

    /// [B, 3, H, W] → layer4 output [B, W4, H/8, W/8] (layer3's output is unused).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut x = x
            .apply(&self.conv1)
            .relu()
            .max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false); // [B, W1, H/4, W/4]
        for block in self.layers.iter().flatten() {
            x = block.forward(&x);
        }
        x // [B, W4, H/8, W/8]
    }
}

/// Pyramid pooling: four pooled branches plus the input, concatenated, 1×1 bottleneck, ReLU.
#[derive(Debug)]
pub struct PspModule {
    stages: Vec<(i64, nn::Conv2D)>,
    bottleneck: nn::Conv2D,
}

impl PspModule {
    pub fn new(vs: &nn::Path, features: i64, out_features: i64) -> Self {
        let stages = PSP_BINS
            .iter()
            .enumerate()
            .map(|(i, &bins)| {
                // Index 0 of each stage is the parameter-free adaptive pool.
                (
                    bins,
                    head_conv(&(vs / "stages" / i / 1), features, features, 1, false),
                )
            })
            .collect();
        let in_dim = features * (PSP_BINS.len() as i64 + 1);
        Self {
            stages,
            bottleneck: head_conv(&(vs / "bottleneck"), in_dim, out_features, 1, true),
        }
    }

    /// [B, C, h, w] → [B, out_features, h, w].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let (h, w) = (x.size()[2], x.size()[3]);
        let mut priors: Vec<Tensor> = self
            .stages
            .iter()
            .map(|(bins, conv)| {
                // align_corners unset in the reference's F.upsample call, i.e. False.
                x.adaptive_avg_pool2d([*bins, *bins])
                    .apply(conv)
                    .upsample_bilinear2d([h, w], false, None, None) // [B, C, h, w]
            })
            .collect();
        priors.push(x.shallow_clone());
        Tensor::cat(&priors, 1).apply(&self.bottleneck).relu() // [B, 5C → out, h, w]
    }
}

/// ×2 bilinear upsampling (align_corners = True), 3×3 conv with bias, PReLU.
#[derive(Debug)]
pub struct PspUpsample {
    conv: nn::Conv2D,
    prelu: Tensor,
}

impl PspUpsample {
    /// Variables `conv.1.{weight,bias}` (the conv) and `conv.2.weight` (the PReLU slope).
    pub fn new(vs: &nn::Path, in_dim: i64, out_dim: i64) -> Self {
        let seq = vs / "conv";
        Self {
            conv: head_conv(&(&seq / 1), in_dim, out_dim, 3, true),
            prelu: (&seq / 2).var("weight", &[1], nn::Init::Const(PRELU_INIT)),
        }
    }

    /// [B, in, h, w] → [B, out, 2h, 2w].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let (h, w) = (x.size()[2], x.size()[3]);
        x.upsample_bilinear2d([2 * h, 2 * w], true, None, None)
            .apply(&self.conv)
            .prelu(&self.prelu)
    }

    /// The same map at the chosen output pixels only: x [B, in, h, w], `choose` [B, 1, N]
    /// (row-major indices into the 2h×2w output) → [B, out, N].
    ///
    /// The 3×3 conv runs on the gathered neighbourhoods of the N pixels instead of all 4hw
    /// (the last stage of the decoder is full crop resolution, and the estimator only ever
    /// reads N of its pixels). Same values as [`Self::forward`] followed by a gather, up to
    /// float summation order.
    pub fn forward_at(&self, x: &Tensor, choose: &Tensor) -> Tensor {
        let s = x.size();
        let (b, c, hh, ww) = (s[0], s[1], 2 * s[2], 2 * s[3]);
        let n = choose.size()[2];
        let k = self.conv.ws.size()[2];
        let pad = k / 2;
        let stride = ww + 2 * pad;
        let up = x
            .upsample_bilinear2d([hh, ww], true, None, None)
            .constant_pad_nd([pad, pad, pad, pad]) // [B, C, 2h+2, 2w+2], the conv's zero padding
            .view([b, c, (hh + 2 * pad) * stride]); // [B, C, (2h+2)·(2w+2)]
        // Padded index of pixel (r, c) shifted by (dy, dx) ∈ [0, k)²: (r + dy)·stride + c + dx.
        let base = choose.divide_scalar_mode(ww, "floor") * stride + choose.remainder(ww); // [B, 1, N]
        let offsets: Vec<i64> = (0..k)
            .flat_map(|dy| (0..k).map(move |dx| dy * stride + dx))
            .collect();
        let offsets = Tensor::from_slice(&offsets)
            .to_device(x.device())
            .view([1, k * k, 1]); // [1, k·k, 1]
        let index = (base + offsets)
            .view([b, 1, k * k * n]) // [B, 1, k·k·N]
            .expand([b, c, k * k * n], false); // [B, C, k·k·N]
        let patches = up.gather(2, &index, false).view([b, c * k * k, n]); // [B, C·k·k, N], (c, dy, dx)
        let out = self.conv.ws.size()[0];
        let mut y = self.conv.ws.view([out, c * k * k]).matmul(&patches); // [B, out, N]
        if let Some(bias) = &self.conv.bs {
            y += bias.view([1, out, 1]); // [1, out, 1]
        }
        y.prelu(&self.prelu) // [B, out, N]
    }
}

/// PSPNet(sizes=(1,2,3,6), psp_size=512, deep_features_size=256, backend='resnet18').
#[derive(Debug)]
pub struct PspNet {
    feats: ResNetFeats,
    psp: PspModule,
    up_1: PspUpsample,
    up_2: PspUpsample,
    up_3: PspUpsample,
    final_conv: nn::Conv2D,
}

impl PspNet {
    /// Builds under `vs` (the estimator passes `cnn / model / module`). The auxiliary
    /// classifier's variables are registered when `cfg.aux_classifier`, for checkpoint
    /// compatibility only: the forward pass never uses them.
    pub fn new(vs: &nn::Path, cfg: &ModelConfig) -> Self {
        let w = &cfg.widths;
        let [d1, d2, d3] = w.decoder;
        if cfg.aux_classifier {
            let c = vs / "classifier";
            let _hidden = super::layers::linear(&(&c / 0), AUX_FEATURES, AUX_FEATURES);
            let _logits = super::layers::linear(&(&c / 2), AUX_FEATURES, AUX_CLASSES);
        }
        Self {
            feats: ResNetFeats::new(&(vs / "feats"), w),
            psp: PspModule::new(&(vs / "psp"), w.backbone[3], w.psp_bottleneck),
            up_1: PspUpsample::new(&(vs / "up_1"), w.psp_bottleneck, d1),
            up_2: PspUpsample::new(&(vs / "up_2"), d1, d2),
            up_3: PspUpsample::new(&(vs / "up_3"), d2, d3),
            final_conv: head_conv(&(vs / "final" / 0), d3, w.emb, 1, true),
        }
    }

    /// Crop [B, 3, H, W] → log-probabilities [B, E, H, W] (H, W multiples of 8).
    /// `train` enables the two Dropout2d layers.
    pub fn forward(&self, img: &Tensor, train: bool) -> Tensor {
        let f = self.feats.forward(img); // [B, W4, H/8, W/8]
        let p = self.psp.forward(&f).feature_dropout(DROP_1_P, train); // [B, Q, H/8, W/8]
        let p = self.up_1.forward(&p).feature_dropout(DROP_2_P, train); // [B, D1, H/4, W/4]
        let p = self.up_2.forward(&p).feature_dropout(DROP_2_P, train); // [B, D2, H/2, W/2]
        let p = self.up_3.forward(&p); // [B, D3, H, W]
        p.apply(&self.final_conv).log_softmax(1, None) // [B, E, H, W]
    }

    /// The colour embedding at the chosen pixels: crop [B, 3, H, W], `choose` [B, 1, N]
    /// (row-major indices into H×W) → [B, E, N], equal to [`Self::forward`] gathered at
    /// `choose`. The full-resolution stage (up_3, the final 1×1 conv and the log-softmax, all
    /// per pixel) is computed at the N chosen pixels only, which skips about 8% of the
    /// colour branch's work at a 160×160 crop with N = 1000, in training as in inference.
    pub fn forward_chosen(&self, img: &Tensor, choose: &Tensor, train: bool) -> Tensor {
        let f = self.feats.forward(img); // [B, W4, H/8, W/8]
        let p = self.psp.forward(&f).feature_dropout(DROP_1_P, train); // [B, Q, H/8, W/8]
        let p = self.up_1.forward(&p).feature_dropout(DROP_2_P, train); // [B, D1, H/4, W/4]
        let p = self.up_2.forward(&p).feature_dropout(DROP_2_P, train); // [B, D2, H/2, W/2]
        let p = self.up_3.forward_at(&p, choose); // [B, D3, N]
        let emb = self.final_conv.ws.size()[0];
        let mut y = self.final_conv.ws.view([emb, -1]).matmul(&p); // [B, E, N]
        if let Some(bias) = &self.final_conv.bs {
            y += bias.view([1, emb, 1]); // [1, E, 1]
        }
        y.log_softmax(1, None) // [B, E, N]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::count_parameters;
    use tch::{Device, Kind};

    #[test]
    fn paper_pspnet_has_the_spec_parameter_count() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PspNet::new(&vs.root(), &ModelConfig::paper_ycbv());
        // Backbone + pyramid pooling + decoder + final + unused classifier, spec §17.2.
        let expected = 11_166_912 + 3_671_040 + 2_544_003 + 2_080 + 71_189;
        assert_eq!(count_parameters(&vs), expected);
        let names = vs.variables();
        for key in [
            "feats.conv1.weight",
            "feats.layer3.0.downsample.0.weight",
            "feats.layer4.1.conv2.weight",
            "psp.stages.3.1.weight",
            "psp.bottleneck.bias",
            "up_1.conv.1.weight",
            "up_3.conv.2.weight",
            "final.0.bias",
            "classifier.2.weight",
        ] {
            assert!(names.contains_key(key), "missing {key}");
        }
        assert!(!names.contains_key("feats.layer1.0.downsample.0.weight"));
        assert!(!names.contains_key("feats.conv1.bias"));
        assert_eq!(
            names["feats.layer4.1.conv1.weight"].size(),
            [512, 512, 3, 3]
        );
    }

    #[test]
    fn small_pspnet_maps_a_crop_to_log_probabilities() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = ModelConfig::small();
        let net = PspNet::new(&vs.root(), &cfg);
        // 40×40 gives a 5×5 map pooled to 6×6 with overlapping bins (spec §2.2).
        let img = Tensor::randn([2, 3, 40, 80], (Kind::Float, Device::Cpu));
        let out = net.forward(&img, false);
        assert_eq!(out.size(), [2, 32, 40, 80]);
        let sum = out
            .exp()
            .sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
        assert!(sum.allclose(&Tensor::ones_like(&sum), 1e-5, 1e-5, false));
        assert!(out.max().double_value(&[]) <= 0.0);
        // Eval mode is deterministic; train mode applies dropout.
        assert!(out.equal(&net.forward(&img, false)));
        assert!(!out.equal(&net.forward(&img, true)));
    }

    #[test]
    fn chosen_pixels_equal_the_gathered_full_map() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PspNet::new(&vs.root(), &ModelConfig::small());
        let img = Tensor::randn([2, 3, 40, 80], (Kind::Float, Device::Cpu));
        // Every border and corner pixel, where the zero padding matters, plus interior ones.
        let (h, w) = (40i64, 80i64);
        let mut idx: Vec<i64> = vec![0, w - 1, (h - 1) * w, h * w - 1, w, 2 * w - 1, 5 * w + 7];
        idx.extend((0..w).map(|c| (h - 1) * w + c));
        idx.extend((0..h).map(|r| r * w));
        let n = idx.len() as i64;
        let choose = Tensor::from_slice(&idx)
            .view([1, 1, n])
            .repeat([2, 1, 1])
            .flip([2]);
        let full = net.forward(&img, false).view([2, 32, h * w]);
        let want = full.gather(2, &choose.expand([2, 32, n], false), false);
        let got = net.forward_chosen(&img, &choose, false);
        assert_eq!(got.size(), [2, 32, n]);
        let err = (&got - &want).abs().max().double_value(&[]);
        assert!(err < 1e-5, "max |Δ| {err}");
        // Not trivially equal: a shifted choice gives other values.
        let other = net.forward_chosen(&img, &(&choose + 1).clamp(0, h * w - 1), false);
        assert!((&other - &want).abs().max().double_value(&[]) > 1e-3);
    }
}
