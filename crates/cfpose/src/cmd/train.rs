//! `cfpose train`: trains the estimator, then the refiner, on a dataset (issue 5).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cfpose_data::DatasetFormat;
use cfpose_data::sample::CropMode;
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::train::{
    BudgetClock, Phase, RunConfig, TrainConfig, TrainEvent, TrainObserver, Trainer,
};
use clap::Args;

use super::args::{BUDGET_ALIASES, PresetArg, RuntimeArgs};
use super::progress::EpochBar;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Dataset root (BOP, YCB-Video or LineMOD layout).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Dataset layout (`bop`, `ycbv`, `linemod`); detected when omitted.
    #[arg(long)]
    pub format: Option<DatasetFormat>,
    /// Model preset (architecture and default crop).
    #[arg(long, value_enum, default_value = "small")]
    pub preset: PresetArg,
    /// Fusion variant: densefusion, intra, inter, v1, v2, v3.
    #[arg(long, default_value = "v2")]
    pub fusion: Fusion,
    /// Run directory (created; holds config, weights, checkpoints, log and curves).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in `--out` from its last checkpoint (other flags are ignored: the
    /// run's config.toml holds them).
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Most epochs (one epoch = one pass over the training items).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Budget in minutes (the run validates, saves and stops when it is spent), on the
    /// `--budget-clock`.
    #[arg(long, aliases = BUDGET_ALIASES)]
    pub minutes: Option<f64>,
    /// What `--minutes` counts: `wall` (wall-clock) or `cpu` (this process's CPU time, all
    /// threads; runs sharing a machine with other work then get equal compute).
    #[arg(long)]
    pub budget_clock: Option<BudgetClock>,
    /// Mini-batch size.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Adam learning rate (reference 1e-4).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Validation dis (m) under which lr and w decay (reference 0.016).
    #[arg(long)]
    pub decay_margin: Option<f64>,
    /// Validation dis (m) under which the refiner phase starts (reference 0.013).
    #[arg(long)]
    pub refine_margin: Option<f64>,
    /// Start the refiner phase at this fraction of the budget/epochs at the latest.
    #[arg(long)]
    pub refine_at_fraction: Option<f64>,
    /// Feed the geometry branch the cloud minus its mean (`true`/`false`; default: the
    /// preset's, on for `small`, off for the paper presets as in the reference).
    #[arg(long)]
    pub centre_points: Option<bool>,
    /// Cosine-anneal lr within each phase down to this fraction of it (e.g. 0.05).
    #[arg(long)]
    pub anneal_lr_to: Option<f64>,
    /// Train the estimator only.
    #[arg(long)]
    pub no_refiner: bool,
    /// Training split.
    #[arg(long, default_value = "train")]
    pub train_split: String,
    /// Held-out split validated after each epoch.
    #[arg(long, default_value = "test")]
    pub val_split: String,
    /// Validation items per epoch (0 = all).
    #[arg(long)]
    pub val_samples: Option<usize>,
    /// Crop: `reference` (border-list snapping, §12.2) or `resize:S` (S×S); default: the
    /// preset's (`resize:80` for `small`, `reference` otherwise).
    #[arg(long, value_parser = parse_crop)]
    pub crop: Option<CropMode>,
    /// Replace the background of training frames with procedural textures.
    #[arg(long)]
    pub replace_background: bool,
    /// Probability that a training item's mask is what depth segmentation keeps of its
    /// object (the segment classifier's masks, without thin parts lying on the table)
    /// instead of the GT mask, in [0, 1].
    #[arg(long, default_value_t = 0.0)]
    pub segment_masks: f64,
    /// Data worker threads.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Random seed [default: 1, or the --config file's].
    #[arg(long)]
    pub seed: Option<u64>,
    /// A TOML file with `[train]`-table fields (TrainConfig) applied before the flags.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Start a new run from a complete run config (a run's `config.toml`: model, schedule
    /// and data) instead of the flags above.
    #[arg(long, conflicts_with_all = ["config", "resume", "dataset"])]
    pub run_config: Option<PathBuf>,
}

/// Parses `reference` or `resize:S`.
pub fn parse_crop(s: &str) -> Result<CropMode, String> {
    if s.eq_ignore_ascii_case("reference") {
        return Ok(CropMode::Reference);
    }
    match s.strip_prefix("resize:").map(str::parse::<u32>) {
        Some(Ok(size)) if size >= 8 && size % 8 == 0 => Ok(CropMode::Resize { size }),
        _ => Err(format!(
            "crop {s:?}: expected `reference` or `resize:S` with S a multiple of 8"
        )),
    }
}

/// A TOML file of `[train]`-table fields (`--config`); the error names the file.
pub fn read_train_config(path: &Path) -> anyhow::Result<TrainConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str::<TrainConfig>(&text)
        .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.to_string().trim()))
}

