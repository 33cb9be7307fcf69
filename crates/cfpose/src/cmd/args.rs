//! Argument groups and values shared by the subcommands, so each flag is spelled, typed
//! and documented once.

use std::path::PathBuf;

use cfpose_data::DatasetFormat;
use cfpose_geom::icp::IcpConfig;
use cfpose_net::DeviceSpec;
use cfpose_net::preset::Preset;
use cfpose_net::seg::SegKeep;
use cfpose_net::seg::preset::SegPreset;
use clap::{Args, ValueEnum};

/// The seed of every subcommand that draws random numbers (training, synthesis), unless
/// `--seed` says otherwise; the library configs default to it too.
pub const DEFAULT_SEED: u64 = 1;

/// Hidden old spellings of `--minutes` (the wall-clock budget), kept for one release.
pub const BUDGET_ALIASES: [&str; 2] = ["budget", "budget-minutes"];
/// Hidden old spelling of `--overwrite`, kept for one release.
pub const OVERWRITE_ALIAS: &str = "force";

/// `--dataset` and `--format`.
#[derive(Debug, Clone, Args)]
pub struct DatasetArgs {
    /// Dataset root (BOP, YCB-Video, or DenseFusion's preprocessed LineMOD layout).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Dataset layout (`bop`, `ycbv`, `linemod`); detected from the folder when omitted.
    #[arg(long)]
    pub format: Option<DatasetFormat>,
}

/// [`DatasetArgs`] and the one `--split` a command reads.
#[derive(Debug, Clone, Args)]
pub struct DatasetSplitArgs {
    #[command(flatten)]
    pub source: DatasetArgs,
    /// Split to read (BOP split folder, YCB-Video image_sets list or list file, LineMOD
    /// split).
    #[arg(long, default_value = "test")]
    pub split: String,
}

/// `--no-depth-refine`: how the segmentation network's labels are used.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct SegPostArgs {
    /// Use the segmentation network's labels as they are, without the depth clean-up
    /// (support plane, depth segments, class votes: `cfpose_data::depth_seg`).
    #[arg(long)]
    pub no_depth_refine: bool,
}

impl SegPostArgs {
    /// `seg` with the clean-up these flags ask for.
    pub fn apply(self, seg: cfpose_net::seg::Segmenter) -> cfpose_net::seg::Segmenter {
        if self.no_depth_refine {
            seg.without_depth_refine()
        } else {
            seg
        }
    }
}

/// `--grow-masks-cm`: the segments grown by their fit.
#[derive(Debug, Clone, Copy, Args)]
pub struct GrowArgs {
    /// Grow each segmented object into the pixels beside it where its model, at the pose
    /// estimated from the segment, shows the measured depth within this many centimetres
    /// (what depth segmentation cut off: the steep side of a box, a handle lying in the
    /// table's plane); 0 turns this off. Segmented masks only, one component per object.
    #[arg(long, value_name = "CM", default_value_t = cfpose_net::infer::DEFAULT_GROW_MASKS_M * 100.0)]
    pub grow_masks_cm: f64,
}

impl GrowArgs {
    /// The tolerance in metres, `None` for 0.
    pub fn tolerance_m(&self) -> anyhow::Result<Option<f64>> {
        let cm = self.grow_masks_cm;
        if !(cm.is_finite() && cm >= 0.0) {
            anyhow::bail!("--grow-masks-cm {cm}: must be a finite number >= 0 (0 turns it off)");
        }
        Ok((cm > 0.0).then_some(cm / 100.0))
    }
}

/// `--device` and `--threads`.
#[derive(Debug, Clone, Args)]
pub struct RuntimeArgs {
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: DeviceSpec,
    /// libtorch threads, 0 = libtorch's own choice [default: 0; for training, the
    /// `--config` file's `threads` when it sets them].
    #[arg(long)]
    pub threads: Option<usize>,
}

impl RuntimeArgs {
    /// The threads to give libtorch (0 = its default).
    pub fn threads(&self) -> usize {
        self.threads.unwrap_or(0)
    }

    /// Sets libtorch's threads and returns the device.
    pub fn apply(&self) -> anyhow::Result<cfpose_net::Device> {
        cfpose_net::engine::set_threads(self.threads());
        Ok(self.device.to_device()?)
    }
}

/// `--preset` of the pose network ([`Preset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum PresetArg {
    /// CPU-sized network, 80x80 crops (minutes of training).
    #[default]
    Small,
    /// DenseFusion's YCB-Video network (N = 1000 points, 21 classes), reference crops.
    #[value(alias = "ycbv", alias = "paper_ycbv")]
    PaperYcbv,
    /// DenseFusion's LineMOD network (N = 500 points, 13 objects), reference crops.
    #[value(alias = "lm", alias = "linemod", alias = "paper_lm")]
    PaperLm,
}

impl From<PresetArg> for Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Small => Self::Small,
            PresetArg::PaperYcbv => Self::PaperYcbv,
            PresetArg::PaperLm => Self::PaperLm,
        }
    }
}

/// `--keep` of `train-seg`: which epoch's weights `best/` holds ([`SegKeep`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SegKeepArg {
    /// The epoch with the best validation mIoU.
    Best,
    /// The last epoch's (the end of the annealed schedule).
    Last,
}

impl From<SegKeepArg> for SegKeep {
    fn from(k: SegKeepArg) -> Self {
        match k {
            SegKeepArg::Best => Self::BestValidation,
            SegKeepArg::Last => Self::Last,
        }
    }
}

