//! The pose network's named presets: `small` (CPU training in minutes) and the reference
//! architectures `paper-ycbv` and `paper-lm`, each with the model config it builds and the
//! crop its training and inference use by default.

use std::fmt;
use std::str::FromStr;

use cfpose_data::sample::CropMode;

use crate::model::ModelConfig;
use crate::{NetError, Result};

/// Crop side of the `small` preset (resized square crops, so every batch stacks).
pub const SMALL_CROP_PX: u32 = 80;

/// A named model preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Preset {
    /// For CPU training in minutes (demo, tests): [`ModelConfig::small`], 80×80 crops.
    #[default]
    Small,
    /// The reference architecture on YCB-Video: [`ModelConfig::paper_ycbv`], reference crops.
    PaperYcbv,
    /// The reference architecture on LineMOD: [`ModelConfig::paper_lm`], reference crops.
    PaperLm,
}

impl Preset {
    /// Every preset, in the order the CLI lists them.
    pub const ALL: [Self; 3] = [Self::Small, Self::PaperYcbv, Self::PaperLm];

    /// The preset's name (`small`, `paper-ycbv`, `paper-lm`), as a run's `config.toml` and
    /// the command line spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Small => "small",
            Self::PaperYcbv => "paper-ycbv",
            Self::PaperLm => "paper-lm",
        }
    }

    /// The network the preset builds.
    pub fn model_config(self) -> ModelConfig {
        match self {
            Self::Small => ModelConfig::small(),
            Self::PaperYcbv => ModelConfig::paper_ycbv(),
            Self::PaperLm => ModelConfig::paper_lm(),
        }
    }

    /// The crop training and inference use unless told otherwise: `resize:80` for `small`,
    /// the reference's border-list crops for the paper presets.
    pub fn default_crop(self) -> CropMode {
        match self {
            Self::Small => CropMode::Resize {
                size: SMALL_CROP_PX,
            },
            Self::PaperYcbv | Self::PaperLm => CropMode::Reference,
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Preset {
    type Err = NetError;

    /// The names [`ModelConfig::preset`] accepts (`small`, `paper-ycbv`, `paper-lm` and their
    /// aliases); its error names the choices.
    fn from_str(s: &str) -> Result<Self> {
        let config = ModelConfig::preset(s)?;
        let preset = Self::ALL.into_iter().find(|p| p.model_config() == config);
        // ModelConfig::preset builds exactly the configs of `ALL`.
        debug_assert!(preset.is_some(), "preset {s:?} has no Preset");
        Ok(preset.unwrap_or_default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_aliases_parse() {
        for p in Preset::ALL {
            assert_eq!(p.as_str().parse::<Preset>().unwrap(), p);
            assert_eq!(p.to_string(), p.as_str());
            assert_eq!(ModelConfig::preset(p.as_str()).unwrap(), p.model_config());
        }
        assert_eq!("ycbv".parse::<Preset>().unwrap(), Preset::PaperYcbv);
        assert_eq!("paper_lm".parse::<Preset>().unwrap(), Preset::PaperLm);
        assert_eq!("linemod".parse::<Preset>().unwrap(), Preset::PaperLm);
        let e = "tiny".parse::<Preset>().unwrap_err().to_string();
        assert!(e.contains("tiny") && e.contains("small"), "{e}");
    }

    #[test]
    fn small_crops_resize_to_80_and_paper_presets_crop_as_the_reference() {
        assert_eq!(Preset::Small.default_crop(), CropMode::Resize { size: 80 });
        assert_eq!(Preset::PaperYcbv.default_crop(), CropMode::Reference);
        assert_eq!(Preset::PaperLm.default_crop(), CropMode::Reference);
    }
}
