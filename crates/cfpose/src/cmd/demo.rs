//! `cfpose demo`: the whole method on a fresh machine in minutes (README command one).
//!
//! Synthesises a small BOP dataset of the built-in objects (train + test), trains the
//! `small` preset with `v2` fusion on the CPU within a time budget (estimator, then
//! refiner), runs it over the test split with and without refinement, scores both, draws
//! overlays of a few test frames and prints where everything is.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use cfpose_data::Dataset;
use cfpose_data::eval::{self, EvalConfig, write_report};
use cfpose_data::synth::{self, OutputMode, SynthConfig, builtin_synth_objects};
use cfpose_net::infer::{Estimator, MaskInput, infer_dataset};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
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
/// Minutes kept back from the budget for synthesis, inference, evaluation and overlays.
pub const DEMO_RESERVE_MINUTES: f64 = 1.0;
/// Test frames drawn as overlays.
pub const DEMO_OVERLAYS: usize = 4;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder (dataset, run, results, report, overlays).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Wall-clock budget in minutes, all stages (synthesis, training, evaluation).
    #[arg(long, aliases = BUDGET_ALIASES, default_value_t = 10.0)]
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
        ..SynthConfig::default()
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
        "1/4 synthesising the built-in objects ({}x{}) -> {}",
        DEMO_SIZE.0,
        DEMO_SIZE.1,
        data.display()
    );
    synth_split(&data, "train", DEMO_TRAIN, args.seed, false)?;
    synth_split(&data, "val", DEMO_VAL, args.seed + 2_000, true)?;
    synth_split(&data, "test", DEMO_TEST, args.seed + 1_000, true)?;

    let spent = started.elapsed().as_secs_f64() / 60.0;
    let budget = args.minutes - DEMO_RESERVE_MINUTES - spent;
    let run_dir = args.out.join("run");
    println!(
        "2/4 training small/{} on {} for {:.1} minutes -> {}",
        args.fusion,
        args.runtime.device,
        budget,
        run_dir.display()
    );
    let cfg = RunConfig {
        preset: Preset::Small.as_str().into(),
        model: Preset::Small.model_config().with_fusion(args.fusion),
        train: TrainConfig {
            threads: args.runtime.threads(),
            ..TrainConfig::budget(budget, args.seed)
        },
        data: DataConfig {
            dataset: data.clone(),
            format: None,
            train_split: "train".into(),
            val_split: "val".into(),
            crop: Preset::Small.default_crop(),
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

    println!("3/4 inference and evaluation on the test split");
    let est = Estimator::load(&run_dir, device)?;
    let crop = Preset::Small.default_crop();
    let mut lines = Vec::new();
    let mut refined = Vec::new();
    for (name, refine) in [("estimator", 0usize), ("refined", 2)] {
        let ds = Dataset::open(&data, None, "test", None)?;
        let out = infer_dataset(
            &est,
            ds.clone(),
            &MaskInput::Gt,
            crop,
            refine,
            &mut |_, _| {},
        )?;
        let csv = args.out.join(format!("results_{name}.csv"));
        cfpose_data::results::write_bop19_csv(&csv, &out.estimates)?;
        let ev = eval::evaluate(&ds, &out.estimates, &csv, &EvalConfig::default())?;
        let (report, paths) = write_report(&ev, &args.out.join(format!("eval_{name}")))?;
        let s = &report.overall;
        let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.1}"));
        lines.push(format!(
            "  {name:<9} ADD-S AUC {}  ADD-S<2cm {}  ADD(-S)<0.1d {}  ({:.0} ms/image)  report {}",
            f(s.adi_auc),
            f(s.adi_lt_2cm),
            f(s.ad_lt_01d),
            out.mean_image_s * 1e3,
            paths.markdown.display()
        ));
        if refine > 0 {
            refined = out.estimates;
        }
    }
    for l in &lines {
        println!("{l}");
    }

    println!("4/4 overlays");
    let ds = Dataset::open(&data, None, "test", None)?;
    let overlays = super::overlays::write_overlays(&ds, &refined, &args.out, DEMO_OVERLAYS)?;
    for p in &overlays {
        println!("  {}", p.display());
    }
    println!(
        "done in {:.1} minutes. Curves: {}; weights: {}",
        started.elapsed().as_secs_f64() / 60.0,
        run_dir.join(cfpose_net::train::CURVES_FILE).display(),
        run_dir.display()
    );
    Ok(())
}
