//! A small U-Net for the semantic segmentation of frames: an encoder–decoder whose decoder
//! upsamples bilinearly and concatenates the encoder's feature map of the same resolution
//! (Ronneberger et al. 2015), so object boundaries come from full-resolution features instead
//! of the vanilla SegNet's unpooled ones (paper III-A uses SegNet; this is the CPU-sized
//! alternative, measured in BENCHMARKS.md). Selected by [`SegArch::UNet`] in a
//! [`SegNetConfig`]; [`super::SegNet`] wraps it, so weights folders, training and inference
//! are shared with the SegNet.
//!
//! With `stages` = L pooling steps the network has L + 1 levels; level s (1-based) works at
//! 1/2^(s−1) of the (downscaled) input and width `width(s)`. Encoder level s: `convs(s)`
//! 3×3 conv + BatchNorm + ReLU units, then (for s ≤ L) a 2×2 max-pool. Decoder level s
//! (s = L … 1): bilinear upsampling of the level below to level s's exact size (odd sides
//! work), concatenation with encoder level s, then `convs(s)` units to `width(s)`. A 1×1 conv
//! maps level 1 to the class logits.
//!
//! Variables: `enc{s}.conv{k}`/`enc{s}.bn{k}`, `dec{s}.conv{k}`/`dec{s}.bn{k}`, `logits`.
//!
//! ```no_run
//! use cfpose_net::model::{SegNet, SegNetConfig};
//! let cfg = SegNetConfig::unet(9);
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let net = SegNet::new(&vs.root(), &cfg).unwrap();
//! let img = tch::Tensor::zeros([1, 3, 240, 320], (tch::Kind::Float, tch::Device::Cpu));
//! let logits = net.forward_t(&img, false).unwrap(); // [1, 9, 240, 320]
//! # let _ = logits;
//! ```
//!
//! [`SegArch::UNet`]: super::segnet::SegArch::UNet
//! [`SegNetConfig`]: super::SegNetConfig

use tch::{Tensor, nn};

use super::layers::torch_default_init;
use super::segnet::{ConvBnRelu, POOL, SegNetConfig};

/// Side of the logits conv.
pub const LOGITS_KERNEL: i64 = 1;

/// `convs` conv + BatchNorm + ReLU units (`{prefix}.conv{k}`, `{prefix}.bn{k}`).
#[derive(Debug)]
pub struct ConvBlock {
    units: Vec<ConvBnRelu>,
}

impl ConvBlock {
    pub fn new(vs: &nn::Path, convs: usize, in_dim: i64, width: i64) -> Self {
        let units = (1..=convs)
            .map(|k| {
                let i = if k == 1 { in_dim } else { width };
                ConvBnRelu::new(vs, &format!("conv{k}"), &format!("bn{k}"), i, width)
            })
            .collect();
        Self { units }
    }

    /// [B, in, h, w] → [B, width, h, w].
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut y = x.shallow_clone();
        for u in &self.units {
            y = u.forward_t(&y, train);
        }
        y
    }
}

/// The U-Net body (the resolution change around it is [`super::SegNet`]'s).
#[derive(Debug)]
pub struct UNet {
    /// Encoder levels 1 … L + 1 (the last is the bottom, not pooled).
    encoder: Vec<ConvBlock>,
    /// Decoder levels L … 1.
    decoder: Vec<ConvBlock>,
    logits: nn::Conv2D,
}

