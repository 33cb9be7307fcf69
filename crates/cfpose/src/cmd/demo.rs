//! `cfpose demo`: the whole method on a fresh machine in minutes (README command one).
//!
//! The whole pipeline from a raw frame: synthesises a small BOP dataset of the built-in
//! objects (train, val, test), trains the segmentation network (`segments`: depth segments
//! named by a crop classifier) and the pose network
//! (`small` preset, `v2` fusion: estimator, then refiner) on the CPU within one time budget,
//! segments the test frames, estimates poses from the segmented masks and, beside them, from
//! the GT masks, with and without refinement, refined then fitted to the depth (ICP), and
//! with the turn hypotheses checked against depth and colour after the ICP, scores all eight (the paper's YCB-Video metrics first), draws overlays of a few test frames and prints where everything is. The run folder
//! holds the segmentation weights in `segmentation/`, so `cfpose predict --weights RUN` works
//! on a raw RGB-D frame as it is.
//!
//! `--objects ycbv` is the sim-to-real recipe (issue 13): the same pipeline on renders of the
//! 21 textured YCB-Video meshes at the YCB-Video camera (640×480), trained from meshes alone,
//! then scored on the synthetic test split and on real YCB-Video frames (`--real`, GT from
//! `meta.mat`), each with GT and with segmented masks, with overlays of the real frames.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use cfpose_data::Dataset;
use cfpose_data::eval::{self, EvalConfig, Stats, write_report};
use cfpose_data::mesh::LengthUnit;
use cfpose_data::model_set::{ModelSetConfig, SymmetryFit, UnitChoice, build_model_set};
use cfpose_data::sample::CropMode;
use cfpose_data::synth::{self, CameraPreset, OutputMode, SynthConfig, builtin_synth_objects};
use cfpose_geom::icp::IcpConfig;
use cfpose_geom::turns::TurnConfig;
use cfpose_net::infer::{Estimator, MaskInput, SegmentChecks, infer_dataset};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::seg::preset::SegPreset;
use cfpose_net::seg::{SegDataConfig, SegRunConfig, SegTrainConfig, SegTrainer, Segmenter};
use cfpose_net::train::{DataConfig, RunConfig, TrainConfig, Trainer};
use clap::{Args, ValueEnum};

use super::args::{BUDGET_ALIASES, DEFAULT_SEED, GrowArgs, OVERWRITE_ALIAS, RuntimeArgs};
use super::synth::{Element, disable};

/// Image size of the demo's frames (small images render and load fast; the crops are
/// resized to 80×80 anyway).
pub const DEMO_SIZE: (u32, u32) = (320, 240);
/// Training scenes × frames, test scenes × frames. 1,200 training frames as 600 arrangements
/// seen twice: arrangements of objects, distractors and occluders are what the networks
/// generalise from (300 × 2 instead of 60 × 10 in session 18, 600 × 2 in session 26; each
/// costs seconds of rendering, while the training minutes stay the same; BENCHMARKS.md).
pub const DEMO_TRAIN: (u32, u32) = (600, 2);
pub const DEMO_TEST: (u32, u32) = (8, 5);
/// Validation scenes × frames (model selection and the schedule look at these, never at
/// the test split).
pub const DEMO_VAL: (u32, u32) = (4, 5);
/// Minutes kept back from the budget for segmenting the test split, inference (eight passes),
/// evaluation and overlays.
pub const DEMO_RESERVE_MINUTES: f64 = 1.5;
/// The share of the training minutes the segmentation network gets (the pose network the
/// rest): about 3 minutes, in which the segment classifier runs about 40 epochs of the
/// demo's frames and its validation mIoU flattens after about 25 (BENCHMARKS.md), while the
/// estimator still improves at 9 minutes. Not yet a measured optimum.
pub const DEMO_SEG_SHARE: f64 = 0.3;
/// The share of the pose network's training items that learn from the mask depth
/// segmentation keeps of their object rather than the GT mask.
pub const DEMO_SEGMENT_MASKS: f64 = 0.0;
/// The demo's default budget in minutes (README's first command).
pub const DEMO_MINUTES: f64 = 12.0;
/// Test frames drawn as overlays.
pub const DEMO_OVERLAYS: usize = 4;
/// The YCB-Video recipe's training scenes per budget minute (10 frames each), and the
/// bounds: 30 minutes render 1,200 frames (about a minute), 120 minutes 4,000.
pub const YCBV_SCENES_PER_MINUTE: f64 = 4.0;
pub const YCBV_TRAIN_SCENES: (u32, u32) = (60, 400);
/// The YCB-Video recipe's test and validation scenes × frames.
pub const YCBV_TEST: (u32, u32) = (8, 5);
pub const YCBV_VAL: (u32, u32) = (4, 5);