/// The run config the flags describe.
pub fn run_config(args: &TrainArgs) -> anyhow::Result<RunConfig> {
    let Some(dataset) = args.dataset.clone() else {
        bail!("--dataset is required for a new run (or pass --resume)");
    };
    let preset = Preset::from(args.preset);
    let mut cfg = RunConfig::from_preset(preset, args.fusion, dataset);
    if let Some(c) = args.centre_points {
        cfg.model.centre_points = c;
    }
    if let Some(p) = &args.config {
        cfg.train = read_train_config(p)?;
    }
    let train = &mut cfg.train;
    let set = |dst: &mut f64, v: Option<f64>| {
        if let Some(v) = v {
            *dst = v;
        }
    };
    if let Some(e) = args.epochs {
        train.epochs = e;
    }
    if args.minutes.is_some() {
        train.budget_minutes = args.minutes;
    }
    if let Some(c) = args.budget_clock {
        train.budget_clock = c;
    }
    if let Some(b) = args.batch_size {
        train.batch_size = b;
    }
    set(&mut train.lr, args.lr);
    set(&mut train.decay_margin_m, args.decay_margin);
    set(&mut train.refine_margin_m, args.refine_margin);
    if args.refine_at_fraction.is_some() {
        train.refine_at_fraction = args.refine_at_fraction;
    }
    if args.anneal_lr_to.is_some() {
        train.anneal_lr_to = args.anneal_lr_to;
    }
    train.no_refiner |= args.no_refiner;
    if let Some(v) = args.val_samples {
        train.val_samples = v;
    }
    if let Some(w) = args.workers {
        train.workers = w;
    }
    if let Some(t) = args.runtime.threads {
        train.threads = t;
    }
    if let Some(s) = args.seed {
        train.seed = s;
    }
    if let Some(crop) = args.crop {
        cfg.data.crop = crop;
    }
    cfg.data.format = args.format;
    cfg.data.train_split.clone_from(&args.train_split);
    cfg.data.val_split.clone_from(&args.val_split);
    cfg.data.replace_background = args.replace_background;
    cfg.data.segment_masks = args.segment_masks;
    Ok(cfg)
}

pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let device = args.runtime.device.to_device()?;
    let mut trainer = if args.resume {
        Trainer::resume(&args.out, device)
            .with_context(|| format!("resuming {}", args.out.display()))?
    } else {
        let cfg = match &args.run_config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                RunConfig::from_toml(&text, p)?
            }
            None => run_config(args)?,
        };
        Trainer::create(&args.out, cfg, device)
            .with_context(|| format!("starting a run in {}", args.out.display()))?
    };
    let summary = trainer.run(&mut Bars::default())?;
    println!(
        "trained {} epochs, {} samples in {:.0} s ({} clock; stopped by {}); best validation \
         dis {} (epoch {}), phase {:?}",
        summary.epochs,
        summary.samples,
        summary.elapsed_s,
        trainer.config().train.budget_clock.name(),
        summary.stopped_by,
        summary
            .best_dis_m
            .map_or("-".into(), |d| format!("{:.2} cm", d * 100.0)),
        summary
            .best_epoch
            .map_or("-".into(), |e| (e + 1).to_string()),
        summary.phase
    );
    let t = &trainer.config().train;
    if summary.phase == Phase::Estimator && !t.no_refiner {
        println!(
            "the refiner did not train (the validation dis never fell under its {:.1} cm \
             margin), so the weights have none; --refine-at-fraction F starts it part-way",
            t.refine_margin_m * 100.0
        );
    }
    println!(
        "run: {} (weights, log.jsonl, curves.png; best/ holds the best weights)",
        args.out.display()
    );
    Ok(())
}

/// Progress bars: one per epoch, with loss, dis, samples/s and ETA.
#[derive(Default)]
pub struct Bars(EpochBar);

impl TrainObserver for Bars {
    fn event(&mut self, event: TrainEvent<'_>) {
        match event {
            TrainEvent::EpochStart {
                epoch,
                batches,
                phase,
            } => {
                let p = phase.name();
                self.0.start(batches, format!("epoch {} {p}", epoch + 1));
            }
            TrainEvent::Step(r) => self.0.update(
                Some(r.batch),
                format!(
                    "loss {:.4} dis {:.2} cm {:.1} samples/s",
                    r.loss,
                    r.dis_m * 100.0,
                    r.samples_per_s
                ),
            ),
            TrainEvent::Validating { samples } => {
                self.0
                    .update(None, format!("validating on {samples} samples"));
            }
            TrainEvent::Epoch(r) => self.0.finish(&r.summary_line()),
            TrainEvent::Note(s) => self.0.note(&s),
        }
    }
}
