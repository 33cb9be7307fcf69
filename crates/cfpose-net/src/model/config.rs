//! `ModelConfig`: every shape-determining choice of the Correlation Fusion network, with the
//! named presets of DESIGN.md (`paper-ycbv`, `paper-lm`, `small`).
//!
//! The paper presets use the reference widths of `reference_spec.md` §2–§8 exactly, so the
//! released DenseFusion checkpoints load into them. The MMCL choices the paper leaves open
//! (§16.2: where the modules sit, the attention width, the refiner's use of them) are fields.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{NetError, Result};

/// Points per sample on YCB-Video (`reference_spec.md` §1, [TRAIN]).
pub const YCBV_NUM_POINTS: i64 = 1000;
/// Object classes of YCB-Video.
pub const YCBV_NUM_OBJECTS: i64 = 21;
/// Points per sample on LineMOD.
pub const LM_NUM_POINTS: i64 = 500;
/// Object classes of LineMOD.
pub const LM_NUM_OBJECTS: i64 = 13;
/// SAGAN's query/key width, C/8, for the 128-channel features of the default MMCL level.
pub const PAPER_ATTN_DIM: i64 = 16;

/// How colour and geometry features are correlated before fusion (paper III-B/C, spec §16).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fusion {
    /// No correlation modules: the DenseFusion network.
    #[default]
    DenseFusion,
    /// One IntraMCM stage.
    Intra,
    /// One InterMCM stage.
    Inter,
    /// Fuse_V1: two stacked stages of IntraMCM and InterMCM in parallel.
    V1,
    /// Fuse_V2: InterMCM, then IntraMCM (the figure's labels, spec §16.1).
    V2,
    /// Fuse_V3: IntraMCM, then InterMCM.
    V3,
}

impl Fusion {
    /// Every variant, in the order of the paper's tables.
    pub const ALL: [Self; 6] = [
        Self::DenseFusion,
        Self::Intra,
        Self::Inter,
        Self::V1,
        Self::V2,
        Self::V3,
    ];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::DenseFusion => "densefusion",
            Self::Intra => "intra",
            Self::Inter => "inter",
            Self::V1 => "v1",
            Self::V2 => "v2",
            Self::V3 => "v3",
        }
    }
}

impl fmt::Display for Fusion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Fusion {
    type Err = NetError;

    /// Accepts the config names plus the paper's spellings (`IntraMCM`, `Fuse_V1`, `none`).
    fn from_str(s: &str) -> Result<Self> {
        let lower = s.trim().to_ascii_lowercase().replace(['-', '_'], "");
        Ok(match lower.as_str() {
            "densefusion" | "none" | "df" => Self::DenseFusion,
            "intra" | "intramcm" => Self::Intra,
            "inter" | "intermcm" => Self::Inter,
            "v1" | "fusev1" => Self::V1,
            "v2" | "fusev2" => Self::V2,
            "v3" | "fusev3" => Self::V3,
            _ => {
                return Err(NetError::config(
                    "fusion",
                    format!("{s:?}: expected densefusion, intra, inter, v1, v2 or v3"),
                ));
            }
        })
    }
}

/// Where the MMCL block sits inside the feature nets (spec §16.2, candidates (b) and (c)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MmclLevel {
    /// On the outputs of `conv1`/`e_conv1` (P1 channels, 64 at paper widths), before
    /// `pointfeat_1`.
    Conv1,
    /// On the outputs of `conv2`/`e_conv2` (P2 channels, 128 at paper widths), before
    /// `pointfeat_2`: the suggested
    /// default, which leaves every DenseFusion width unchanged.
    #[default]
    Conv2,
    /// At both levels, each with its own weights.
    Both,
}

impl MmclLevel {
    /// Whether a block sits after the first per-point convs.
    pub fn at_conv1(self) -> bool {
        matches!(self, Self::Conv1 | Self::Both)
    }

    /// Whether a block sits after the second per-point convs.
    pub fn at_conv2(self) -> bool {
        matches!(self, Self::Conv2 | Self::Both)
    }
}

/// Layer widths. The paper presets hold the reference numbers (in parentheses below); `small`
/// shrinks them. The models' shape comments name them by the symbols given here.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Widths {
    /// [W1, W2, W3, W4]: output channels of ResNet-18's conv1/layer1, layer2, layer3, layer4
    /// (64, 128, 256, 512).
    pub backbone: [i64; 4],
    /// Q: output channels of the pyramid-pooling bottleneck (1024).
    pub psp_bottleneck: i64,
    /// [D1, D2, D3]: output channels of up_1, up_2, up_3 (256, 64, 64).
    pub decoder: [i64; 3],
    /// E: channels of the per-pixel colour embedding (32).
    pub emb: i64,
    /// [P1, P2]: per-point convs conv1/e_conv1 and conv2/e_conv2 (64, 128).
    pub point: [i64; 2],
    /// [G1, G2]: conv5 and conv6 before the global average pool (512, 1024).
    pub global: [i64; 2],
    /// [H1, H2, H3]: estimator head layers 1–3 (640, 256, 128).
    pub head: [i64; 3],
    /// [R1, R2]: refiner fully connected layers 1–2 (512, 128).
    pub refine_head: [i64; 2],
}