impl UNet {
    /// Builds under `vs` for `in_channels` input channels (the config is validated by the
    /// caller).
    pub fn new(vs: &nn::Path, cfg: &SegNetConfig, in_channels: i64) -> Self {
        let levels = cfg.stages + 1;
        let mut encoder = Vec::with_capacity(levels);
        let mut in_dim = in_channels;
        for s in 1..=levels {
            encoder.push(ConvBlock::new(
                &(vs / format!("enc{s}")),
                cfg.convs(s),
                in_dim,
                cfg.width(s),
            ));
            in_dim = cfg.width(s);
        }
        let decoder = (1..levels)
            .rev()
            .map(|s| {
                ConvBlock::new(
                    &(vs / format!("dec{s}")),
                    cfg.convs(s),
                    cfg.width(s + 1) + cfg.width(s),
                    cfg.width(s),
                )
            })
            .collect();
        let init = torch_default_init(cfg.width(1) * LOGITS_KERNEL * LOGITS_KERNEL);
        let logits = nn::conv2d(
            vs / "logits",
            cfg.width(1),
            cfg.num_classes,
            LOGITS_KERNEL,
            nn::ConvConfig {
                ws_init: init,
                bs_init: init,
                ..Default::default()
            },
        );
        Self {
            encoder,
            decoder,
            logits,
        }
    }

    /// [B, in, h, w] → logits [B, C, h, w]; any side of at least 2^L works (the decoder
    /// upsamples to each skip's exact size).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut skips = Vec::with_capacity(self.encoder.len());
        let mut y = x.shallow_clone();
        for (s, block) in self.encoder.iter().enumerate() {
            if s > 0 {
                y = y.max_pool2d([POOL, POOL], [POOL, POOL], [0, 0], [1, 1], false); // [B, w, h/2^s, w/2^s]
            }
            y = block.forward_t(&y, train);
            skips.push(y.shallow_clone());
        }
        skips.pop(); // the bottom is `y` itself
        for block in &self.decoder {
            let Some(skip) = skips.pop() else { break };
            let size = skip.size();
            let up = y.upsample_bilinear2d([size[2], size[3]], false, None, None); // [B, w(s+1), h_s, w_s]
            y = block.forward_t(&Tensor::cat(&[up, skip], 1), train); // [B, w(s), h_s, w_s]
        }
        y.apply(&self.logits) // [B, C, h, w]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::count_parameters;
    use crate::model::segnet::{SegArch, SegNet};
    use tch::{Device, Kind};

    #[test]
    fn the_unet_preset_has_its_hand_counted_parameters_and_keeps_any_input_size() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = SegNetConfig::unet(4);
        assert_eq!(cfg.arch, SegArch::UNet);
        assert_eq!(cfg.preset_name(), Some("unet"));
        let net = SegNet::new(&vs.root(), &cfg).unwrap();
        // Encoder levels 3→16→16, 16→32→32, 32→64→64, 64→128→128 (convs + BatchNorms):
        // 2,832 + 14,016 + 55,680 + 221,952; decoder (128+64)→64→64, (64+32)→32→32,
        // (32+16)→16→16: 147,840 + 37,056 + 9,312; logits 16 → 4 (1×1): 68.
        assert_eq!(
            count_parameters(&vs),
            2_832 + 14_016 + 55_680 + 221_952 + 147_840 + 37_056 + 9_312 + 68
        );
        let vars = vs.variables();
        assert_eq!(vars["enc1.conv1.weight"].size(), [16, 3, 3, 3]);
        assert_eq!(vars["enc4.conv2.weight"].size(), [128, 128, 3, 3]);
        assert_eq!(vars["dec3.conv1.weight"].size(), [64, 192, 3, 3]);
        assert_eq!(vars["logits.weight"].size(), [4, 16, 1, 1]);
        assert!(vars.contains_key("dec1.bn2.running_var"));
        // Sides that do not halve evenly (at half resolution 75 → 37 → 18 → 9 → 4).
        for (h, w) in [(240, 320), (75, 101), (16, 16)] {
            let img = Tensor::randn([2, 3, h, w], (Kind::Float, Device::Cpu));
            assert_eq!(net.forward_t(&img, false).unwrap().size(), [2, 4, h, w]);
            assert_eq!(net.forward_t(&img, true).unwrap().size(), [2, 4, h, w]);
        }
        // At full resolution too, and the smallest side is 2^stages · downscale.
        let mut full = SegNetConfig::unet(3);
        full.input_downscale = 1;
        let vs = nn::VarStore::new(Device::Cpu);
        let net = SegNet::new(&vs.root(), &full).unwrap();
        let img = Tensor::randn([1, 3, 9, 13], (Kind::Float, Device::Cpu));
        assert_eq!(net.forward_t(&img, false).unwrap().size(), [1, 3, 9, 13]);
        let e = net
            .forward_t(
                &Tensor::zeros([1, 3, 7, 64], (Kind::Float, Device::Cpu)),
                false,
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 8"), "{e}");
        assert!(
            net.forward_t(
                &Tensor::zeros([1, 1, 64, 64], (Kind::Float, Device::Cpu)),
                false
            )
            .is_err()
        );
    }

