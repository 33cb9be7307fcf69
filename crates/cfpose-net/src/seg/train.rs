//! Training the SegNet on a dataset split (`reference_spec.md` §18): per-pixel cross-entropy,
//! Adam, horizontal flips and colour jitter, validation mIoU on a held-out split after every
//! epoch.
//!
//! A run lives in one directory:
//!
//! ```text
//! runs/seg/
//!   seg_train.toml       SegRunConfig (model, schedule, data) as started
//!   seg.toml, segnet.safetensors   the latest weights (written at every epoch end)
//!   best/                the weights kept (SegTrainConfig::keep: the best validation mIoU so
//!                        far, or the latest) and best.json, their epoch's record
//!   log.jsonl            one record per `log_every` steps and per epoch
//! ```
//!
//! **Loss.** Cross-entropy weighted per class by `1/√frequency` of the class's pixels in the
//! training split ([`ClassWeighting::InverseSqrtFrequency`], the default), because in these
//! frames the background holds most pixels (about nine in ten in the synthetic ones) and plain
//! cross-entropy ([`ClassWeighting::Plain`], the reference's) spends a short CPU budget mostly
//! on it: after 3 minutes on the built-in objects it reached 6.0 % test mIoU against 22.8 % with
//! the weights (BENCHMARKS.md). The square root, rather than SegNet's median-frequency
//! balancing (1/frequency), is meant to keep the rare classes from overwhelming the background
//! (the weighted run already over-predicts objects); the weights are also capped at
//! [`MAX_CLASS_WEIGHT_RATIO`] times the smallest.
//!
//! **Determinism.** The network is initialised from libtorch's generator seeded with `seed`,
//! the frame order of epoch e and every augmentation draw come from ChaCha8 generators seeded
//! from (seed, e, frame), and the network has no dropout: the same seed, data and thread count
//! give the same weights. A non-finite loss stops the run and keeps the last weights written
//! (the previous epoch's).

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use cfpose_data::sample::augment::REFERENCE_JITTER;
use cfpose_data::{Dataset, DatasetFormat};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::card::{SEG_CARD_FILE, SegCard};
use super::data::{SegAugment, SegItem, load_item};
use super::eval::evaluate_frames;
use super::segmenter::Segmenter;
use super::segments::{SegmentCache, segment_cache_limit};
use crate::model::{SegArch, SegNetConfig};
use crate::optim::Adam;
use crate::train::LogObserver;
pub use crate::train::run_dir::BEST_RECORD_FILE;
use crate::train::run_dir::{BEST_DIR, RunLog, io_err, write_json};
use crate::train::schedule::{
    Budget, StopReason, check_finite, check_schedule, cosine_anneal, spread,
};
use crate::{NetError, Result};
use cfpose_data::depth_seg::DepthRefineConfig;

/// The run's config file.
pub const SEG_RUN_CONFIG_FILE: &str = "seg_train.toml";
/// Adam's learning rate of the reference SegNet (§18).
pub const REFERENCE_SEG_LR: f64 = 1e-4;
/// Frames per batch of the reference (§18).
pub const REFERENCE_SEG_BATCH: usize = 3;
/// Probability of the horizontal flip.
pub const FLIP_PROBABILITY: f64 = 0.5;
/// Training frames whose labels give the class frequencies (evenly spread over the split).
pub const CLASS_FREQUENCY_FRAMES: usize = 100;
/// Largest class weight, relative to the smallest.
pub const MAX_CLASS_WEIGHT_RATIO: f64 = 10.0;
/// Batches prepared ahead of the training step.
const PREFETCH_BATCHES: usize = 2;
/// Separates the shuffle generator's stream from the per-frame augmentation draws.
const SHUFFLE_STREAM: u64 = 0x5E6_0F0E;

/// How the cross-entropy weighs the classes (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassWeighting {
    /// Every pixel counts the same (the reference).
    Plain,
    /// Class weight ∝ 1/√(pixel frequency in the training split).
    #[default]
    InverseSqrtFrequency,
}

/// Which epoch's weights a run leaves in `best/`, the ones [`super::Segmenter::load`] uses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegKeep {
    /// The epoch with the best validation mIoU (then pixel accuracy).
    #[default]
    BestValidation,
    /// The last epoch's. With the lr annealed over the budget these are the end of the
    /// schedule; picking the best of many epochs on a small validation split mostly picks its
    /// noise (on the demo's 20 validation frames the best epoch's test mIoU was 0.9 points
    /// below the last's, over seven runs; BENCHMARKS.md).
    Last,
}