/// The objects the demo trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum DemoObjects {
    /// The built-in procedural objects at 320×240.
    #[default]
    Builtin,
    /// The 21 textured YCB-Video meshes (`--meshes`) at the YCB-Video camera, scored on the
    /// real frames of `--real` too.
    Ycbv,
}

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
    /// Score an existing demo folder again (steps 4 and 5: segmentation, poses, evaluation
    /// and overlays with this version) from its data and weights, without synthesising or
    /// training; with `--objects ycbv` the real frames (`--real`) are scored too.
    #[arg(long, conflicts_with = "overwrite")]
    pub rescore: bool,
    /// Random seed (data, training).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// What to train on: the built-in objects, or the textured YCB-Video meshes (the
    /// sim-to-real recipe, evaluated on real frames too).
    #[arg(long, value_enum, default_value_t = DemoObjects::default())]
    pub objects: DemoObjects,
    /// `--objects ycbv`: the folder of textured meshes, one sub-folder per YCB-Video class
    /// (`textured.obj` + MTL + texture) with `to_ycbv_frame.txt` beside them.
    #[arg(long, default_value = "../shared/data/ycb_textured")]
    pub meshes: PathBuf,
    /// `--objects ycbv`: real YCB-Video frames (YCB-Video layout) to evaluate on; skipped with
    /// a note when the folder does not exist.
    #[arg(long, default_value = "../shared/data/ycbv_sample")]
    pub real: PathBuf,
    /// The share of the training minutes the segmentation network gets (the pose network
    /// the rest), in (0, 1).
    #[arg(long, default_value_t = DEMO_SEG_SHARE)]
    pub seg_share: f64,
    /// Probability that a pose training item's mask is what depth segmentation keeps of
    /// its object instead of the GT mask (`cfpose train --segment-masks`), in [0, 1].
    #[arg(long, default_value_t = DEMO_SEGMENT_MASKS)]
    pub segment_masks: f64,
    /// `--objects ycbv`: domain-randomisation elements to switch off in the training and
    /// validation splits, comma-separated (`cfpose synth --disable`): lights, specular,
    /// background, intrinsics-jitter, sensor-color, depth-holes, resting-poses, or all. The
    /// synthetic test split keeps every element, so runs that differ only here are scored on
    /// the same frames (the sim-to-real ablation of issue 13).
    #[arg(long, value_enum, value_delimiter = ',', conflicts_with = "rescore")]
    pub disable: Vec<Element>,
    #[command(flatten)]
    pub grow: GrowArgs,
}

/// What one demo synthesises: objects, the look and camera, and split sizes.
struct Recipe {
    objects: Vec<synth::SynthObject>,
    /// Image size, camera, viewpoints and realism of the test split (scenes, frames, split
    /// and seed are set per split).
    synth: SynthConfig,
    /// Elements switched off in the training and validation splits (`--disable`).
    disable: Vec<Element>,
    train: (u32, u32),
    val: (u32, u32),
    test: (u32, u32),
    /// Real frames to score too.
    real: Option<PathBuf>,
}

