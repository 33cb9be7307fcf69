//! `cfpose train-seg` and `cfpose eval-seg`: the semantic segmentation of paper III-A
//! (a vanilla SegNet, `reference_spec.md` §18), trained on a dataset's GT masks and scored by
//! per-class IoU.

use std::path::PathBuf;

use anyhow::Context;
use cfpose_data::{Dataset, DatasetFormat};
use cfpose_net::model::{SegArch, SegNetConfig};
use cfpose_net::seg::{
    SegDataConfig, SegEpochRecord, SegEvent, SegObserver, SegReport, SegRunConfig, SegTrainConfig,
    SegTrainer, Segmenter, evaluate_frames,
    train::{REFERENCE_SEG_BATCH, REFERENCE_SEG_LR},
};
use cfpose_net::{DeviceSpec, NetError};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

/// Adam's lr for the `small` preset: ten times the reference's, for a run of minutes.
pub const SMALL_SEG_LR: f64 = 3e-3;
/// Frames per batch for the `small` preset.
pub const SMALL_SEG_BATCH: usize = 8;
/// The `unet` preset's schedule (BENCHMARKS.md, segmentation): batch 4, plain cross-entropy
/// plus 0.5 × soft Dice, no augmentation (the synthetic frames vary enough; in a budget of
/// a few epochs flips and jitter only slowed it down).
pub const UNET_SEG_BATCH: usize = 4;
pub const UNET_SEG_DICE: f64 = 0.5;
/// The `small` preset anneals lr to this fraction of it (so the BatchNorm running statistics
/// settle on the final weights).
pub const SMALL_SEG_ANNEAL_TO: f64 = 0.05;

