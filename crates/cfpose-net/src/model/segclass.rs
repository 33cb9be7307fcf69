//! The segment classifier a [`SegNetConfig`] selects with [`SegArch::Segments`]: the frame is
//! cut into depth segments ([`cfpose_data::depth_seg`]) and this network names each one.
//!
//! Input: crops [N, 5, S, S] (S = `crop_px`), the segment's square box with a margin resized
//! to S×S: three normalised RGB channels, a fourth that is 1 on the segment's own pixels
//! and 0 elsewhere, and the depth relative to the segment's ([`crate::seg::segments`]). Stage s (1-based) is `convs(s)` 3×3 conv + BatchNorm + ReLU units at
//! `width(s)` channels (`conv{s}{k}`, `bn{s}{k}`, as the SegNet's encoder), then a 2×2
//! max-pool; after the last stage a global average pool and a linear layer `fc` give the
//! class logits [N, C], class 0 = background (not one of the objects: a distractor, a piece
//! of the table).
//!
//! Naming a whole segment is a much easier problem than labelling every pixel: the object is
//! centred and scaled to the crop, and the depth camera has already drawn its outline.

use tch::{Tensor, nn};

use super::layers::torch_default_init;
use super::segnet::{ConvBnRelu, POOL, SegNetConfig};

/// Channels of a crop: RGB, the segment mask and the relative depth.
pub const SEGMENT_CHANNELS: i64 = 5;

/// The classifier body.
#[derive(Debug)]
pub struct SegmentNet {
    stages: Vec<Vec<ConvBnRelu>>,
    fc: nn::Linear,
}

impl SegmentNet {
    pub fn new(vs: &nn::Path, cfg: &SegNetConfig) -> Self {
        let mut in_dim = SEGMENT_CHANNELS;
        let mut stages = Vec::with_capacity(cfg.stages);
        for s in 1..=cfg.stages {
            let width = cfg.width(s);
            let units = (1..=cfg.convs(s))
                .map(|k| {
                    let i = if k == 1 { in_dim } else { width };
                    ConvBnRelu::new(vs, &format!("conv{s}{k}"), &format!("bn{s}{k}"), i, width)
                })
                .collect();
            stages.push(units);
            in_dim = width;
        }
        let init = torch_default_init(in_dim);
        let fc = nn::linear(
            vs / "fc",
            in_dim,
            cfg.num_classes,
            nn::LinearConfig {
                ws_init: init,
                bs_init: Some(init),
                bias: true,
            },
        );
        Self { stages, fc }
    }

    /// Crops [N, 5, S, S] → class logits [N, C].
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut y = x.shallow_clone();
        for units in &self.stages {
            for u in units {
                y = u.forward_t(&y, train);
            }
            y = y.max_pool2d([POOL, POOL], [POOL, POOL], [0, 0], [1, 1], false);
        }
        y.mean_dim(&[2i64, 3][..], false, None).apply(&self.fc) // [N, width] → [N, C]
    }
}