impl Recipe {
    fn new(args: &DemoArgs) -> anyhow::Result<Self> {
        match args.objects {
            DemoObjects::Builtin => {
                // The plain look (issue 13's randomisation off): the demo's documented
                // figures were measured on it, and its test split is synthetic too.
                let synth = SynthConfig {
                    width: DEMO_SIZE.0,
                    height: DEMO_SIZE.1,
                    intrinsics: synth::default_intrinsics(DEMO_SIZE.0, DEMO_SIZE.1),
                    ..SynthConfig::plain()
                };
                Ok(Self {
                    objects: builtin_synth_objects(),
                    synth,
                    disable: Vec::new(),
                    train: DEMO_TRAIN,
                    val: DEMO_VAL,
                    test: DEMO_TEST,
                    real: None,
                })
            }
            DemoObjects::Ycbv => {
                let objects = ycbv_objects(&args.meshes, &args.out)?;
                let scenes = (args.minutes * YCBV_SCENES_PER_MINUTE).round() as u32;
                let real = real_frames(args);
                // Every sim-to-real element on, at the YCB-Video camera (640×480,
                // 0.5–1.5 m, jittered intrinsics).
                let synth = SynthConfig::default().with_camera(CameraPreset::Ycbv);
                Ok(Self {
                    objects,
                    synth,
                    disable: args.disable.clone(),
                    train: (scenes.clamp(YCBV_TRAIN_SCENES.0, YCBV_TRAIN_SCENES.1), 10),
                    val: YCBV_VAL,
                    test: YCBV_TEST,
                    real,
                })
            }
        }
    }
}

fn synth_split(
    recipe: &Recipe,
    out: &Path,
    split: &str,
    (scenes, frames): (u32, u32),
    seed: u64,
    append: bool,
) -> anyhow::Result<()> {
    // The test split keeps every element, so runs that differ only in `--disable` are
    // scored on the same frames.
    let look = if split == "test" {
        recipe.synth.clone()
    } else {
        disable(recipe.synth.clone(), &recipe.disable)
    };
    let cfg = SynthConfig {
        scenes,
        frames_per_scene: frames,
        split: split.into(),
        seed,
        ..look
    };
    let mode = if append {
        OutputMode::Append
    } else {
        OutputMode::Create
    };
    let s = synth::generate(out, &recipe.objects, &cfg, mode, &|| {})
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
    if !(args.seg_share > 0.0 && args.seg_share < 1.0) {
        bail!(
            "--seg-share {}: must lie strictly between 0 and 1 (both networks train)",
            args.seg_share
        );
    }
    if !(0.0..=1.0).contains(&args.segment_masks) {
        bail!(
            "--segment-masks {}: a probability, must lie in [0, 1]",
            args.segment_masks
        );
    }
    args.grow.tolerance_m()?;
    if !args.disable.is_empty() && args.objects != DemoObjects::Ycbv {
        bail!(
            "--disable: the built-in demo already renders the plain look; the elements are \
             switched off only with --objects ycbv"
        );
    }
    let dirs = DemoDirs::new(&args.out);
    if args.rescore {
        for p in [&dirs.data, &dirs.run, &dirs.seg] {
            if !p.is_dir() {
                bail!(
                    "--rescore: {} is not a directory (run the demo into {} first)",
                    p.display(),
                    args.out.display()
                );
            }
        }
        let device = args.runtime.apply()?;
        // The folder's data and weights as they are: no model set is built.
        return score_demo(args, &dirs, real_frames(args).as_deref(), device, started);
    }
    // Before anything is written into the folder (the YCB-Video recipe builds its model set
    // there).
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
    let recipe = Recipe::new(args)?;
    train_demo(args, &recipe, &dirs, device, started)?;
    score_demo(args, &dirs, recipe.real.as_deref(), device, started)
}

/// Where a demo folder keeps its data, its pose weights and its segmentation weights.
struct DemoDirs {
    data: PathBuf,
    run: PathBuf,
    seg: PathBuf,
}

impl DemoDirs {
    fn new(out: &Path) -> Self {
        let run = out.join("run");
        Self {
            data: out.join("data"),
            seg: run.join(super::predict::DEFAULT_SEG_DIR),
            run,
        }
    }
}

/// The pose preset the demo trains and scores.
const DEMO_PRESET: Preset = Preset::Small;

/// The real frames the YCB-Video recipe also scores (`--real`), when the folder is there.
fn real_frames(args: &DemoArgs) -> Option<PathBuf> {
    if args.objects != DemoObjects::Ycbv {
        return None;
    }
    if args.real.is_dir() {
        Some(args.real.clone())
    } else {
        println!(
            "note: {} not found; no evaluation on real frames",
            args.real.display()
        );
        None
    }
}

