//! What a training run is configured with (`config.toml` of the run directory).

use std::path::PathBuf;

use cfpose_data::DatasetFormat;
use cfpose_data::sample::CropMode;
use serde::{Deserialize, Serialize};

use super::schedule::BudgetClock;
use crate::model::{Fusion, ModelConfig};
use crate::preset::Preset;
use crate::{NetError, Result};

/// Adam's learning rate (§11).
pub const REFERENCE_LR: f64 = 1e-4;
/// Factor applied to lr and w once, at the decay (§11).
pub const REFERENCE_DECAY_RATE: f64 = 0.3;
/// Weight of the confidence regulariser before the decay (§11).
pub const REFERENCE_W: f64 = 0.015;
/// Validation dis (metres) under which lr and w decay (§11).
pub const REFERENCE_DECAY_MARGIN_M: f64 = 0.016;
/// Validation dis (metres) under which the refiner phase starts (§11).
pub const REFERENCE_REFINE_MARGIN_M: f64 = 0.013;
/// Refinement iterations per training sample (§11).
pub const REFERENCE_TRAIN_REFINE_ITERATIONS: usize = 2;
/// Model points in the loss (§11; the reference's YCB refiner phase uses 2600).
pub const REFERENCE_NUM_MODEL_POINTS: usize = 500;
/// The reference checkpoints every 1000 samples.
pub const REFERENCE_CHECKPOINT_EVERY: usize = 1000;

/// The optimisation schedule (§11), with the reference's values as defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Epochs at most (one epoch = one pass over the training items).
    pub epochs: usize,
    /// Budget in minutes on `budget_clock`; the run stops (validated and checkpointed) when
    /// spent.
    pub budget_minutes: Option<f64>,
    /// The clock `budget_minutes` and the budget schedule count: wall-clock or the training
    /// process's CPU time.
    pub budget_clock: BudgetClock,
    /// True mini-batch size. The summed loss of a batch of B equals the reference's
    /// gradient accumulation of B single samples.
    pub batch_size: usize,
    pub lr: f64,
    /// w of the confidence term `−w log c`.
    pub w: f64,
    /// Factor on lr and w at the decay.
    pub decay_rate: f64,
    pub decay_margin_m: f64,
    pub refine_margin_m: f64,
    /// Start the refiner phase at this fraction of the budget (or of the epochs) even when
    /// the margin was not reached; `None` = the margin only (the reference).
    pub refine_at_fraction: Option<f64>,
    /// Cosine-anneal lr within each phase, from the phase's lr down to this fraction of it
    /// at the phase's planned end (the refiner start, then the end of the run; measured in
    /// budget seconds when a budget is set, otherwise in epochs). `None` = constant lr
    /// between the reference's decays (the reference).
    pub anneal_lr_to: Option<f64>,
    /// Train no refiner at all.
    pub no_refiner: bool,
    pub refine_iterations: usize,
    /// M in the estimator phase.
    pub num_model_points: usize,
    /// M in the refiner phase.
    pub refine_num_model_points: usize,
    /// Validation items per epoch (evenly spaced over the validation split; 0 = all).
    pub val_samples: usize,
    /// Checkpoint after this many training samples (and at every epoch end).
    pub checkpoint_every: usize,
    /// A step record in `log.jsonl` every this many steps.
    pub log_every: usize,
    /// Data worker threads.
    pub workers: usize,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub threads: usize,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 500,
            budget_minutes: None,
            budget_clock: BudgetClock::Wall,
            batch_size: 8,
            lr: REFERENCE_LR,
            w: REFERENCE_W,
            decay_rate: REFERENCE_DECAY_RATE,
            decay_margin_m: REFERENCE_DECAY_MARGIN_M,
            refine_margin_m: REFERENCE_REFINE_MARGIN_M,
            refine_at_fraction: None,
            anneal_lr_to: None,
            no_refiner: false,
            refine_iterations: REFERENCE_TRAIN_REFINE_ITERATIONS,
            num_model_points: REFERENCE_NUM_MODEL_POINTS,
            refine_num_model_points: REFERENCE_NUM_MODEL_POINTS,
            val_samples: 1000,
            checkpoint_every: REFERENCE_CHECKPOINT_EVERY,
            log_every: 20,
            workers: 2,
            threads: 0,
            seed: 1,
        }
    }
}