/// The optimisation schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegTrainConfig {
    /// Epochs at most (one epoch = one pass over the training frames).
    pub epochs: usize,
    /// Wall-clock budget in minutes: the run validates, saves and stops when it is spent.
    pub budget_minutes: Option<f64>,
    pub batch_size: usize,
    pub lr: f64,
    /// Cosine-anneal lr from `lr` to this fraction of it over the run (the budget when one
    /// is set, else the epochs); `None` = constant lr (the reference).
    pub anneal_lr_to: Option<f64>,
    pub class_weighting: ClassWeighting,
    /// Weight of the soft Dice term added to the cross-entropy ([`super::loss`]); 0 = none.
    pub dice_weight: f64,
    /// Random horizontal flips and colour jitter of the training frames.
    pub augment: bool,
    /// Validation frames per epoch, evenly spread over the split (0 = all).
    pub val_frames: usize,
    /// Threads loading the frames of a batch (one more thread prepares the next batch).
    pub workers: usize,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub threads: usize,
    /// A step record in `log.jsonl` every this many steps (0 = none).
    pub log_every: usize,
    pub seed: u64,
    /// Which epoch's weights `best/` holds.
    pub keep: SegKeep,
}

impl Default for SegTrainConfig {
    fn default() -> Self {
        Self {
            epochs: 100,
            budget_minutes: None,
            batch_size: REFERENCE_SEG_BATCH,
            lr: REFERENCE_SEG_LR,
            anneal_lr_to: None,
            class_weighting: ClassWeighting::default(),
            dice_weight: 0.0,
            augment: true,
            val_frames: 200,
            workers: 1,
            threads: 0,
            log_every: 20,
            seed: 1,
            keep: SegKeep::BestValidation,
        }
    }
}

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegDataConfig {
    pub dataset: PathBuf,
    /// `None` = detected.
    pub format: Option<DatasetFormat>,
    pub train_split: String,
    /// The held-out split validated after each epoch.
    pub val_split: String,
}

/// Everything a segmentation run was started with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegRunConfig {
    /// The preset the model came from (for the record).
    pub preset: String,
    /// `num_classes` is set from the training split's objects when the run starts.
    pub model: SegNetConfig,
    pub train: SegTrainConfig,
    pub data: SegDataConfig,
}

impl SegRunConfig {
    /// Checks the numbers a run cannot start with (the model's after `num_classes` is set).
    pub fn validate(&self) -> Result<()> {
        let t = &self.train;
        check_schedule(
            t.epochs,
            t.batch_size,
            t.lr,
            t.budget_minutes,
            t.anneal_lr_to,
        )?;
        if !(t.dice_weight >= 0.0 && t.dice_weight.is_finite()) {
            return Err(NetError::config(
                "train.dice_weight",
                "must be a non-negative number",
            ));
        }
        if self.model.arch == SegArch::Segments {
            if t.class_weighting != ClassWeighting::Plain {
                return Err(NetError::config(
                    "train.class_weighting",
                    "inverse_sqrt_frequency weighs pixels; the segment classifier learns from \
                     crops: use plain",
                ));
            }
            if t.dice_weight != 0.0 {
                return Err(NetError::config(
                    "train.dice_weight",
                    "the Dice term scores pixels; the segment classifier learns from crops: \
                     use 0",
                ));
            }
        }
        self.model.validate().map_err(|e| e.in_field("model"))
    }

    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| NetError::ConfigFile {
            path: SEG_RUN_CONFIG_FILE.into(),
            reason: e.to_string(),
        })
    }
}

/// One step's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegStepRecord {
    pub epoch: usize,
    pub batch: usize,
    pub batches: usize,
    pub step: u64,
    pub loss: f64,
    pub lr: f64,
    pub frames_per_s: f64,
    pub elapsed_s: f64,
}