/// Steps 1-3 of the demo: the data, the segmentation network and the pose network.
fn train_demo(
    args: &DemoArgs,
    recipe: &Recipe,
    dirs: &DemoDirs,
    device: cfpose_net::Device,
    started: Instant,
) -> anyhow::Result<()> {
    let DemoDirs {
        data,
        run: run_dir,
        seg: seg_dir,
    } = dirs;
    let preset = DEMO_PRESET;
    println!(
        "1/5 synthesising {} objects ({}) at {}x{} -> {}",
        recipe.objects.len(),
        match args.objects {
            DemoObjects::Builtin => "built-in",
            DemoObjects::Ycbv => "textured YCB-Video meshes",
        },
        recipe.synth.width,
        recipe.synth.height,
        data.display()
    );
    if !args.disable.is_empty() {
        let names: Vec<_> = args
            .disable
            .iter()
            .filter_map(|e| e.to_possible_value())
            .map(|v| v.get_name().to_string())
            .collect();
        println!(
            "  switched off in the training and validation splits: {} (the test split keeps \
             every element)",
            names.join(", ")
        );
    }
    synth_split(recipe, data, "train", recipe.train, args.seed, false)?;
    synth_split(recipe, data, "val", recipe.val, args.seed + 2_000, true)?;
    synth_split(recipe, data, "test", recipe.test, args.seed + 1_000, true)?;

    let spent = started.elapsed().as_secs_f64() / 60.0;
    let training = args.minutes - DEMO_RESERVE_MINUTES - spent;
    let seg_minutes = training * args.seg_share;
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
    let mut seg_trainer = SegTrainer::create(seg_dir, seg_cfg, device)?;
    let s = seg_trainer.run(&mut super::seg::Bars::default())?;
    drop(seg_trainer);
    println!(
        "  {} epochs, kept epoch {} (validation mIoU {})",
        s.epochs,
        s.best_epoch.map_or("-".into(), |e| (e + 1).to_string()),
        s.best_miou
            .map_or("-".into(), |m| format!("{:.1} %", m * 100.0))
    );

    let spent = started.elapsed().as_secs_f64() / 60.0;
    let budget = args.minutes - DEMO_RESERVE_MINUTES - spent;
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
            segment_masks: args.segment_masks,
        },
    };
    let mut trainer = Trainer::create(run_dir, cfg, device)?;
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

    Ok(())
}