impl Widths {
    /// The reference widths (`reference_spec.md` §2, §4, §5, §8).
    pub fn paper() -> Self {
        Self {
            backbone: [64, 128, 256, 512],
            psp_bottleneck: 1024,
            decoder: [256, 64, 64],
            emb: 32,
            point: [64, 128],
            global: [512, 1024],
            head: [640, 256, 128],
            refine_head: [512, 128],
        }
    }

    /// Quarter-width backbone and decoder, half-width point nets and heads: about 1/14 of the
    /// paper's parameters, for CPU training in minutes.
    pub fn small() -> Self {
        Self {
            backbone: [16, 32, 64, 128],
            psp_bottleneck: 256,
            decoder: [64, 32, 32],
            emb: 32,
            point: [32, 64],
            global: [256, 512],
            head: [320, 128, 64],
            refine_head: [256, 64],
        }
    }

    fn all(&self) -> impl Iterator<Item = i64> + '_ {
        self.backbone
            .iter()
            .chain([&self.psp_bottleneck, &self.emb])
            .chain(self.decoder.iter())
            .chain(self.point.iter())
            .chain(self.global.iter())
            .chain(self.head.iter())
            .chain(self.refine_head.iter())
            .copied()
    }
}

/// Everything that fixes the networks' shapes. Written beside every checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// N: points sampled per object instance.
    pub num_points: i64,
    /// O: object classes, i.e. output sets of each head.
    pub num_objects: i64,
    /// The correlation fusion variant.
    pub fusion: Fusion,
    /// Where the MMCL block sits.
    pub mmcl_level: MmclLevel,
    /// Width d of the MMCL query/key projections.
    pub attn_dim: i64,
    /// Whether the refiner's feature net carries its own MMCL block (same variant and level).
    pub refiner_mmcl: bool,
    /// Whether the PSPNet's unused auxiliary classifier is built. The released checkpoints
    /// hold its weights, so the paper presets keep it; it never enters the forward pass.
    pub aux_classifier: bool,
    /// Whether the geometry branch sees the cloud minus its mean (the translation hypotheses
    /// stay offsets from the observed points). Not in the reference, which feeds raw camera
    /// coordinates (the paper presets keep that); the `small` preset centres, which makes the
    /// offsets translation-invariant and training in minutes much more accurate.
    #[serde(default)]
    pub centre_points: bool,
    /// Factor on the input coordinates of the estimator's geometry branch and of the
    /// refiner (1 = metres, as the reference and the paper presets). A centred cloud spans a
    /// few centimetres, so its inputs to the first 1×1 conv are ~0.05; the `small` preset
    /// multiplies them by [`SMALL_GEOMETRY_SCALE`] (the outputs stay in metres).
    #[serde(default = "unit_scale")]
    pub geometry_scale: f64,
    /// Layer widths.
    pub widths: Widths,
}

/// The `small` preset's [`ModelConfig::geometry_scale`]. At 6,000 training samples on the
/// demo's data it lifted the estimator's test ADD-S AUC from 62.9 (scale 1) to 75.9 (10) and
/// 76.5 (30); BENCHMARKS.md.
pub const SMALL_GEOMETRY_SCALE: f64 = 30.0;

fn unit_scale() -> f64 {
    1.0
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self::paper_ycbv()
    }
}

impl ModelConfig {
    /// Names accepted by [`ModelConfig::preset`].
    pub const PRESETS: [&'static str; 3] = ["paper-ycbv", "paper-lm", "small"];

    /// The reference architecture on YCB-Video: N = 1000, 21 objects, DenseFusion fusion.
    pub fn paper_ycbv() -> Self {
        Self {
            num_points: YCBV_NUM_POINTS,
            num_objects: YCBV_NUM_OBJECTS,
            fusion: Fusion::DenseFusion,
            mmcl_level: MmclLevel::Conv2,
            attn_dim: PAPER_ATTN_DIM,
            refiner_mmcl: true,
            aux_classifier: true,
            centre_points: false,
            geometry_scale: 1.0,
            widths: Widths::paper(),
        }
    }

    /// The reference architecture on LineMOD: N = 500, 13 objects.
    pub fn paper_lm() -> Self {
        Self {
            num_points: LM_NUM_POINTS,
            num_objects: LM_NUM_OBJECTS,
            ..Self::paper_ycbv()
        }
    }

    /// For CPU training in minutes (demo, tests): N = 200 points, [`Widths::small`], attention
    /// width 8 (C/8 of the 64-channel level), no auxiliary classifier, 21 object slots.
    /// Crops stay multiples of 40 pixels as in the reference; the small data config chooses
    /// 80×80 crops.
    pub fn small() -> Self {
        Self {
            num_points: 200,
            num_objects: YCBV_NUM_OBJECTS,
            fusion: Fusion::DenseFusion,
            mmcl_level: MmclLevel::Conv2,
            attn_dim: 8,
            refiner_mmcl: true,
            aux_classifier: false,
            centre_points: true,
            geometry_scale: SMALL_GEOMETRY_SCALE,
            widths: Widths::small(),
        }
    }

    /// A preset by name (`paper-ycbv`, `paper-lm`, `small`; `_` may stand for `-`).
    pub fn preset(name: &str) -> Result<Self> {
        match name.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "paper-ycbv" | "ycbv" => Ok(Self::paper_ycbv()),
            "paper-lm" | "lm" | "linemod" => Ok(Self::paper_lm()),
            "small" => Ok(Self::small()),
            _ => Err(NetError::config(
                "preset",
                format!("{name:?}: expected one of {}", Self::PRESETS.join(", ")),
            )),
        }
    }