/// One finished epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegEpochRecord {
    pub epoch: usize,
    /// Mean training loss over the epoch's batches.
    pub train_loss: f64,
    /// Validation mIoU (object classes present in the validation GT) and pixel accuracy.
    pub val_miou: Option<f64>,
    pub val_pixel_accuracy: f64,
    pub val_frames: usize,
    pub lr: f64,
    pub frames_per_s: f64,
    pub elapsed_s: f64,
}

/// What a segmentation trainer tells whoever watches it.
#[derive(Debug)]
pub enum SegEvent<'a> {
    EpochStart {
        epoch: usize,
        batches: usize,
    },
    Step(&'a SegStepRecord),
    Validating {
        frames: usize,
    },
    Epoch(&'a SegEpochRecord),
    /// A fact worth a line (class weights, a new best).
    Note(String),
}

/// Receives [`SegEvent`]s.
pub trait SegObserver {
    fn event(&mut self, event: SegEvent<'_>);
}

impl SegObserver for LogObserver {
    fn event(&mut self, event: SegEvent<'_>) {
        match event {
            SegEvent::Epoch(r) => tracing::info!(
                epoch = r.epoch,
                train_loss = r.train_loss,
                val_miou = r.val_miou,
                frames_per_s = r.frames_per_s,
                "segmentation epoch"
            ),
            SegEvent::Note(s) => tracing::info!("{s}"),
            _ => {}
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegTrainSummary {
    pub epochs: usize,
    pub steps: u64,
    pub frames: u64,
    /// The validation mIoU and the epoch of the weights in `best/` ([`SegTrainConfig::keep`]).
    pub best_miou: Option<f64>,
    pub best_epoch: Option<usize>,
    pub elapsed_s: f64,
    /// [`StopReason::Epochs`] or [`StopReason::Budget`].
    pub stopped_by: StopReason,
    /// Per-epoch history.
    pub history: Vec<SegEpochRecord>,
}

/// A segmentation run bound to its directory.
#[derive(Debug)]
pub struct SegTrainer {
    dir: PathBuf,
    cfg: SegRunConfig,
    seg: Segmenter,
    opt: Adam,
    train: Dataset,
    val: Dataset,
    val_frames: Vec<usize>,
    /// Per-class cross-entropy weights, `None` = plain.
    class_weights: Option<Vec<f64>>,
}

impl SegTrainer {
    /// Starts a new run in `dir` (created; a folder that already holds a run is an error, so
    /// nothing is overwritten). The classes are the background and the training split's
    /// objects in ascending id order; the training frames must all have one size.
    pub fn create(dir: &Path, mut cfg: SegRunConfig, device: Device) -> Result<Self> {
        if dir.join(SEG_RUN_CONFIG_FILE).exists() || dir.join(SEG_CARD_FILE).exists() {
            return Err(NetError::RunDir {
                path: dir.to_path_buf(),
                reason: "already holds a segmentation run or weights; choose another --out".into(),
            });
        }
        let d = &cfg.data;
        let train = Dataset::open(&d.dataset, d.format, &d.train_split, None)?;
        let val = Dataset::open(&d.dataset, d.format, &d.val_split, None)?;
        for (field, split, ds) in [
            ("data.train_split", &d.train_split, &train),
            ("data.val_split", &d.val_split, &val),
        ] {
            if ds.frames.is_empty() {
                return Err(NetError::config(
                    field,
                    format!("split {split:?} has no frames; training needs at least one"),
                ));
            }
        }
        let first = &train.frames[0];
        if let Some(f) = train
            .frames
            .iter()
            .find(|f| (f.width, f.height) != (first.width, first.height))
        {
            return Err(NetError::Input {
                what: "training frames".into(),
                reason: format!(
                    "{} is {}x{} but {} is {}x{}: a split trains at one frame size",
                    f.rgb_path.display(),
                    f.width,
                    f.height,
                    first.rgb_path.display(),
                    first.width,
                    first.height
                ),
            });
        }
        let objects: Vec<(u32, String)> = train
            .objects
            .values()
            .map(|o| (o.obj_id, o.name.clone()))
            .collect();
        cfg.model.num_classes = objects.len() as i64 + 1;
        cfg.validate()?;
        let card = SegCard::new(
            cfg.model.clone(),
            &objects,
            format!("cfpose train-seg on {}", cfg.data.dataset.display()),
        )?;
        crate::engine::set_threads(cfg.train.threads);
        crate::engine::manual_seed(cfg.train.seed);
        let seg = Segmenter::new(card, device)?;
        let opt = Adam::new(&seg.vs, cfg.train.lr);
        let class_weights = match cfg.train.class_weighting {
            ClassWeighting::Plain => None,
            ClassWeighting::InverseSqrtFrequency => {
                Some(inverse_sqrt_frequency_weights(&train, &seg.card)?)
            }
        };
        fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        cfpose_data::io::write_atomic(&dir.join(SEG_RUN_CONFIG_FILE), cfg.to_toml()?.as_bytes())?;
        let val_frames = spread(val.frames.len(), cfg.train.val_frames);
        Ok(Self {
            dir: dir.to_path_buf(),
            cfg,
            seg,
            opt,
            train,
            val,
            val_frames,
            class_weights,
        })
    }

    /// The network being trained.
    pub fn segmenter(&self) -> &Segmenter {
        &self.seg
    }

    pub fn config(&self) -> &SegRunConfig {
        &self.cfg
    }

    /// The cross-entropy's class weights (`None` = plain).
    pub fn class_weights(&self) -> Option<&[f64]> {
        self.class_weights.as_deref()
    }

    /// Trains until the epochs or the budget are spent.
    pub fn run(&mut self, obs: &mut dyn SegObserver) -> Result<SegTrainSummary> {
        let started = Instant::now();
        let t = self.cfg.train.clone();
        let budget = Budget::from_minutes(t.budget_minutes);
        let mut log = RunLog::open(&self.dir)?;
        if let Some(w) = &self.class_weights {
            let listed: Vec<String> = self
                .seg
                .card
                .classes
                .iter()
                .zip(w)
                .map(|(c, w)| format!("{} {w:.2}", c.name))
                .collect();
            obs.event(SegEvent::Note(format!(
                "class weights (1/sqrt frequency): {}",
                listed.join(", ")
            )));
        }
        let weights = self.class_weights.as_ref().map(|w| {
            Tensor::from_slice(&w.iter().map(|&x| x as f32).collect::<Vec<_>>())
                .to_device(self.seg.device)
        });
        let obj_ids = self.seg.card.obj_ids();
        let crop_side = (self.seg.card.config.arch == SegArch::Segments)
            .then_some(self.seg.card.config.crop_px);
        let depth_cfg = self.seg.depth_refine.clone().unwrap_or_default();
        // The segment classifier's training frames, read and segmented once.
        let cache_bytes = segment_cache_limit();
        if crop_side.is_some() {
            obs.event(SegEvent::Note(format!(
                "segment cache: up to {:.1} GiB of prepared frames (a third of the memory \
                 available)",
                cache_bytes as f64 / f64::from(1u32 << 30)
            )));
        }
        let cache = SegmentCache::new(self.train.frames.len(), cache_bytes);
        let augment = t.augment.then_some(SegAugment {
            flip_probability: FLIP_PROBABILITY,
            jitter: Some(REFERENCE_JITTER),
        });
        let (mut step, mut frames_seen) = (0u64, 0u64);
        let (mut best, mut best_epoch): (Option<f64>, Option<usize>) = (None, None);
        let mut best_score: Option<(f64, f64)> = None;
        let mut history = Vec::new();
        let mut stopped_by = StopReason::Epochs;
        for epoch in 0..t.epochs {
            let mut order: Vec<usize> = (0..self.train.frames.len()).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(
                t.seed ^ SHUFFLE_STREAM,
                epoch as u64,
                0,
            )));
            let batches: Vec<Vec<usize>> =
                order.chunks(t.batch_size).map(<[usize]>::to_vec).collect();
            obs.event(SegEvent::EpochStart {
                epoch,
                batches: batches.len(),
            });
            let epoch_start = Instant::now();
            let (mut loss_sum, mut count, mut epoch_frames) = (0.0, 0usize, 0usize);
            let mut out_of_time = false;
            let train = &self.train;
            let seed = t.seed;
            let workers = t.workers.max(1);
            let outcome = std::thread::scope(|scope| -> Result<()> {
                let (tx, rx) = mpsc::sync_channel::<Result<Vec<SegItem>>>(PREFETCH_BATCHES);
                let plan = &batches;
                let source = BatchSource {
                    ds: train,
                    obj_ids: &obj_ids,
                    augment: augment.as_ref(),
                    crops: crop_side.map(|side| (side, &depth_cfg, &cache)),
                    seed,
                    workers,
                };
                scope.spawn(move || {
                    for batch in plan {
                        let items = source.load_batch(batch, epoch);
                        if tx.send(items).is_err() {
                            break; // the trainer stopped early
                        }
                    }
                });
                for (k, items) in rx.iter().enumerate() {
                    let items = items?;
                    let elapsed = started.elapsed().as_secs_f64();
                    self.opt.lr = annealed_lr(&t, epoch, k, batches.len(), elapsed);
                    let Some(loss) = train_step(
                        &mut self.opt,
                        &self.seg,
                        &items,
                        weights.as_ref(),
                        t.dice_weight,
                    )?
                    else {
                        continue; // a batch of frames without a single segment
                    };
                    check_finite(loss, "segmentation", epoch, step, &self.dir)?;
                    step += 1;
                    frames_seen += items.len() as u64;
                    epoch_frames += items.len();
                    loss_sum += loss;
                    count += 1;
                    let rec = SegStepRecord {
                        epoch,
                        batch: k + 1,
                        batches: batches.len(),
                        step,
                        loss,
                        lr: self.opt.lr,
                        frames_per_s: epoch_frames as f64 / epoch_start.elapsed().as_secs_f64(),
                        elapsed_s: started.elapsed().as_secs_f64(),
                    };
                    obs.event(SegEvent::Step(&rec));
                    if t.log_every > 0 && step.is_multiple_of(t.log_every as u64) {
                        log.record("step", &rec)?;
                    }
                    if budget.spent(started.elapsed().as_secs_f64()) {
                        out_of_time = true;
                        break;
                    }
                }
                Ok(())
            });
            outcome?;
            let wall = epoch_start.elapsed().as_secs_f64();
            obs.event(SegEvent::Validating {
                frames: self.val_frames.len(),
            });
            let report =
                evaluate_frames(&self.seg, &self.val, &self.val_frames, &mut |_, _| Ok(()))?;
            let record = SegEpochRecord {
                epoch,
                train_loss: loss_sum / count.max(1) as f64,
                val_miou: report.miou,
                val_pixel_accuracy: report.pixel_accuracy,
                val_frames: self.val_frames.len(),
                lr: self.opt.lr,
                frames_per_s: epoch_frames as f64 / wall.max(1e-9),
                elapsed_s: started.elapsed().as_secs_f64(),
            };
            log.record("epoch", &record)?;
            obs.event(SegEvent::Epoch(&record));
            // The latest weights, then (when better) the best: a kill between the two loses
            // at most this epoch's "best" label, never a file.
            self.seg.save(&self.dir)?;
            // By mIoU, then (for equal or undefined mIoUs) by pixel accuracy; or every epoch.
            let score = (report.miou.unwrap_or(-1.0), report.pixel_accuracy);
            let keep = match t.keep {
                SegKeep::BestValidation => best_score.is_none_or(|b| score > b),
                SegKeep::Last => true,
            };
            if keep {
                best_score = Some(score);
                best = report.miou;
                best_epoch = Some(epoch);
                self.write_best(&record)?;
            }
            history.push(record);
            if out_of_time {
                stopped_by = StopReason::Budget;
                break;
            }
        }
        Ok(SegTrainSummary {
            epochs: history.len(),
            steps: step,
            frames: frames_seen,
            best_miou: best,
            best_epoch,
            elapsed_s: started.elapsed().as_secs_f64(),
            stopped_by,
            history,
        })
    }

    fn write_best(&self, record: &SegEpochRecord) -> Result<()> {
        let best = self.dir.join(BEST_DIR);
        self.seg.save(&best)?;
        write_json(&best.join(BEST_RECORD_FILE), record)
    }
}

/// One Adam step on a batch; returns the batch's mean loss (`None`: the batch had nothing
/// to learn from, a batch of segment crops without a single crop).
fn train_step(
    opt: &mut Adam,
    seg: &Segmenter,
    items: &[SegItem],
    weights: Option<&Tensor>,
    dice_weight: f64,
) -> Result<Option<f64>> {
    let (w, h) = (i64::from(items[0].width), i64::from(items[0].height));
    let image: Vec<f32> = items.iter().flat_map(|i| i.image.iter().copied()).collect();
    let target: Vec<i64> = items
        .iter()
        .flat_map(|i| i.target.iter().copied())
        .collect();
    let device = seg.device;
    let channels = seg.card.config.input_channels();
    // Frames: B images of H×W targets; crops: N crops of one target each.
    let crops = seg.card.config.arch == SegArch::Segments;
    let b = if crops {
        target.len() as i64
    } else {
        items.len() as i64
    };
    if b == 0 {
        return Ok(None);
    }
    let img = Tensor::from_slice(&image)
        .view([b, channels, h, w])
        .to_device(device);
    let target = Tensor::from_slice(&target).to_device(device);
    let logits = seg.net.forward_t(&img, true)?; // [B, C, H, W] or [N, C]
    let loss = if crops {
        logits.cross_entropy_for_logits(&target)
    } else {
        let target = target.view([b, h, w]);
        super::loss::segmentation_loss(&logits, &target, weights, dice_weight)
    };
    let value = loss.to_kind(Kind::Double).double_value(&[]);
    if !value.is_finite() {
        return Ok(Some(value));
    }
    opt.zero_grad();
    loss.backward();
    opt.step();
    Ok(Some(value))
}

/// Where [`BatchSource::load_batch`] reads training items from and how it prepares them.
#[derive(Clone, Copy)]
struct BatchSource<'a> {
    ds: &'a Dataset,
    obj_ids: &'a [u32],
    augment: Option<&'a SegAugment>,
    /// The segment classifier's crop side, depth settings and prepared frames: each item
    /// holds the frame's segment crops instead of the frame.
    crops: Option<(u32, &'a DepthRefineConfig, &'a SegmentCache)>,
    seed: u64,
    /// Frames loaded at a time.
    workers: usize,
}

impl BatchSource<'_> {
    /// Loads the frames of one batch, `workers` at a time; every frame's augmentation draws
    /// come from its own generator.
    fn load_batch(&self, batch: &[usize], epoch: usize) -> Result<Vec<SegItem>> {
        let BatchSource {
            ds,
            obj_ids,
            augment,
            crops,
            seed,
            workers,
        } = *self;
        let load = |i: usize| {
            let mut rng = ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64, i as u64));
            match crops {
                Some((side, cfg, cache)) => Ok(cache
                    .get(ds, i, obj_ids, cfg)?
                    .item(augment, &mut rng, side)),
                None => load_item(&ds.frames[i], obj_ids, augment, &mut rng),
            }
        };
        if workers <= 1 || batch.len() <= 1 {
            return batch.iter().map(|&i| load(i)).collect();
        }
        let chunk = batch.len().div_ceil(workers);
        std::thread::scope(|s| {
            let handles: Vec<_> = batch
                .chunks(chunk)
                .map(|part| s.spawn(move || part.iter().map(|&i| load(i)).collect::<Vec<_>>()))
                .collect();
            let mut out = Vec::with_capacity(batch.len());
            for h in handles {
                let part = h.join().map_err(|_| NetError::Input {
                    what: "frame loader".into(),
                    reason: "a loader thread panicked".into(),
                })?;
                for item in part {
                    out.push(item?);
                }
            }
            Ok(out)
        })
    }
}