/// Steps 4 and 5 of the demo: segmentation, poses and their evaluation, and overlays.
fn score_demo(
    args: &DemoArgs,
    dirs: &DemoDirs,
    real: Option<&Path>,
    device: cfpose_net::Device,
    started: Instant,
) -> anyhow::Result<()> {
    let DemoDirs {
        data,
        run: run_dir,
        seg: seg_dir,
    } = dirs;
    let preset = DEMO_PRESET;
    println!("4/5 segmenting the test split, inference and evaluation (segmented and GT masks)");
    let segmenter = Segmenter::load(seg_dir, device)?;
    let mut est = Estimator::load(run_dir, device)?;
    est.options.grow_masks = args.grow.tolerance_m()?;
    let crop = preset.default_crop();
    let test = Dataset::open(data, None, "test", None)?;
    let refined = score_split(&segmenter, &mut est, crop, &test, &args.out, "")?;
    let real = match real {
        Some(root) => {
            let real = Dataset::open(root, None, "test", None)
                .with_context(|| format!("opening the real frames in {}", root.display()))?;
            println!(
                "  real frames: {} ({} frames, {} objects annotated)",
                root.display(),
                real.frames.len(),
                real.frames.iter().map(|f| f.instances.len()).sum::<usize>()
            );
            let out = args.out.join("real");
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let refined = score_split(&segmenter, &mut est, crop, &real, &out, "real ")?;
            Some((real, refined, out))
        }
        None => None,
    };
    drop(segmenter);
    println!("  reports: {}/**/eval_*/report.md", args.out.display());

    println!("5/5 overlays (refined poses)");
    let mut overlays =
        super::overlays::write_overlays(&test, &refined.segmented, &args.out, DEMO_OVERLAYS)?;
    if let Some((real, refined, out)) = &real {
        // Every real frame, from segmented masks and (in gt_masks/) from GT masks: a frame
        // the segmenter found nothing in still shows the estimator's poses.
        for (poses, dir) in [
            (&refined.segmented, out.clone()),
            (&refined.gt, out.join("gt_masks")),
        ] {
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            overlays.extend(super::overlays::write_overlays(
                real,
                poses,
                &dir,
                real.frames.len(),
            )?);
        }
    }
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

/// The 21 textured YCB-Video meshes of `meshes` (one folder per class, `to_ycbv_frame.txt`
/// beside them) as a BOP model set in `out/models` (checked and repaired, moved into the
/// YCB-Video model frame, ids in the YCB-Video class order, BOP's symmetric objects), loaded
/// for synthesis.
fn ycbv_objects(meshes: &Path, out: &Path) -> anyhow::Result<Vec<synth::SynthObject>> {
    if !meshes.is_dir() {
        bail!(
            "--meshes {}: not a folder; --objects ycbv needs the textured YCB-Video meshes \
             (one folder per class with textured.obj, and to_ycbv_frame.txt)",
            meshes.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let ids = out.join("ycbv_classes.txt");
    let mut classes = cfpose_data::dataset::ycbv::YCBV_CLASSES.join("\n");
    classes.push('\n');
    cfpose_data::io::write_atomic(&ids, classes.as_bytes())?;
    let transforms = meshes.join("to_ycbv_frame.txt");
    let cfg = ModelSetConfig {
        source: meshes.to_path_buf(),
        transforms: transforms.is_file().then_some(transforms),
        ids: Some(ids),
        unit: UnitChoice::Auto,
        symmetric_obj_ids: None,
        overwrite: false,
    };
    let models = out.join("models");
    let summary = build_model_set(&cfg, &models)
        .with_context(|| format!("building the YCB-Video model set from {}", meshes.display()))?;
    println!(
        "0/5 model set: {} objects from {} ({} textured, {} symmetric) -> {}",
        summary.models.len(),
        meshes.display(),
        summary.models.iter().filter(|m| m.textured).count(),
        summary
            .models
            .iter()
            .filter(|m| m.symmetry != SymmetryFit::None)
            .count(),
        models.display()
    );
    synth::load_object_dir(&models, LengthUnit::Millimetre)
        .with_context(|| format!("loading the model set {}", models.display()))
}

/// Refined poses of one split, from segmented and from GT masks.
#[derive(Debug, Default)]
struct Refined {
    segmented: Vec<cfpose_data::Estimate>,
    gt: Vec<cfpose_data::Estimate>,
}

/// Segments `dataset` into `out/seg_labels`, infers from the segmented and from the GT masks,
/// with and without refinement, and refined with the depth ICP after it (`refined_icp`), then
/// with the turn hypotheses too (`refined_turns`),
/// writes `out/results_*.csv` and `out/eval_*/`, prints the paper's metrics first (rows
/// prefixed with `what`) and the per-object table of the refined poses, and returns the
/// refined poses (the networks' own, without ICP).
fn score_split(
    segmenter: &Segmenter,
    est: &mut Estimator,
    crop: CropMode,
    dataset: &Dataset,
    out: &Path,
    what: &str,
) -> anyhow::Result<Refined> {
    let labels = out.join("seg_labels");
    // One object per class and frame: of an object's separate segments, the one whose pose
    // fits the depth and colours best (the full pipeline's poses: ICP and turns).
    est.options.icp = Some(IcpConfig::default());
    est.options.turns = Some(TurnConfig::default());
    // Then each object grown by its fit into what the depth segmentation cut off it.
    let checks = std::cell::Cell::new(SegmentChecks::default());
    let post = |f: &cfpose_data::FrameInfo,
                im: &cfpose_data::RgbdFrame,
                l,
                runner_up: Option<&cfpose_data::masks::LabelMap>| {
        let (l, c) = est.check_segments(im, &f.intrinsics, l, runner_up)?;
        let sum = checks.get();
        checks.set(SegmentChecks {
            cleared: sum.cleared + c.cleared,
            renamed: sum.renamed + c.renamed,
            grown: sum.grown + c.grown,
        });
        Ok(l)
    };
    let seg_report = super::seg::segment_split(segmenter, dataset, Some(&labels), Some(&post))?;
    let pct = |m: Option<f64>| m.map_or("-".into(), |m| format!("{:.1} %", m * 100.0));
    println!(
        "  {what}test mIoU {} ({:.0} ms per frame; the network alone {}, {} duplicate segments \
         cleared and {} renamed by their fit, {} pixels grown by it) -> {}",
        pct(seg_report.miou),
        seg_report.ms_per_frame,
        pct(seg_report.network_miou),
        checks.get().cleared,
        checks.get().renamed,
        checks.get().grown,
        labels.display()
    );
    let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.1}"));
    println!(
        "  {:<40} {:>11} {:>12} {:>9} {:>10} {:>12}  ms/image",
        "", "ADD(-S) AUC", "ADD(-S)<2cm", "ADD-S AUC", "ADD-S<2cm", "ADD(-S)<0.1d"
    );
    let mut refined = Refined::default();
    let mut per_object = Vec::new();
    for (name, label, refine, icp, turns) in [
        ("estimator", "estimator", 0usize, false, false),
        ("refined", "refined", 2, false, false),
        ("refined_icp", "refined + ICP", 2, true, false),
        ("refined_turns", "refined + ICP + turns", 2, true, true),
    ] {
        est.options.icp = icp.then(IcpConfig::default);
        est.options.turns = turns.then(TurnConfig::default);
        for (masks_name, masks) in [
            ("segmented", MaskInput::LabelDir(labels.clone())),
            ("gt", MaskInput::Gt),
        ] {
            let inferred =
                infer_dataset(est, dataset.clone(), &masks, crop, refine, &mut |_, _| {})?;
            let tag = format!("{name}_{masks_name}");
            let csv = out.join(format!("results_{tag}.csv"));
            cfpose_data::results::write_bop19_csv(&csv, &inferred.estimates)?;
            let ev = eval::evaluate(dataset, &inferred.estimates, &csv, &EvalConfig::default())?;
            let (report, _) = write_report(&ev, &out.join(format!("eval_{tag}")))?;
            let s = &report.overall;
            println!(
                "  {:<40} {:>11} {:>12} {:>9} {:>10} {:>12}  {:.0}",
                format!("{what}{label}, {masks_name} masks"),
                f(s.ad_auc),
                f(s.ad_lt_2cm),
                f(s.adi_auc),
                f(s.adi_lt_2cm),
                f(s.ad_lt_01d),
                inferred.mean_image_s * 1e3,
            );
            if refine > 0 && !icp {
                per_object.push((masks_name, report));
                if masks_name == "segmented" {
                    refined.segmented = inferred.estimates;
                } else {
                    refined.gt = inferred.estimates;
                }
            }
        }
    }
    if !what.is_empty() {
        // The per-object table, for the few real frames (refined poses): the mean errors, as
        // an AUC over one or two instances says little.
        println!(
            "  {what}per object (refined): mean ADD(-S) / ADD-S in cm, ADD-S<2cm %; segmented | GT masks"
        );
        let Some((_, gt)) = per_object.iter().find(|(m, _)| *m == "gt") else {
            return Ok(refined);
        };
        let seg = per_object
            .iter()
            .find(|(m, _)| *m == "segmented")
            .map(|(_, r)| r);
        let cm = |v: Option<f64>| v.map_or("-".into(), |x| format!("{:.1}", x * 100.0));
        for (id, g) in &gt.objects {
            let (name, symmetric) = gt
                .object_names
                .get(id)
                .map_or(("", false), |(n, s)| (n.as_str(), *s));
            let cell = |s: Option<&Stats>| {
                s.map_or("-".to_string(), |s| {
                    let ad = if symmetric {
                        s.adi_mean_m
                    } else {
                        s.add_mean_m
                    };
                    format!("{} / {} / {}", cm(ad), cm(s.adi_mean_m), f(s.adi_lt_2cm))
                })
            };
            println!(
                "    {id:>3} {name:<24} n={:<2} {:>20} | {}",
                g.count,
                cell(seg.and_then(|r| r.objects.get(id))),
                cell(Some(g))
            );
        }
    }
    Ok(refined)
}