/// The split a run trains on unless told otherwise.
pub const DEFAULT_TRAIN_SPLIT: &str = "train";
/// The split a run validates on unless told otherwise (the reference uses its test set).
pub const DEFAULT_VAL_SPLIT: &str = "test";

/// Where the samples come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    pub dataset: PathBuf,
    /// `None` = detected.
    pub format: Option<DatasetFormat>,
    pub train_split: String,
    /// The held-out split validated after each epoch (the reference uses its test set).
    pub val_split: String,
    pub crop: CropMode,
    /// Replace the background of training frames (for black-background renders).
    pub replace_background: bool,
    /// Probability that a training item's mask is what depth segmentation keeps of its
    /// object instead of the GT mask (`cfpose_data::sample::Augment::segment_masks`), in
    /// [0, 1]; 0 = the GT masks only.
    #[serde(default)]
    pub segment_masks: f64,
}

/// Everything a run was started with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The preset the model came from (for the record).
    pub preset: String,
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub data: DataConfig,
}

impl RunConfig {
    /// A run of `preset`'s network with `fusion` on `dataset` (format detected, training on
    /// `train`, validating on `test`, the preset's crop), with the default schedule: what
    /// `cfpose train` starts from before its flags.
    pub fn from_preset(preset: Preset, fusion: Fusion, dataset: PathBuf) -> Self {
        Self {
            preset: preset.as_str().into(),
            model: preset.model_config().with_fusion(fusion),
            train: TrainConfig::default(),
            data: DataConfig {
                dataset,
                format: None,
                train_split: DEFAULT_TRAIN_SPLIT.into(),
                val_split: DEFAULT_VAL_SPLIT.into(),
                crop: preset.default_crop(),
                replace_background: false,
                segment_masks: 0.0,
            },
        }
    }

    /// Checks the numbers a run cannot start with.
    pub fn validate(&self) -> Result<()> {
        let t = &self.train;
        super::schedule::check_schedule(
            t.epochs,
            t.batch_size,
            t.lr,
            t.budget_minutes,
            t.anneal_lr_to,
        )?;
        let bad =
            |field: &str, reason: &str| Err(NetError::config(format!("train.{field}"), reason));
        if !(t.w >= 0.0 && t.w.is_finite()) {
            return bad("w", "must be a non-negative number");
        }
        if t.num_model_points == 0 || t.refine_num_model_points == 0 {
            return bad("num_model_points", "must be at least 1");
        }
        if t.refine_at_fraction
            .is_some_and(|f| !(0.0..=1.0).contains(&f))
        {
            return bad("refine_at_fraction", "must lie in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.data.segment_masks) {
            return Err(NetError::config(
                "data.segment_masks",
                "a probability: must lie in [0, 1]",
            ));
        }
        self.model.validate().map_err(|e| e.in_field("model"))
    }

    /// TOML text of the config.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| NetError::ConfigFile {
            path: super::CONFIG_FILE.into(),
            reason: e.to_string(),
        })
    }

    /// Parses `config.toml` (`path` names the file in errors).
    pub fn from_toml(text: &str, path: &std::path::Path) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|e| NetError::ConfigFile {
            path: path.to_path_buf(),
            reason: e.to_string().trim().to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Fusion;
    use crate::preset::Preset;

    #[test]
    fn segment_masks_must_be_a_probability() {
        let mut cfg = RunConfig::from_preset(Preset::Small, Fusion::V2, "ds".into());
        cfg.data.segment_masks = 0.5;
        cfg.validate().unwrap();
        for bad in [-0.1, 1.5, f64::NAN] {
            cfg.data.segment_masks = bad;
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("data.segment_masks"), "{e}");
        }
        // A config written before the field existed reads as GT masks only.
        let mut text = RunConfig::from_preset(Preset::Small, Fusion::V2, "ds".into())
            .to_toml()
            .unwrap();
        text = text
            .lines()
            .filter(|l| !l.starts_with("segment_masks"))
            .collect::<Vec<_>>()
            .join("\n");
        let back = RunConfig::from_toml(&text, std::path::Path::new("config.toml")).unwrap();
        assert_eq!(back.data.segment_masks, 0.0);
    }
}