/// Class weights ∝ 1/√frequency from the GT labels of up to [`CLASS_FREQUENCY_FRAMES`]
/// training frames, capped at [`MAX_CLASS_WEIGHT_RATIO`] times the smallest and scaled so that
/// the pixel-weighted mean weight is 1. A class without pixels gets the largest weight (it
/// never is a target, so it does not matter).
pub fn inverse_sqrt_frequency_weights(ds: &Dataset, card: &SegCard) -> Result<Vec<f64>> {
    let ids = card.obj_ids();
    let mut counts = vec![0u64; ids.len()];
    for i in spread(ds.frames.len(), CLASS_FREQUENCY_FRAMES) {
        let labels = super::data::gt_label_map(&ds.frames[i])?;
        for c in super::data::class_targets(&labels, &ids) {
            if let Ok(c) = usize::try_from(c) {
                counts[c] += 1;
            }
        }
    }
    Ok(weights_from_counts(&counts))
}

/// The weighting of [`inverse_sqrt_frequency_weights`] from pixel counts per class.
pub fn weights_from_counts(counts: &[u64]) -> Vec<f64> {
    let total = counts.iter().sum::<u64>().max(1) as f64;
    let raw: Vec<Option<f64>> = counts
        .iter()
        .map(|&n| (n > 0).then(|| (total / n as f64).sqrt()))
        .collect();
    let min = raw.iter().flatten().copied().fold(f64::INFINITY, f64::min);
    if !min.is_finite() {
        return vec![1.0; counts.len()];
    }
    let cap = min * MAX_CLASS_WEIGHT_RATIO;
    let w: Vec<f64> = raw.iter().map(|r| r.map_or(cap, |v| v.min(cap))).collect();
    let mean: f64 = w
        .iter()
        .zip(counts)
        .map(|(w, &n)| w * n as f64 / total)
        .sum();
    w.iter().map(|v| v / mean).collect()
}

