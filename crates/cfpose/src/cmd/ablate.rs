//! `cfpose ablate`: the paper's Tables I–II on our data. Trains every fusion variant with
//! the same budget, seed and data, evaluates each with and without refinement, and writes
//! one Markdown table and a bar chart (issue 5).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use cfpose_data::Dataset;
use cfpose_data::eval::{self, EvalConfig, Report};
use cfpose_data::plot::{BarGroup, write_bar_chart};
use cfpose_net::infer::{Estimator, MaskInput, infer_dataset};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::train::{DataConfig, RunConfig, TrainConfig, Trainer};
use clap::Args;

use super::args::{BUDGET_ALIASES, DEFAULT_SEED, DatasetArgs, PresetArg, RuntimeArgs};

/// Refiner iterations of the "refined" columns.
pub const ABLATE_REFINE_ITERATIONS: usize = 2;

#[derive(Debug, Args)]
pub struct AblateArgs {
    // The dataset, with a training split and a test split.
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Model preset (architecture and crop).
    #[arg(long, value_enum, default_value = "small")]
    pub preset: PresetArg,
    /// Wall-clock training budget in minutes, per variant.
    #[arg(long, aliases = BUDGET_ALIASES)]
    pub minutes: f64,
    /// Variants to compare (default: all six).
    #[arg(long, value_delimiter = ',')]
    pub fusions: Vec<Fusion>,
    /// Output folder: one run per variant, results, `ablation.md`, `ablation.png`.
    #[arg(long, default_value = "runs/ablation")]
    pub out: PathBuf,
    #[arg(long, default_value = "train")]
    pub train_split: String,
    #[arg(long, default_value = "test")]
    pub test_split: String,
    /// Split validated after each epoch (model selection, schedule); the test split when
    /// omitted (then the scores of the test split are not held out from model selection).
    #[arg(long)]
    pub val_split: Option<String>,
    // --threads: libtorch threads of each variant's training when --jobs is 1 (more jobs
    // train with one thread each).
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Random seed, the same for every variant.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// A TOML file of TrainConfig fields shared by every variant.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Variants trained at once, each in its own `cfpose train` process with one libtorch
    /// thread (so every variant sees the same conditions; 1 = one after another in this
    /// process, with the libtorch default threads).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
}

/// The scores of one (variant, refinement) cell.
struct Cell {
    fusion: Fusion,
    refined: bool,
    report: Report,
}