    #[test]
    fn configs_name_their_arch_and_old_cards_read_as_segnets() {
        let text = toml::to_string(&SegNetConfig::unet(5)).unwrap();
        assert!(text.contains("arch = \"unet\""), "{text}");
        let back: SegNetConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, SegNetConfig::unet(5));
        let seg = toml::to_string(&SegNetConfig::small(5)).unwrap();
        assert!(seg.contains("arch = \"segnet\""), "{seg}");
        // A config written before `arch` existed is the SegNet it described.
        let old = "num_classes = 5\nbase_channels = 16\nmax_channels = 64\nstages = 4\n\
                   deep_stage_convs = 2\ninput_downscale = 2\n";
        let old: SegNetConfig = toml::from_str(old).unwrap();
        assert_eq!(old, SegNetConfig::small(5));
        assert!(toml::from_str::<SegNetConfig>(&text.replace("\"unet\"", "\"vit\"")).is_err());
        assert_eq!(
            SegNetConfig::preset("UNet", 5).unwrap(),
            SegNetConfig::unet(5)
        );
    }

    #[test]
    fn a_unet_weights_folder_round_trips_and_an_old_card_loads_as_a_segnet() {
        use crate::seg::{SEG_CARD_FILE, SegCard, Segmenter};
        let dir = tempfile::tempdir().unwrap();
        let objects = [(4, "mug".to_string()), (9, "can".to_string())];
        let card = SegCard::new(SegNetConfig::unet(0), &objects, "test".into()).unwrap();
        assert_eq!(card.preset, "unet");
        let seg = Segmenter::new(card, Device::Cpu).unwrap();
        seg.save(dir.path()).unwrap();
        let back = Segmenter::load(dir.path(), Device::Cpu).unwrap();
        assert_eq!(back.card, seg.card);
        let rgb =
            image::RgbImage::from_fn(50, 38, |x, y| image::Rgb([x as u8 * 5, y as u8 * 6, 9]));
        assert_eq!(
            seg.segment_rgb(&rgb).unwrap(),
            back.segment_rgb(&rgb).unwrap()
        );

        // A SegNet card written before `arch` existed (no such line) loads as a SegNet.
        let old = tempfile::tempdir().unwrap();
        let small = SegCard::new(SegNetConfig::small(0), &objects, "old".into()).unwrap();
        Segmenter::new(small.clone(), Device::Cpu)
            .unwrap()
            .save(old.path())
            .unwrap();
        let path = old.path().join(SEG_CARD_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("arch = \"segnet\"\n"), "{text}");
        std::fs::write(&path, text.replace("arch = \"segnet\"\n", "")).unwrap();
        let loaded = Segmenter::load(old.path(), Device::Cpu).unwrap();
        assert_eq!(loaded.card, small);
        // UNet weights under a card that says SegNet do not load.
        std::fs::copy(
            dir.path().join(crate::seg::SEG_WEIGHTS_FILE),
            old.path().join(crate::seg::SEG_WEIGHTS_FILE),
        )
        .unwrap();
        let e = Segmenter::load(old.path(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bn11.bias") && e.contains("dec1.bn1.bias"),
            "{e}"
        );
    }
}