/// The lr of step `k` of `batches` in `epoch`: [`cosine_anneal`] from `lr` to
/// `anneal_lr_to · lr` over the budget (seconds) or the epochs.
fn annealed_lr(t: &SegTrainConfig, epoch: usize, k: usize, batches: usize, elapsed_s: f64) -> f64 {
    let Some(floor) = t.anneal_lr_to else {
        return t.lr;
    };
    let p = Budget::from_minutes(t.budget_minutes)
        .fraction(elapsed_s)
        .unwrap_or((epoch as f64 + k as f64 / batches.max(1) as f64) / t.epochs as f64);
    cosine_anneal(t.lr, floor, p)
}

/// A 64-bit seed from (seed, epoch, frame): SplitMix64 over their combination.
fn mix(seed: u64, epoch: u64, frame: u64) -> u64 {
    use cfpose_data::seed::{SPLITMIX64_GAMMA, SPLITMIX64_GAMMA_2, finalise};
    finalise(seed ^ epoch.wrapping_mul(SPLITMIX64_GAMMA) ^ frame.wrapping_mul(SPLITMIX64_GAMMA_2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_weights_follow_inverse_sqrt_frequency_with_a_cap() {
        // Pixel counts 8100 : 900 : 100 (and a class with no pixel): weights in the ratios
        // √(8100/8100) : √(8100/900) : √(8100/100) = 1 : 3 : 9; the empty class gets the cap.
        let w = weights_from_counts(&[8100, 900, 100, 0]);
        let r: Vec<f64> = w.iter().map(|x| x / w[0]).collect();
        for (got, want) in r.iter().zip([1.0, 3.0, 9.0, 10.0]) {
            assert!((got - want).abs() < 1e-9, "{r:?}");
        }
        let mean = (8100.0 * w[0] + 900.0 * w[1] + 100.0 * w[2]) / 9100.0;
        assert!((mean - 1.0).abs() < 1e-9, "pixel-weighted mean {mean}");
        // 1/sqrt(1e-4) = 100 times the background's is capped at 10 times.
        let w = weights_from_counts(&[1_000_000, 100]);
        assert!((w[1] / w[0] - MAX_CLASS_WEIGHT_RATIO).abs() < 1e-6, "{w:?}");
        assert_eq!(weights_from_counts(&[0, 0]), [1.0, 1.0]);
    }

    #[test]
    fn lr_anneals_from_lr_to_the_floor() {
        let t = SegTrainConfig {
            epochs: 4,
            lr: 1e-3,
            anneal_lr_to: Some(0.1),
            ..SegTrainConfig::default()
        };
        assert!((annealed_lr(&t, 0, 0, 10, 0.0) - 1e-3).abs() < 1e-15);
        assert!((annealed_lr(&t, 2, 0, 10, 0.0) - 0.55e-3).abs() < 1e-12);
        assert!((annealed_lr(&t, 4, 0, 10, 0.0) - 1e-4).abs() < 1e-15);
        let flat = SegTrainConfig::default();
        assert_eq!(annealed_lr(&flat, 3, 1, 2, 9.0), REFERENCE_SEG_LR);
        // With a budget the progress is the share of its seconds: 30 s of 60 s is halfway.
        let budget = SegTrainConfig {
            budget_minutes: Some(1.0),
            ..t
        };
        assert!((annealed_lr(&budget, 0, 0, 10, 30.0) - 0.55e-3).abs() < 1e-12);
    }
}