pub fn run(args: &AblateArgs) -> anyhow::Result<()> {
    let device = args.runtime.device.to_device()?;
    let fusions = if args.fusions.is_empty() {
        Fusion::ALL.to_vec()
    } else {
        args.fusions.clone()
    };
    let mut train = match &args.config {
        Some(p) => super::train::read_train_config(p)?,
        None => TrainConfig::budget(args.minutes, args.seed),
    };
    train.budget_minutes = Some(args.minutes);
    train.seed = args.seed;
    if let Some(t) = args.runtime.threads {
        train.threads = t;
    }
    let preset = Preset::from(args.preset);
    let crop = preset.default_crop();
    let test = Dataset::open(&args.data.dataset, args.data.format, &args.test_split, None)
        .with_context(|| format!("opening the {} split", args.test_split))?;
    if args.jobs > 1 {
        train.threads = 1;
    }
    let run_cfg = |fusion: Fusion| -> anyhow::Result<RunConfig> {
        Ok(RunConfig {
            preset: preset.as_str().into(),
            // num_objects is set by the trainer from the training split.
            model: preset.model_config().with_fusion(fusion),
            train: train.clone(),
            data: DataConfig {
                dataset: args.data.dataset.clone(),
                format: args.data.format,
                train_split: args.train_split.clone(),
                val_split: args.val_split.clone().unwrap_or(args.test_split.clone()),
                crop,
                replace_background: false,
            },
        })
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    for chunk in fusions.chunks(args.jobs.max(1)) {
        if args.jobs <= 1 {
            let fusion = chunk[0];
            let run_dir = args.out.join(fusion.name());
            println!(
                "{fusion}: training {:.1} min -> {}",
                args.minutes,
                run_dir.display()
            );
            let mut t = Trainer::create(&run_dir, run_cfg(fusion)?, device)?;
            t.run(&mut super::train::Bars::default())?;
            continue;
        }
        let mut children = Vec::new();
        for &fusion in chunk {
            let run_dir = args.out.join(fusion.name());
            let cfg_path = args.out.join(format!("{}.config.toml", fusion.name()));
            cfpose_data::io::write_atomic(&cfg_path, run_cfg(fusion)?.to_toml()?.as_bytes())?;
            let log = args.out.join(format!("{}.train.log", fusion.name()));
            println!(
                "{fusion}: training {:.1} min -> {} (log {})",
                args.minutes,
                run_dir.display(),
                log.display()
            );
            let file = std::fs::File::create(&log)
                .with_context(|| format!("creating {}", log.display()))?;
            let child = std::process::Command::new(std::env::current_exe()?)
                .args([
                    "--log",
                    "warn",
                    "train",
                    "--device",
                    &args.runtime.device.to_string(),
                ])
                .arg("--run-config")
                .arg(&cfg_path)
                .arg("--out")
                .arg(&run_dir)
                .stdout(file.try_clone()?)
                .stderr(file)
                .spawn()
                .context("starting a `cfpose train` process")?;
            children.push((fusion, log, child));
        }
        for (fusion, log, mut child) in children {
            let status = child.wait()?;
            if !status.success() {
                anyhow::bail!("training {fusion} failed ({status}); see {}", log.display());
            }
        }
    }
    let mut cells = Vec::new();
    for &fusion in &fusions {
        let run_dir = args.out.join(fusion.name());
        let est = Estimator::load(&run_dir, device)?;
        for refine in [0, ABLATE_REFINE_ITERATIONS] {
            let out = infer_dataset(
                &est,
                test.clone(),
                &MaskInput::Gt,
                crop,
                refine,
                &mut |_, _| {},
            )?;
            let csv = run_dir.join(if refine > 0 {
                "results_refined.csv"
            } else {
                "results.csv"
            });
            cfpose_data::results::write_bop19_csv(&csv, &out.estimates)?;
            let ev = eval::evaluate(&test, &out.estimates, &csv, &EvalConfig::default())?;
            let (report, _) = eval::write_report(
                &ev,
                &run_dir.join(if refine > 0 { "eval_refined" } else { "eval" }),
            )?;
            cells.push(Cell {
                fusion,
                refined: refine > 0,
                report,
            });
        }
    }
    let md = table(&cells, &test);
    let md_path = args.out.join("ablation.md");
    cfpose_data::io::write_atomic(&md_path, md.as_bytes())?;
    let chart = args.out.join("ablation.png");
    let categories: Vec<String> = ["ADD-S AUC", "ADD-S<2cm", "ADD(-S)<0.1d"]
        .iter()
        .map(|s| (*s).to_string())
        .collect();
    let groups: Vec<BarGroup> = cells
        .iter()
        .filter(|c| c.refined)
        .map(|c| {
            let s = &c.report.overall;
            BarGroup {
                name: format!("{} +ref", c.fusion),
                values: [s.adi_auc, s.adi_lt_2cm, s.ad_lt_01d]
                    .iter()
                    .map(|v| v.unwrap_or(f64::NAN))
                    .collect(),
            }
        })
        .collect();
    write_bar_chart(
        &chart,
        &format!("fusion variants, {} min each, refined", args.minutes),
        "percent",
        &categories,
        &groups,
        100.0,
    )?;
    println!("{md}");
    println!("table: {}\nchart: {}", md_path.display(), chart.display());
    Ok(())
}

/// Rows = objects + ALL; columns = variant × (estimator, refined) × metric.
fn table(cells: &[Cell], test: &Dataset) -> String {
    let f = |v: Option<f64>| v.map_or("–".into(), |x| format!("{x:.1}"));
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Each cell: ADD-S AUC / ADD-S<2cm / ADD(-S)<0.1d (percent), estimator only and with {ABLATE_REFINE_ITERATIONS} refiner iterations.\n"
    );
    let mut head = "| object |".to_string();
    let mut rule = "| --- |".to_string();
    for c in cells {
        let _ = write!(
            head,
            " {}{} |",
            c.fusion,
            if c.refined { " +ref" } else { "" }
        );
        rule.push_str(" ---: |");
    }
    let _ = writeln!(md, "{head}\n{rule}");
    for (id, info) in &test.objects {
        let mut row = format!("| {} ({id}) |", info.name);
        for c in cells {
            let cell = c.report.objects.get(id).map_or("–".into(), |s| {
                format!(
                    "{} / {} / {}",
                    f(s.adi_auc),
                    f(s.adi_lt_2cm),
                    f(s.ad_lt_01d)
                )
            });
            let _ = write!(row, " {cell} |");
        }
        let _ = writeln!(md, "{row}");
    }
    let mut row = "| **ALL** |".to_string();
    for c in cells {
        let s = &c.report.overall;
        let _ = write!(
            row,
            " **{} / {} / {}** |",
            f(s.adi_auc),
            f(s.adi_lt_2cm),
            f(s.ad_lt_01d)
        );
    }
    let _ = writeln!(md, "{row}");
    md
}