    /// The same config for `n` object classes.
    pub fn with_objects(mut self, n: usize) -> Self {
        self.num_objects = n as i64;
        self
    }

    /// The same config with another fusion variant.
    pub fn with_fusion(mut self, fusion: Fusion) -> Self {
        self.fusion = fusion;
        self
    }

    /// Checks that every count and width is positive.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: i64| NetError::config(what, format!("must be positive, got {v}"));
        for (what, v) in [
            ("num_points", self.num_points),
            ("num_objects", self.num_objects),
            ("attn_dim", self.attn_dim),
        ] {
            if v <= 0 {
                return Err(bad(what, v));
            }
        }
        if let Some(v) = self.widths.all().find(|&v| v <= 0) {
            return Err(bad("widths", v));
        }
        if !(self.geometry_scale.is_finite() && self.geometry_scale > 0.0) {
            return Err(NetError::config(
                "geometry_scale",
                format!("must be a positive number, got {}", self.geometry_scale),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fusion_names_round_trip() {
        for f in Fusion::ALL {
            assert_eq!(f.name().parse::<Fusion>().unwrap(), f);
            assert_eq!(f.to_string(), f.name());
        }
        assert_eq!("Fuse_V2".parse::<Fusion>().unwrap(), Fusion::V2);
        assert_eq!("IntraMCM".parse::<Fusion>().unwrap(), Fusion::Intra);
        let e = "v4".parse::<Fusion>().unwrap_err().to_string();
        assert!(e.contains("v4") && e.contains("densefusion"), "{e}");
    }

    #[test]
    fn presets_hold_the_paper_numbers() {
        let y = ModelConfig::preset("paper-ycbv").unwrap();
        assert_eq!((y.num_points, y.num_objects), (1000, 21));
        let l = ModelConfig::preset("paper_lm").unwrap();
        assert_eq!((l.num_points, l.num_objects), (500, 13));
        assert_eq!(l.widths, Widths::paper());
        let s = ModelConfig::preset("small").unwrap();
        assert!(s.num_points < y.num_points && s.widths.backbone[3] < 512);
        for c in [y, l, s] {
            c.validate().unwrap();
        }
        assert!(ModelConfig::preset("huge").is_err());
        let mut c = ModelConfig::small();
        c.widths.head[1] = 0;
        assert!(c.validate().is_err());
    }

    #[test]
    fn enums_use_config_names_in_serde() {
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error, StrDeserializer};
        let d: StrDeserializer<'_, Error> = "v3".into_deserializer();
        assert_eq!(Fusion::deserialize(d).unwrap(), Fusion::V3);
        let d: StrDeserializer<'_, Error> = "densefusion".into_deserializer();
        assert_eq!(Fusion::deserialize(d).unwrap(), Fusion::DenseFusion);
        let d: StrDeserializer<'_, Error> = "both".into_deserializer();
        assert_eq!(MmclLevel::deserialize(d).unwrap(), MmclLevel::Both);
    }

    /// A model card written before `geometry_scale` existed (every run before it was trained
    /// at 1) reads as 1; the paper presets keep the reference's metres.
    #[test]
    fn geometry_scale_defaults_to_metres_for_older_cards() {
        let card = toml::to_string(&ModelConfig::small()).unwrap();
        assert!(card.contains("geometry_scale = 30.0"), "{card}");
        let old: String = card
            .lines()
            .filter(|l| !l.starts_with("geometry_scale"))
            .map(|l| format!("{l}\n"))
            .collect();
        let read: ModelConfig = toml::from_str(&old).unwrap();
        assert_eq!(read.geometry_scale, 1.0);
        assert_eq!(ModelConfig::paper_ycbv().geometry_scale, 1.0);
        assert_eq!(ModelConfig::paper_lm().geometry_scale, 1.0);
    }
}