#[derive(Debug, Args)]
pub struct TrainSegArgs {
    /// Dataset root (BOP, YCB-Video or LineMOD layout).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Dataset layout (`bop`, `ycbv`, `linemod`); detected when omitted.
    #[arg(long)]
    pub format: Option<DatasetFormat>,
    /// Training split.
    #[arg(long, default_value = "train")]
    pub train_split: String,
    /// Held-out split whose mIoU is measured after each epoch (picks `best/`).
    #[arg(long, default_value = "test")]
    pub val_split: String,
    /// Network preset: `unet` (a U-Net of about 490k parameters at half resolution, the CPU
    /// default), `small` (a SegNet of about 290k parameters, half resolution) or `reference`
    /// (§18's VGG-16 SegNet, 29M parameters).
    #[arg(long, default_value = cfpose_net::model::segnet::DEFAULT_SEG_PRESET)]
    pub preset: String,
    /// Override the preset's downscale of the frame before the network (1 = full resolution).
    #[arg(long)]
    pub input_downscale: Option<u32>,
    /// Override the preset's stage-1 width.
    #[arg(long)]
    pub base_channels: Option<i64>,
    /// Override the preset's pooling stages.
    #[arg(long)]
    pub stages: Option<usize>,
    /// Most epochs (one epoch = one pass over the training frames).
    #[arg(long, default_value_t = 100)]
    pub epochs: usize,
    /// Wall-clock budget in minutes (the run validates, saves and stops when it is spent).
    #[arg(long)]
    pub budget_minutes: Option<f64>,
    /// Adam learning rate [default: 3e-3 for small, 1e-4 (the reference's) otherwise].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Cosine-anneal lr down to this fraction of it over the run [default: 0.05 for small,
    /// none otherwise].
    #[arg(long)]
    pub anneal_lr_to: Option<f64>,
    /// Frames per batch [default: 8 for small, 3 (the reference's) otherwise].
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Plain cross-entropy instead of 1/sqrt(frequency) class weights (the `unet` preset's
    /// default).
    #[arg(long, conflicts_with = "weighted_loss")]
    pub plain_loss: bool,
    /// 1/sqrt(frequency) class weights (the default except for `unet`).
    #[arg(long)]
    pub weighted_loss: bool,
    /// Weight of a soft Dice term added to the cross-entropy [default: 0.5 for unet, 0
    /// otherwise].
    #[arg(long)]
    pub dice: Option<f64>,
    /// No flips or colour jitter (the `unet` preset's default).
    #[arg(long, conflicts_with = "augment")]
    pub no_augment: bool,
    /// Flips and colour jitter (the default except for `unet`).
    #[arg(long)]
    pub augment: bool,
    /// Validation frames per epoch, evenly spread (0 = all).
    #[arg(long, default_value_t = 200)]
    pub val_frames: usize,
    /// Frame loading threads per batch.
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// libtorch threads (0 = its default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: DeviceSpec,
    /// Run directory (created): latest weights, `best/`, `log.jsonl`, `seg_train.toml`.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct EvalSegArgs {
    /// Dataset root.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Dataset layout; detected when omitted.
    #[arg(long)]
    pub format: Option<DatasetFormat>,
    /// Split to score.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Weights folder (`seg.toml` + `segnet.safetensors`), or a `train-seg` run (its
    /// `best/` is used).
    #[arg(long)]
    pub weights: PathBuf,
    /// Folder for `seg_report.md` and `seg_report.json` (not written when omitted).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write each frame's predicted label PNG (pixel = object id) as
    /// `DIR/SSSSSS/IIIIII.png` (scene, image id), the layout `cfpose infer --masks DIR` reads.
    #[arg(long)]
    pub save_labels: Option<PathBuf>,
    /// libtorch threads (0 = its default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: DeviceSpec,
}

/// The run config the flags describe (preset-dependent defaults filled in).
pub fn run_config(args: &TrainSegArgs) -> anyhow::Result<SegRunConfig> {
    // num_classes is set from the training split when the run starts.
    let mut model = SegNetConfig::preset(&args.preset, 0)?;
    // The CPU presets share the short-run schedule.
    let small = matches!(model.preset_name(), Some("small" | "unet"));
    let unet = model.arch == SegArch::UNet;
    if let Some(d) = args.input_downscale {
        model.input_downscale = d;
    }
    if let Some(b) = args.base_channels {
        model.max_channels = model.max_channels * b / model.base_channels.max(1);
        model.base_channels = b;
    }
    if let Some(s) = args.stages {
        model.stages = s;
    }
    let train = SegTrainConfig {
        epochs: args.epochs,
        budget_minutes: args.budget_minutes,
        batch_size: args.batch_size.unwrap_or(if unet {
            UNET_SEG_BATCH
        } else if small {
            SMALL_SEG_BATCH
        } else {
            REFERENCE_SEG_BATCH
        }),
        lr: args.lr.unwrap_or(if small {
            SMALL_SEG_LR
        } else {
            REFERENCE_SEG_LR
        }),
        anneal_lr_to: args.anneal_lr_to.or(small.then_some(SMALL_SEG_ANNEAL_TO)),
        class_weighting: if args.plain_loss || (unet && !args.weighted_loss) {
            cfpose_net::seg::ClassWeighting::Plain
        } else {
            cfpose_net::seg::ClassWeighting::InverseSqrtFrequency
        },
        dice_weight: args.dice.unwrap_or(if unet { UNET_SEG_DICE } else { 0.0 }),
        augment: if unet { args.augment } else { !args.no_augment },
        val_frames: args.val_frames,
        workers: args.workers,
        threads: args.threads,
        seed: args.seed,
        ..SegTrainConfig::default()
    };
    Ok(SegRunConfig {
        preset: args.preset.clone(),
        model,
        train,
        data: SegDataConfig {
            dataset: args.dataset.clone(),
            format: args.format,
            train_split: args.train_split.clone(),
            val_split: args.val_split.clone(),
        },
    })
}

pub fn train(args: &TrainSegArgs) -> anyhow::Result<()> {
    let device = args.device.to_device()?;
    let cfg = run_config(args)?;
    let mut trainer = SegTrainer::create(&args.out, cfg, device)
        .with_context(|| format!("starting a segmentation run in {}", args.out.display()))?;
    let s = trainer.run(&mut Bars::default())?;
    println!(
        "trained {} epochs, {} frames in {:.0} s (stopped by {}); best validation mIoU {} \
         (epoch {})",
        s.epochs,
        s.frames,
        s.elapsed_s,
        s.stopped_by,
        s.best_miou
            .map_or("-".into(), |m| format!("{:.1} %", m * 100.0)),
        s.best_epoch.map_or("-".into(), |e| (e + 1).to_string())
    );
    println!(
        "run: {} (latest weights, log.jsonl; best/ holds the best weights)",
        args.out.display()
    );
    Ok(())
}

pub fn eval(args: &EvalSegArgs) -> anyhow::Result<()> {
    let device = args.device.to_device()?;
    cfpose_net::engine::set_threads(args.threads);
    let seg = Segmenter::load(&args.weights, device).with_context(|| {
        format!(
            "loading segmentation weights from {}",
            args.weights.display()
        )
    })?;
    let dataset = Dataset::open(&args.dataset, args.format, &args.split, None)
        .with_context(|| format!("opening dataset {}", args.dataset.display()))?;
    let bar = ProgressBar::new(dataset.frames.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let frames: Vec<usize> = (0..dataset.frames.len()).collect();
    let report = evaluate_frames(&seg, &dataset, &frames, &mut |frame, labels| {
        if let Some(dir) = &args.save_labels {
            let scene = dir.join(format!("{:06}", frame.scene_id));
            std::fs::create_dir_all(&scene).map_err(|source| NetError::CheckpointIo {
                path: scene.clone(),
                source,
            })?;
            labels.write_png(&scene.join(format!("{:06}.png", frame.im_id)))?;
        }
        bar.inc(1);
        Ok(())
    });
    bar.finish_and_clear();
    let report = report.with_context(|| format!("segmenting split {}", args.split))?;
    print_report(&report);
    if let Some(out) = &args.out {
        let paths = report
            .write(out)
            .with_context(|| format!("writing the report to {}", out.display()))?;
        println!("report: {}", paths.json.display());
        println!("table:  {}", paths.markdown.display());
    }
    if let Some(dir) = &args.save_labels {
        println!("labels: {}", dir.display());
    }
    Ok(())
}

fn print_report(r: &SegReport) {
    let pct = |v: Option<f64>| v.map_or_else(|| "–".into(), |x| format!("{:.1}", x * 100.0));
    println!(
        "{} frames of {} split {}, {:.1} ms per frame",
        r.frames,
        r.dataset.display(),
        r.split,
        r.ms_per_frame
    );
    println!(
        "mIoU {} % over {} object classes present in the ground truth (background excluded); \
         pixel accuracy {:.1} %",
        pct(r.miou),
        r.miou_classes,
        r.pixel_accuracy * 100.0
    );
    println!(
        "{:>7}  {:<24} {:>10} {:>10} {:>7}",
        "obj_id", "class", "GT px", "pred px", "IoU %"
    );
    for c in &r.classes {
        let name = if c.in_model {
            c.name.clone()
        } else {
            format!("{} (not in model)", c.name)
        };
        println!(
            "{:>7}  {:<24} {:>10} {:>10} {:>7}",
            c.obj_id,
            name,
            c.gt_pixels,
            c.predicted_pixels,
            pct(c.iou)
        );
    }
}

/// A progress bar per epoch and one line per finished epoch.
#[derive(Default)]
struct Bars(super::train::EpochBar);

impl SegObserver for Bars {
    fn event(&mut self, event: SegEvent<'_>) {
        match event {
            SegEvent::EpochStart { epoch, batches } => {
                self.0.start(batches, format!("epoch {}", epoch + 1));
            }
            SegEvent::Step(r) => self.0.update(
                Some(r.batch),
                format!("loss {:.4} {:.1} frames/s", r.loss, r.frames_per_s),
            ),
            SegEvent::Validating { frames } => {
                self.0
                    .update(None, format!("validating on {frames} frames"));
            }
            SegEvent::Epoch(r) => self.0.finish(&epoch_line(r)),
            SegEvent::Note(s) => self.0.note(&s),
        }
    }
}

fn epoch_line(r: &SegEpochRecord) -> String {
    format!(
        "epoch {:>3} train loss {:.4} | val mIoU {} % pixel accuracy {:.1} % ({} frames) | \
         {:.1} frames/s, lr {:.2e}",
        r.epoch + 1,
        r.train_loss,
        r.val_miou
            .map_or("-".into(), |m| format!("{:5.1}", m * 100.0)),
        r.val_pixel_accuracy * 100.0,
        r.val_frames,
        r.frames_per_s,
        r.lr
    )
}