/// `--preset` of the segmentation network ([`SegPreset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum SegPresetArg {
    /// Depth segments named by a crop classifier, the CPU default.
    #[default]
    Segments,
    /// A U-Net of about 490k parameters at half resolution.
    Unet,
    /// A SegNet of about 290k parameters at half resolution.
    Small,
    /// §18's VGG-16 SegNet (29M parameters).
    #[value(alias = "paper")]
    Reference,
}

impl From<SegPresetArg> for SegPreset {
    fn from(p: SegPresetArg) -> Self {
        match p {
            SegPresetArg::Segments => Self::Segments,
            SegPresetArg::Unet => Self::Unet,
            SegPresetArg::Small => Self::Small,
            SegPresetArg::Reference => Self::Reference,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_enums_name_the_library_presets() {
        for p in PresetArg::value_variants() {
            let name = p.to_possible_value().map(|v| v.get_name().to_string());
            assert_eq!(name.as_deref(), Some(Preset::from(*p).as_str()));
        }
        for p in SegPresetArg::value_variants() {
            let name = p.to_possible_value().map(|v| v.get_name().to_string());
            assert_eq!(name.as_deref(), Some(SegPreset::from(*p).as_str()));
        }
    }

    #[test]
    fn the_library_configs_default_to_the_seed() {
        assert_eq!(cfpose_net::train::TrainConfig::default().seed, DEFAULT_SEED);
        assert_eq!(
            cfpose_net::seg::SegTrainConfig::default().seed,
            DEFAULT_SEED
        );
    }
}

/// `--icp`, `--icp-iterations` and `--icp-max-distance-cm`: the depth ICP after the networks.
#[derive(Debug, Clone, Args)]
pub struct IcpArgs {
    /// Fit each object's surface points to its masked depth after the networks
    /// (point-to-plane ICP, outliers gated and trimmed; a result that moved more than 4 cm or
    /// 30°, or fits the depth worse, is refused and the network's pose kept). Needs weights
    /// whose folder holds surface points (trained by this version).
    #[arg(long)]
    pub icp: bool,
    /// Most ICP iterations.
    #[arg(long, default_value_t = IcpConfig::default().iterations)]
    pub icp_iterations: usize,
    /// Depth points farther than this from the model in the first ICP iteration are
    /// outliers, centimetres (the gate then shrinks with the fit).
    #[arg(long, default_value_t = IcpConfig::default().max_correspondence_m * 100.0)]
    pub icp_max_distance_cm: f64,
    /// After the ICP (implies --icp), also try each object's pose turned every 30° about its
    /// model's principal axes, fit each to the depth, and keep the one that explains the most
    /// depth and best matches the object's surface colours, when it is clearly better
    /// (weights trained by this version carry the colours; older ones compare the depth only).
    #[arg(long)]
    pub turns: bool,
    /// With --turns: how much a pose's score loses for putting the object where the camera
    /// sees through it to something farther away (the score times exp(-W x the share of model
    /// points more than 2 cm in front of the depth measured at their pixel)); 0 ignores the
    /// depth image around the mask.
    #[arg(long, value_name = "W", default_value_t = cfpose_geom::turns::TurnConfig::default().free_space_weight)]
    pub turns_free_space: f64,
}

impl IcpArgs {
    /// The ICP settings, or `None` without `--icp`.
    pub fn config(&self) -> anyhow::Result<Option<IcpConfig>> {
        if !self.icp && !self.turns {
            return Ok(None);
        }
        let cfg = IcpConfig {
            iterations: self.icp_iterations,
            max_correspondence_m: self.icp_max_distance_cm / 100.0,
            ..IcpConfig::default()
        };
        cfg.validate().map_err(|e| anyhow::anyhow!("--icp: {e}"))?;
        Ok(Some(cfg))
    }

    /// The turn hypotheses' settings, or `None` without `--turns`.
    pub fn turns_config(&self) -> anyhow::Result<Option<cfpose_geom::turns::TurnConfig>> {
        if !self.turns {
            return Ok(None);
        }
        let cfg = cfpose_geom::turns::TurnConfig {
            free_space_weight: self.turns_free_space,
            ..cfpose_geom::turns::TurnConfig::default()
        };
        cfg.validate()
            .map_err(|e| anyhow::anyhow!("--turns-free-space: {e}"))?;
        Ok(Some(cfg))
    }

    /// Warns when --icp is asked of weights that carry no surface points for some objects
    /// (imported weights, or a folder without `points.safetensors`): those objects keep the
    /// networks' poses.
    pub fn warn_if_unusable(&self, est: &cfpose_net::infer::Estimator, weights: &std::path::Path) {
        if !self.icp && !self.turns {
            return;
        }
        if self.turns {
            let bare: Vec<u32> = est
                .obj_ids()
                .into_iter()
                .filter(|id| {
                    est.point_colours
                        .as_ref()
                        .is_none_or(|c| c.get(id).is_none())
                })
                .collect();
            if !bare.is_empty() {
                eprintln!(
                    "warning: --turns: {} has no point colours ({}) for objects {bare:?}; \
                     their turns are judged by the depth alone",
                    weights.display(),
                    cfpose_net::checkpoint::POINT_COLOURS_FILE
                );
            }
        }
        let missing: Vec<u32> = est
            .obj_ids()
            .into_iter()
            .filter(|id| {
                est.object_points
                    .as_ref()
                    .is_none_or(|p| p.get(id).is_none_or(Vec::is_empty))
            })
            .collect();
        if !missing.is_empty() {
            eprintln!(
                "warning: --icp: {} has no surface points ({}) for objects {missing:?}; their \
                 poses are not fitted to the depth",
                weights.display(),
                cfpose_net::checkpoint::POINTS_FILE
            );
        }
    }
}
