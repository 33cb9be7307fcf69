//! `cfpose train-seg` and `cfpose eval-seg`: the semantic segmentation of paper III-A
//! (a vanilla SegNet, `reference_spec.md` §18), trained on a dataset's GT masks and scored by
//! per-class IoU.

use std::path::{Path, PathBuf};

use super::args::{
    BUDGET_ALIASES, DEFAULT_SEED, DatasetArgs, DatasetSplitArgs, RuntimeArgs, SegKeepArg,
    SegPostArgs, SegPresetArg,
};
use anyhow::Context;
use cfpose_data::Dataset;
use cfpose_net::mask_source::label_path;
use cfpose_net::seg::{
    LabelPost, SegDataConfig, SegEpochRecord, SegEvent, SegKeep, SegObserver, SegReport,
    SegRunConfig, SegTrainConfig, SegTrainer, Segmenter, evaluate_frames_with, preset::SegPreset,
};
use clap::Args;

#[derive(Debug, Args)]
pub struct TrainSegArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Training split.
    #[arg(long, default_value = "train")]
    pub train_split: String,
    /// Held-out split whose mIoU is measured after each epoch (picks `best/` with `--keep
    /// best`).
    #[arg(long, default_value = "test")]
    pub val_split: String,
    /// Network preset: `segments` (the frame's depth segments named by a crop classifier,
    /// the CPU default), `unet` (a U-Net of about 490k parameters at half resolution), `small`
    /// (a SegNet of about 290k parameters, half resolution) or `reference` (§18's VGG-16
    /// SegNet, 29M parameters).
    #[arg(long, value_enum, default_value_t = SegPresetArg::default())]
    pub preset: SegPresetArg,
    /// Override the preset's downscale of the frame before the network (1 = full resolution).
    #[arg(long)]
    pub input_downscale: Option<u32>,
    /// Override the preset's stage-1 width.
    #[arg(long)]
    pub base_channels: Option<i64>,
    /// Override the preset's pooling stages.
    #[arg(long)]
    pub stages: Option<usize>,
    /// Override the `segments` preset's crop side, pixels.
    #[arg(long)]
    pub crop_px: Option<u32>,
    /// Most epochs (one epoch = one pass over the training frames).
    #[arg(long, default_value_t = 100)]
    pub epochs: usize,
    /// Wall-clock budget in minutes (the run validates, saves and stops when it is spent).
    #[arg(long, aliases = BUDGET_ALIASES)]
    pub minutes: Option<f64>,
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
    /// Which epoch's weights `best/` (what a run folder loads) holds: `best` validation mIoU
    /// or the `last` [default: last for segments, best otherwise].
    #[arg(long, value_enum)]
    pub keep: Option<SegKeepArg>,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Random seed (initial weights, batch order, augmentation).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Run directory (created): latest weights, `best/`, `log.jsonl`, `seg_train.toml`.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct EvalSegArgs {
    #[command(flatten)]
    pub data: DatasetSplitArgs,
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
    #[command(flatten)]
    pub post: SegPostArgs,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
}

/// The run config the flags describe (preset-dependent defaults filled in).
pub fn run_config(args: &TrainSegArgs) -> anyhow::Result<SegRunConfig> {
    let preset = SegPreset::from(args.preset);
    // num_classes is set from the training split when the run starts.
    let mut model = preset.model_config(0);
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
    if let Some(c) = args.crop_px {
        model.crop_px = c;
    }
    let defaults = preset.train_config();
    let train = SegTrainConfig {
        epochs: args.epochs,
        budget_minutes: args.minutes,
        batch_size: args.batch_size.unwrap_or(defaults.batch_size),
        lr: args.lr.unwrap_or(defaults.lr),
        anneal_lr_to: args.anneal_lr_to.or(defaults.anneal_lr_to),
        class_weighting: if args.plain_loss {
            cfpose_net::seg::ClassWeighting::Plain
        } else if args.weighted_loss {
            cfpose_net::seg::ClassWeighting::InverseSqrtFrequency
        } else {
            defaults.class_weighting
        },
        dice_weight: args.dice.unwrap_or(defaults.dice_weight),
        augment: (defaults.augment || args.augment) && !args.no_augment,
        val_frames: args.val_frames,
        workers: args.workers,
        threads: args.runtime.threads(),
        seed: args.seed,
        keep: args.keep.map_or(defaults.keep, SegKeep::from),
        ..defaults
    };
    Ok(SegRunConfig {
        preset: preset.as_str().into(),
        model,
        train,
        data: SegDataConfig {
            dataset: args.data.dataset.clone(),
            format: args.data.format,
            train_split: args.train_split.clone(),
            val_split: args.val_split.clone(),
        },
    })
}

pub fn train(args: &TrainSegArgs) -> anyhow::Result<()> {
    let device = args.runtime.device.to_device()?;
    let cfg = run_config(args)?;
    let mut trainer = SegTrainer::create(&args.out, cfg, device)
        .with_context(|| format!("starting a segmentation run in {}", args.out.display()))?;
    let s = trainer.run(&mut Bars::default())?;
    println!(
        "trained {} epochs, {} frames in {:.0} s (stopped by {}); kept epoch {} (validation \
         mIoU {})",
        s.epochs,
        s.frames,
        s.elapsed_s,
        s.stopped_by,
        s.best_epoch.map_or("-".into(), |e| (e + 1).to_string()),
        s.best_miou
            .map_or("-".into(), |m| format!("{:.1} %", m * 100.0)),
    );
    println!(
        "run: {} (latest weights, log.jsonl; best/ holds the kept weights, which a run folder \
         loads)",
        args.out.display()
    );
    Ok(())
}

pub fn eval(args: &EvalSegArgs) -> anyhow::Result<()> {
    let device = args.runtime.apply()?;
    let seg = Segmenter::load(&args.weights, device).with_context(|| {
        format!(
            "loading segmentation weights from {}",
            args.weights.display()
        )
    })?;
    let seg = args.post.apply(seg);
    let (root, split) = (&args.data.source.dataset, &args.data.split);
    let dataset = Dataset::open(root, args.data.source.format, split, None)
        .with_context(|| format!("opening dataset {}", root.display()))?;
    let report = segment_split(&seg, &dataset, args.save_labels.as_deref(), None)?;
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

/// Segments every frame of `dataset` (with a progress bar) and scores it; with `labels`, also
/// writes each frame's label PNG in the label-folder layout that `--masks DIR` reads; with
/// `post`, each map passes through it first (the demo's one-object-per-class check).
pub fn segment_split(
    seg: &Segmenter,
    dataset: &Dataset,
    labels: Option<&Path>,
    post: Option<&LabelPost<'_>>,
) -> anyhow::Result<SegReport> {
    let bar = super::progress::bar(dataset.frames.len() as u64, "segment", "frames");
    let frames: Vec<usize> = (0..dataset.frames.len()).collect();
    let report = evaluate_frames_with(seg, dataset, &frames, post, &mut |frame, map| {
        if let Some(dir) = labels {
            map.write_png(&label_path(dir, frame.scene_id, frame.im_id))?;
        }
        bar.inc(1);
        Ok(())
    });
    bar.finish_and_clear();
    report.with_context(|| format!("segmenting split {}", dataset.split))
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
pub struct Bars(super::progress::EpochBar);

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
