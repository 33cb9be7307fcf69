//! The segmentation network's named presets and their schedules: `segments` (depth segments
//! named by a crop classifier, the CPU default), `unet` (a U-Net of about 490k parameters at
//! half resolution), `small` (a SegNet of about 290k
//! parameters at half resolution, trained in minutes on a CPU) and `reference` (§18's VGG-16
//! SegNet with the reference's schedule).

use std::fmt;
use std::str::FromStr;

use super::train::{
    ClassWeighting, REFERENCE_SEG_BATCH, REFERENCE_SEG_LR, SegKeep, SegTrainConfig,
};
use crate::model::SegNetConfig;
use crate::{NetError, Result};

/// Adam's lr for the `small` preset: thirty times the reference's, for a run of minutes.
pub const SMALL_SEG_LR: f64 = 3e-3;
/// Frames per batch for the `small` preset.
pub const SMALL_SEG_BATCH: usize = 8;
/// The `small` preset anneals lr to this fraction of it (so the BatchNorm running statistics
/// settle on the final weights).
pub const SMALL_SEG_ANNEAL_TO: f64 = 0.05;
/// The `unet` preset's schedule (BENCHMARKS.md, segmentation): the `small` lr and annealing,
/// batches of 4, plain cross-entropy plus 0.5 × soft Dice and no augmentation (with class
/// weights the U-Net painted objects up to 3× their size; in a budget of a few epochs flips
/// and jitter only slowed it down).
pub const UNET_SEG_BATCH: usize = 4;
/// Weight of the soft Dice term of the `unet` preset.
pub const UNET_SEG_DICE: f64 = 0.5;

/// Frames per batch of the `segments` preset (about five segment crops each).
pub const SEGMENTS_SEG_BATCH: usize = 4;

/// A named segmentation preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum SegPreset {
    /// [`SegNetConfig::segments`]: depth segments named by a crop classifier, lr 3e-3
    /// annealed to 5 %, batches of 4 frames' crops, plain cross-entropy, crop jitter, flips
    /// and colour jitter: the default.
    #[default]
    Segments,
    /// [`SegNetConfig::unet`] with lr 3e-3 annealed to 5 %, batches of 4, plain
    /// cross-entropy + 0.5 Dice, no augmentation.
    Unet,
    /// [`SegNetConfig::small`] with lr 3e-3 annealed to 5 %, batches of 8.
    Small,
    /// [`SegNetConfig::reference`] with the reference's constant lr 1e-4, batches of 3.
    Reference,
}

impl SegPreset {
    /// Every preset.
    pub const ALL: [Self; 4] = [Self::Segments, Self::Unet, Self::Small, Self::Reference];

    /// The preset's name (`unet`, `small`, `reference`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Segments => "segments",
            Self::Unet => "unet",
            Self::Small => "small",
            Self::Reference => "reference",
        }
    }

    /// The network for `num_classes` classes (background included).
    pub fn model_config(self, num_classes: i64) -> SegNetConfig {
        match self {
            Self::Segments => SegNetConfig::segments(num_classes),
            Self::Unet => SegNetConfig::unet(num_classes),
            Self::Small => SegNetConfig::small(num_classes),
            Self::Reference => SegNetConfig::reference(num_classes),
        }
    }

    /// The preset's schedule: its batch size, lr and annealing; every other field is
    /// [`SegTrainConfig::default`]'s.
    pub fn train_config(self) -> SegTrainConfig {
        match self {
            Self::Segments => SegTrainConfig {
                batch_size: SEGMENTS_SEG_BATCH,
                lr: SMALL_SEG_LR,
                anneal_lr_to: Some(SMALL_SEG_ANNEAL_TO),
                class_weighting: ClassWeighting::Plain,
                dice_weight: 0.0,
                augment: true,
                keep: SegKeep::Last,
                ..SegTrainConfig::default()
            },
            Self::Unet => SegTrainConfig {
                batch_size: UNET_SEG_BATCH,
                lr: SMALL_SEG_LR,
                anneal_lr_to: Some(SMALL_SEG_ANNEAL_TO),
                class_weighting: ClassWeighting::Plain,
                dice_weight: UNET_SEG_DICE,
                augment: false,
                ..SegTrainConfig::default()
            },
            Self::Small => SegTrainConfig {
                batch_size: SMALL_SEG_BATCH,
                lr: SMALL_SEG_LR,
                anneal_lr_to: Some(SMALL_SEG_ANNEAL_TO),
                ..SegTrainConfig::default()
            },
            Self::Reference => SegTrainConfig {
                batch_size: REFERENCE_SEG_BATCH,
                lr: REFERENCE_SEG_LR,
                anneal_lr_to: None,
                ..SegTrainConfig::default()
            },
        }
    }
}

impl fmt::Display for SegPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for SegPreset {
    type Err = NetError;

    /// The names [`SegNetConfig::preset`] accepts; its error names the choices.
    fn from_str(s: &str) -> Result<Self> {
        let config = SegNetConfig::preset(s, 0)?;
        let preset = Self::ALL.into_iter().find(|p| p.model_config(0) == config);
        // SegNetConfig::preset builds exactly the configs of `ALL`.
        debug_assert!(
            preset.is_some(),
            "segmentation preset {s:?} has no SegPreset"
        );
        Ok(preset.unwrap_or_default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_match_the_config_presets() {
        for p in SegPreset::ALL {
            assert_eq!(p.as_str().parse::<SegPreset>().unwrap(), p);
            assert_eq!(p.model_config(5).preset_name(), Some(p.as_str()));
        }
        assert_eq!("paper".parse::<SegPreset>().unwrap(), SegPreset::Reference);
        assert!("tiny".parse::<SegPreset>().is_err());
    }

    #[test]
    fn schedules_of_the_presets() {
        let u = SegPreset::Unet.train_config();
        assert_eq!(
            (u.batch_size, u.class_weighting, u.dice_weight, u.augment),
            (4, ClassWeighting::Plain, 0.5, false)
        );
        assert_eq!(SegPreset::default(), SegPreset::Segments);
        let g = SegPreset::Segments.train_config();
        assert_eq!(
            (g.class_weighting, g.dice_weight, g.augment, g.keep),
            (ClassWeighting::Plain, 0.0, true, SegKeep::Last)
        );
        let s = SegPreset::Small.train_config();
        assert_eq!((s.batch_size, s.lr, s.anneal_lr_to), (8, 3e-3, Some(0.05)));
        let r = SegPreset::Reference.train_config();
        assert_eq!((r.batch_size, r.lr, r.anneal_lr_to), (3, 1e-4, None));
        assert_eq!(r, SegTrainConfig::default());
    }
}
