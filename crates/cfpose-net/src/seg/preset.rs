//! The segmentation network's named presets and their schedules: `small` (about 290k
//! parameters at half resolution, trained in minutes on a CPU) and `reference` (§18's VGG-16
//! SegNet with the reference's schedule).

use std::fmt;
use std::str::FromStr;

use super::train::{REFERENCE_SEG_BATCH, REFERENCE_SEG_LR, SegTrainConfig};
use crate::model::SegNetConfig;
use crate::{NetError, Result};

/// Adam's lr for the `small` preset: thirty times the reference's, for a run of minutes.
pub const SMALL_SEG_LR: f64 = 3e-3;
/// Frames per batch for the `small` preset.
pub const SMALL_SEG_BATCH: usize = 8;
/// The `small` preset anneals lr to this fraction of it (so the BatchNorm running statistics
/// settle on the final weights).
pub const SMALL_SEG_ANNEAL_TO: f64 = 0.05;

/// A named segmentation preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum SegPreset {
    /// [`SegNetConfig::small`] with lr 3e-3 annealed to 5 %, batches of 8.
    #[default]
    Small,
    /// [`SegNetConfig::reference`] with the reference's constant lr 1e-4, batches of 3.
    Reference,
}

impl SegPreset {
    /// Every preset.
    pub const ALL: [Self; 2] = [Self::Small, Self::Reference];

    /// The preset's name (`small`, `reference`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Small => "small",
            Self::Reference => "reference",
        }
    }

    /// The network for `num_classes` classes (background included).
    pub fn model_config(self, num_classes: i64) -> SegNetConfig {
        match self {
            Self::Small => SegNetConfig::small(num_classes),
            Self::Reference => SegNetConfig::reference(num_classes),
        }
    }

    /// The preset's schedule: its batch size, lr and annealing; every other field is
    /// [`SegTrainConfig::default`]'s.
    pub fn train_config(self) -> SegTrainConfig {
        match self {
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
        let s = SegPreset::Small.train_config();
        assert_eq!((s.batch_size, s.lr, s.anneal_lr_to), (8, 3e-3, Some(0.05)));
        let r = SegPreset::Reference.train_config();
        assert_eq!((r.batch_size, r.lr, r.anneal_lr_to), (3, 1e-4, None));
        assert_eq!(r, SegTrainConfig::default());
    }
}
