//! `cfpose demo`: the whole method on a fresh machine in minutes (README command one).
//!
//! The whole pipeline from a raw frame: synthesises a small BOP dataset of the built-in
//! objects (train, val, test), trains the segmentation network (`segments`: depth segments
//! named by a crop classifier) and the pose network
//! (`small` preset, `v2` fusion: estimator, then refiner) on the CPU within one time budget,
//! segments the test frames, estimates poses from the segmented masks and, beside them, from
//! the GT masks, with and without refinement, scores all four (the paper's YCB-Video metrics
//! first), draws overlays of a few test frames and prints where everything is. The run folder
//! holds the segmentation weights in `segmentation/`, so `cfpose predict --weights RUN` works
//! on a raw RGB-D frame as it is.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use cfpose_data::Dataset;
use cfpose_data::eval::{self, EvalConfig, write_report};
use cfpose_data::synth::{self, OutputMode, SynthConfig, builtin_synth_objects};
use cfpose_net::infer::{Estimator, MaskInput, infer_dataset};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::seg::preset::SegPreset;
use cfpose_net::seg::{SegDataConfig, SegRunConfig, SegTrainConfig, SegTrainer, Segmenter};
use cfpose_net::train::{DataConfig, RunConfig, TrainConfig, Trainer};
use clap::Args;

use super::args::{BUDGET_ALIASES, DEFAULT_SEED, OVERWRITE_ALIAS, RuntimeArgs};

/// Image size of the demo's frames (small images render and load fast; the crops are
/// resized to 80×80 anyway).
pub const DEMO_SIZE: (u32, u32) = (320, 240);
/// Training scenes × frames, test scenes × frames.
pub const DEMO_TRAIN: (u32, u32) = (60, 10);
pub const DEMO_TEST: (u32, u32) = (8, 5);
/// Validation scenes × frames (model selection and the schedule look at these, never at
/// the test split).
pub const DEMO_VAL: (u32, u32) = (4, 5);
/// Minutes kept back from the budget for segmenting the test split, inference (four passes),
/// evaluation and overlays.
pub const DEMO_RESERVE_MINUTES: f64 = 1.5;
/// The share of the training minutes the segmentation network gets (the pose network the
/// rest): about 3 minutes, in which the segment classifier runs about 40 epochs of the
/// demo's frames and its validation mIoU flattens after about 25 (BENCHMARKS.md), while the
/// estimator still improves at 9 minutes. Not yet a measured optimum.
pub const DEMO_SEG_SHARE: f64 = 0.3;
/// The demo's default budget in minutes (README's first command).
pub const DEMO_MINUTES: f64 = 12.0;
/// Test frames drawn as overlays.
pub const DEMO_OVERLAYS: usize = 4;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder (dataset, run, results, report, overlays).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Wall-clock budget in minutes, all stages (synthesis, training, evaluation).
    #[arg(long, aliases = BUDGET_ALIASES, default_value_t = DEMO_MINUTES)]
    pub minutes: f64,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Fusion variant to train.
    #[arg(long, default_value = "v2")]
    pub fusion: Fusion,
    /// Replace an existing demo folder.
    #[arg(long, alias = OVERWRITE_ALIAS)]
    pub overwrite: bool,
    /// Random seed (data, training).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
}

fn synth_split(
    out: &Path,
    split: &str,
    (scenes, frames): (u32, u32),
    seed: u64,
    append: bool,
) -> anyhow::Result<()> {
    let (w, h) = DEMO_SIZE;
    let cfg = SynthConfig {
        width: w,
        height: h,
        intrinsics: synth::default_intrinsics(w, h),
        scenes,
        frames_per_scene: frames,
        split: split.into(),
        seed,
        // The plain look (issue 13's randomisation off): the demo's documented figures were
        // measured on it, and its test split is synthetic too.
        ..SynthConfig::plain()
    };
    let mode = if append {
        OutputMode::Append
    } else {
        OutputMode::Create
    };
    let s = synth::generate(out, &builtin_synth_objects(), &cfg, mode, &|| {})
        .with_context(|| format!("synthesising the {split} split in {}", out.display()))?;
    println!(
        "  {split}: {} frames, {} objects annotated",
        s.frames, s.instances
    );
    Ok(())
}

pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    if args.minutes < DEMO_RESERVE_MINUTES + 1.0 {
        bail!(
            "--minutes {}: the demo needs at least {} minutes",
            args.minutes,
            DEMO_RESERVE_MINUTES + 1.0
        );
    }
    if args.out.exists() {
        if !args.overwrite {
            bail!(
                "{} exists; pass --overwrite to replace it or --out for another folder",
                args.out.display()
            );
        }
        std::fs::remove_dir_all(&args.out)
            .with_context(|| format!("removing {}", args.out.display()))?;
    }
    let device = args.runtime.apply()?;
    let data = args.out.join("data");
    println!(
        "1/5 synthesising the built-in objects ({}x{}) -> {}",
        DEMO_SIZE.0,
        DEMO_SIZE.1,
        data.display()
    );
    synth_split(&data, "train", DEMO_TRAIN, args.seed, false)?;
    synth_split(&data, "val", DEMO_VAL, args.seed + 2_000, true)?;
    synth_split(&data, "test", DEMO_TEST, args.seed + 1_000, true)?;

    let spent = started.elapsed().as_secs_f64() / 60.0;
    let training = args.minutes - DEMO_RESERVE_MINUTES - spent;
    let seg_minutes = training * DEMO_SEG_SHARE;
    let run_dir = args.out.join("run");
    let seg_dir = run_dir.join(super::predict::DEFAULT_SEG_DIR);
    let seg_preset = SegPreset::default();
    println!(
        "2/5 training segmentation ({seg_preset}) for {seg_minutes:.1} minutes -> {}",
        seg_dir.display()
    );
    let seg_cfg = SegRunConfig {
        preset: seg_preset.as_str().into(),
        model: seg_preset.model_config(0),
        train: SegTrainConfig {
            budget_minutes: Some(seg_minutes),
            threads: args.runtime.threads(),
            seed: args.seed,
            ..seg_preset.train_config()
        },
        data: SegDataConfig {
            dataset: data.clone(),
            format: None,
            train_split: "train".into(),
            val_split: "val".into(),
        },
    };
    let mut seg_trainer = SegTrainer::create(&seg_dir, seg_cfg, device)?;
    let s = seg_trainer.run(&mut super::seg::Bars::default())?;
    drop(seg_trainer);
    println!(
        "  {} epochs, best validation mIoU {}",
        s.epochs,
        s.best_miou
            .map_or("-".into(), |m| format!("{:.1} %", m * 100.0))
    );

    let spent = started.elapsed().as_secs_f64() / 60.0;
    let budget = args.minutes - DEMO_RESERVE_MINUTES - spent;
    let preset = Preset::Small;
    println!(
        "3/5 training {preset}/{} on {} for {:.1} minutes -> {}",
        args.fusion,
        args.runtime.device,
        budget,
        run_dir.display()
    );
    let cfg = RunConfig {
        preset: preset.as_str().into(),
        model: preset.model_config().with_fusion(args.fusion),
        train: TrainConfig::budget(budget, args.seed),
        data: DataConfig {
            dataset: data.clone(),
            format: None,
            train_split: "train".into(),
            val_split: "val".into(),
            crop: preset.default_crop(),
            replace_background: false,
        },
    };
    let mut trainer = Trainer::create(&run_dir, cfg, device)?;
    let summary = trainer.run(&mut super::train::Bars::default())?;
    drop(trainer);
    println!(
        "  {} samples in {} epochs, best validation dis {}",
        summary.samples,
        summary.epochs,
        summary
            .best_dis_m
            .map_or("-".into(), |d| format!("{:.2} cm", d * 100.0))
    );

    println!("4/5 segmenting the test split, inference and evaluation (segmented and GT masks)");
    let segmenter = Segmenter::load(&seg_dir, device)?;
    let test = Dataset::open(&data, None, "test", None)?;
    let labels = args.out.join("seg_labels");
    let seg_report = super::seg::segment_to_label_folder(&segmenter, &test, &labels)?;
    drop(segmenter);
    println!(
        "  test mIoU {} ({:.0} ms per frame) -> {}",
        seg_report
            .miou
            .map_or("-".into(), |m| format!("{:.1} %", m * 100.0)),
        seg_report.ms_per_frame,
        labels.display()
    );
    let est = Estimator::load(&run_dir, device)?;
    let crop = preset.default_crop();
    let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.1}"));
    println!(
        "  {:<20} {:>11} {:>12} {:>9} {:>10} {:>12}  ms/image",
        "", "ADD(-S) AUC", "ADD(-S)<2cm", "ADD-S AUC", "ADD-S<2cm", "ADD(-S)<0.1d"
    );
    let mut refined = Vec::new();
    for (name, refine) in [("estimator", 0usize), ("refined", 2)] {
        for (masks_name, masks) in [
            ("segmented", MaskInput::LabelDir(labels.clone())),
            ("gt", MaskInput::Gt),
        ] {
            let out = infer_dataset(&est, test.clone(), &masks, crop, refine, &mut |_, _| {})?;
            let tag = format!("{name}_{masks_name}");
            let csv = args.out.join(format!("results_{tag}.csv"));
            cfpose_data::results::write_bop19_csv(&csv, &out.estimates)?;
            let ev = eval::evaluate(&test, &out.estimates, &csv, &EvalConfig::default())?;
            let (report, _) = write_report(&ev, &args.out.join(format!("eval_{tag}")))?;
            let s = &report.overall;
            println!(
                "  {:<20} {:>11} {:>12} {:>9} {:>10} {:>12}  {:.0}",
                format!("{name}, {masks_name} masks"),
                f(s.ad_auc),
                f(s.ad_lt_2cm),
                f(s.adi_auc),
                f(s.adi_lt_2cm),
                f(s.ad_lt_01d),
                out.mean_image_s * 1e3,
            );
            if refine > 0 && masks_name == "segmented" {
                refined = out.estimates;
            }
        }
    }
    println!("  reports: {}/eval_*/report.md", args.out.display());

    println!("5/5 overlays (refined poses from segmented masks)");
    let overlays = super::overlays::write_overlays(&test, &refined, &args.out, DEMO_OVERLAYS)?;
    for p in &overlays {
        println!("  {}", p.display());
    }
    println!(
        "done in {:.1} minutes. Curves: {}; weights: {} (with segmentation/, for `cfpose \
         predict --weights {}`)",
        started.elapsed().as_secs_f64() / 60.0,
        run_dir.join(cfpose_net::train::CURVES_FILE).display(),
        run_dir.display(),
        run_dir.display()
    );
    Ok(())
}
