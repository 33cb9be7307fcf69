//! `cfpose ablate`: the paper's Tables I–II on our data. Trains every fusion variant with
//! the same budget (or the same number of training samples), data and seeds, evaluates each
//! with and without refinement, and writes one Markdown table, a JSON file and a bar chart
//! (issue 5). With several seeds (issue 17) each variant gets its mean and spread over the
//! seeds, a 95 % bootstrap interval over seeds and test instances, and its paired difference
//! from the DenseFusion baseline with an interval and a paired test
//! (`cfpose_data::eval::bootstrap`).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use cfpose_data::Dataset;
use cfpose_data::eval::bootstrap::{self, BootstrapConfig, CompareMetric, Comparison, RunErrors};
use cfpose_data::eval::{self, EvalConfig, Report};
use cfpose_data::plot::{BarGroup, write_bar_chart};
use cfpose_net::infer::{Estimator, MaskInput, infer_dataset};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::train::{BudgetClock, DataConfig, RunConfig, TrainConfig, Trainer};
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
    /// Training budget in minutes, per run (variant and seed), on the `--budget-clock`.
    #[arg(long, aliases = BUDGET_ALIASES, required_unless_present = "epochs")]
    pub minutes: Option<f64>,
    /// What `--minutes` counts: `wall` (wall-clock) or `cpu` (each training process's CPU
    /// time, all its threads). With `cpu`, runs trained while other work shares the machine
    /// still get equal compute.
    #[arg(long, default_value = "wall")]
    pub budget_clock: BudgetClock,
    /// Keep the runs already in `--out` (same settings, checked) and train only what is
    /// missing: unfinished runs continue from their checkpoint, absent ones start. An
    /// ablation stopped part-way (or run over several sessions) then completes.
    #[arg(long)]
    pub resume: bool,
    /// Equal-samples mode: every run trains this many epochs of the training split, so every
    /// variant sees the same number of samples whatever its speed (the schedule is then
    /// measured in epochs; `--minutes`, when given too, only caps each run).
    #[arg(long)]
    pub epochs: Option<usize>,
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
    /// Random seed, the same for every variant (the first of `--seeds`).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Seeds per variant: a count `N` (seeds `--seed`, `--seed`+1, ...) or a list `1,5,9`.
    /// Each seed sets the data order, the initialisation and the augmentation.
    #[arg(long, default_value = "1", value_parser = parse_seeds)]
    pub seeds: SeedsArg,
    /// Bootstrap replicates of the intervals.
    #[arg(long, default_value_t = BootstrapConfig::default().replicates)]
    pub replicates: usize,
    /// A TOML file of TrainConfig fields shared by every variant.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Variants trained at once, each in its own `cfpose train` process with one libtorch
    /// thread (so every variant sees the same conditions; 1 = one after another in this
    /// process, with the libtorch default threads).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
}

/// `--seeds`: how many, or which.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SeedsArg {
    Count(usize),
    List(Vec<u64>),
}

impl SeedsArg {
    /// The seeds, starting at `first` for a count.
    pub fn seeds(&self, first: u64) -> Vec<u64> {
        match self {
            Self::Count(n) => (0..*n as u64).map(|i| first + i).collect(),
            Self::List(l) => l.clone(),
        }
    }
}

fn parse_seeds(s: &str) -> Result<SeedsArg, String> {
    let err = || format!("expected a count N or a list of seeds such as 1,5,9, got {s:?}");
    if s.contains(',') {
        let l: Vec<u64> = s
            .split(',')
            .map(|x| x.trim().parse())
            .collect::<Result<_, _>>()
            .map_err(|_| err())?;
        let mut sorted = l.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != l.len() {
            return Err(format!("--seeds {s:?}: a seed is listed twice"));
        }
        Ok(SeedsArg::List(l))
    } else {
        match s.trim().parse::<usize>() {
            Ok(n) if n > 0 => Ok(SeedsArg::Count(n)),
            _ => Err(err()),
        }
    }
}

/// The scores of one (variant, refinement) cell, first seed.
struct Cell {
    fusion: Fusion,
    refined: bool,
    report: Report,
}

/// The training run of one variant with one seed.
#[derive(Debug, Clone)]
struct RunSpec {
    fusion: Fusion,
    seed: u64,
    dir: PathBuf,
}

pub fn run(args: &AblateArgs) -> anyhow::Result<()> {
    let device = args.runtime.device.to_device()?;
    let fusions = if args.fusions.is_empty() {
        Fusion::ALL.to_vec()
    } else {
        args.fusions.clone()
    };
    let seeds = args.seeds.seeds(args.seed);
    let mut train = match &args.config {
        Some(p) => super::train::read_train_config(p)?,
        None => match (args.minutes, args.epochs) {
            (Some(m), None) => TrainConfig::budget(m, args.seed),
            // Equal samples: the budget recipe's schedule, measured in epochs.
            (_, Some(e)) => TrainConfig {
                epochs: e,
                budget_minutes: None,
                ..TrainConfig::budget(1.0, args.seed)
            },
            (None, None) => anyhow::bail!("give --minutes or --epochs"),
        },
    };
    train.budget_minutes = args.minutes;
    train.budget_clock = args.budget_clock;
    if let Some(e) = args.epochs {
        train.epochs = e;
    }
    if let Some(t) = args.runtime.threads {
        train.threads = t;
    }
    let budget_text = match (args.epochs, args.minutes) {
        (Some(e), Some(m)) => format!(
            "{e} epochs (at most {m:.1} {}min)",
            if args.budget_clock == BudgetClock::Cpu {
                "CPU "
            } else {
                ""
            }
        ),
        (Some(e), None) => format!("{e} epochs"),
        (None, Some(m)) => match args.budget_clock {
            BudgetClock::Wall => format!("{m:.1} min"),
            BudgetClock::Cpu => format!("{m:.1} CPU min"),
        },
        (None, None) => String::new(),
    };
    let preset = Preset::from(args.preset);
    let crop = preset.default_crop();
    let test = Dataset::open(&args.data.dataset, args.data.format, &args.test_split, None)
        .with_context(|| format!("opening the {} split", args.test_split))?;
    if args.jobs > 1 {
        train.threads = 1;
    }
    let run_cfg = |spec: &RunSpec| -> anyhow::Result<RunConfig> {
        Ok(RunConfig {
            preset: preset.as_str().into(),
            // num_objects is set by the trainer from the training split.
            model: preset.model_config().with_fusion(spec.fusion),
            train: TrainConfig {
                seed: spec.seed,
                ..train.clone()
            },
            data: DataConfig {
                dataset: args.data.dataset.clone(),
                format: args.data.format,
                train_split: args.train_split.clone(),
                val_split: args.val_split.clone().unwrap_or(args.test_split.clone()),
                crop,
                replace_background: false,
                segment_masks: 0.0,
            },
        })
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // One seed keeps the old layout (OUT/<variant>); several get OUT/<variant>/seed<S>.
    let specs: Vec<RunSpec> = fusions
        .iter()
        .flat_map(|&fusion| seeds.iter().map(move |&seed| (fusion, seed)))
        .map(|(fusion, seed)| RunSpec {
            fusion,
            seed,
            dir: if seeds.len() == 1 {
                args.out.join(fusion.name())
            } else {
                args.out.join(fusion.name()).join(format!("seed{seed}"))
            },
        })
        .collect();
    let label = |spec: &RunSpec| format!("{} seed {}", spec.fusion, spec.seed);
    // The runs to train, each with whether it continues a started one; with --resume, runs
    // already trained are kept and not listed.
    let mut todo: Vec<(&RunSpec, bool)> = Vec::new();
    for spec in &specs {
        let status = Trainer::status(&spec.dir)
            .with_context(|| format!("reading the run in {}", spec.dir.display()))?;
        let Some(status) = status else {
            todo.push((spec, false));
            continue;
        };
        if !args.resume {
            anyhow::bail!(
                "{} already holds a run; pass --resume to keep the runs of --out and train only \
                 what is missing, or choose another --out",
                spec.dir.display()
            );
        }
        let want = run_cfg(spec)?;
        if let Some(field) = resume_mismatch(&status.config, &want) {
            anyhow::bail!(
                "--resume: {} was started with another {field} than this ablation's; remove \
                 it or choose another --out",
                spec.dir.display()
            );
        }
        if status.finished {
            println!(
                "{}: already trained, kept ({})",
                label(spec),
                spec.dir.display()
            );
        } else if status.resumable {
            todo.push((spec, true));
        } else {
            // Stopped before its first checkpoint: nothing in it to continue or to keep.
            println!(
                "{}: no checkpoint yet in {}, starting it again",
                label(spec),
                spec.dir.display()
            );
            std::fs::remove_dir_all(&spec.dir)
                .with_context(|| format!("clearing {}", spec.dir.display()))?;
            todo.push((spec, false));
        }
    }
    for chunk in todo.chunks(args.jobs.max(1)) {
        if args.jobs <= 1 {
            let (spec, resume) = chunk[0];
            println!(
                "{}: {} {budget_text} -> {}",
                label(spec),
                if resume { "resuming" } else { "training" },
                spec.dir.display()
            );
            let mut t = if resume {
                Trainer::resume(&spec.dir, device)?
            } else {
                Trainer::create(&spec.dir, run_cfg(spec)?, device)?
            };
            t.run(&mut super::train::Bars::default())?;
            continue;
        }
        let mut children = Vec::new();
        for &(spec, resume) in chunk {
            let stem = format!("{}.seed{}", spec.fusion.name(), spec.seed);
            let log = args.out.join(format!("{stem}.train.log"));
            println!(
                "{}: {} {budget_text} -> {} (log {})",
                label(spec),
                if resume { "resuming" } else { "training" },
                spec.dir.display(),
                log.display()
            );
            let mut cmd = std::process::Command::new(std::env::current_exe()?);
            cmd.args([
                "--log",
                "warn",
                "train",
                "--device",
                &args.runtime.device.to_string(),
            ]);
            let file = if resume {
                cmd.arg("--resume");
                std::fs::OpenOptions::new()
                    .append(true)
                    .create(true)
                    .open(&log)
            } else {
                let cfg_path = args.out.join(format!("{stem}.config.toml"));
                cfpose_data::io::write_atomic(&cfg_path, run_cfg(spec)?.to_toml()?.as_bytes())?;
                cmd.arg("--run-config").arg(&cfg_path);
                std::fs::File::create(&log)
            }
            .with_context(|| format!("opening {}", log.display()))?;
            let child = cmd
                .arg("--out")
                .arg(&spec.dir)
                .stdout(file.try_clone()?)
                .stderr(file)
                .spawn()
                .context("starting a `cfpose train` process")?;
            children.push((label(spec), log, child));
        }
        for (what, log, mut child) in children {
            let status = child.wait()?;
            if !status.success() {
                anyhow::bail!("training {what} failed ({status}); see {}", log.display());
            }
        }
    }
    let mut cells = Vec::new();
    // errors[refined][variant][seed]
    let mut errors: [Vec<Vec<RunErrors>>; 2] = [
        vec![Vec::new(); fusions.len()],
        vec![Vec::new(); fusions.len()],
    ];
    for spec in &specs {
        let v = fusions.iter().position(|&f| f == spec.fusion).unwrap_or(0);
        let est = Estimator::load(&spec.dir, device)?;
        for (r, refine) in [0, ABLATE_REFINE_ITERATIONS].into_iter().enumerate() {
            let out = infer_dataset(
                &est,
                test.clone(),
                &MaskInput::Gt,
                crop,
                refine,
                &mut |_, _| {},
            )?;
            let csv = spec.dir.join(if refine > 0 {
                "results_refined.csv"
            } else {
                "results.csv"
            });
            cfpose_data::results::write_bop19_csv(&csv, &out.estimates)?;
            let ev = eval::evaluate(&test, &out.estimates, &csv, &EvalConfig::default())?;
            let (report, _) = eval::write_report(
                &ev,
                &spec
                    .dir
                    .join(if refine > 0 { "eval_refined" } else { "eval" }),
            )?;
            errors[r][v].push(RunErrors::from_evaluation(&ev));
            if spec.seed == seeds[0] {
                cells.push(Cell {
                    fusion: spec.fusion,
                    refined: refine > 0,
                    report,
                });
            }
        }
    }
    let names: Vec<String> = fusions.iter().map(|f| f.to_string()).collect();
    let baseline = fusions
        .iter()
        .position(|&f| f == Fusion::DenseFusion)
        .unwrap_or(0);
    let boot = BootstrapConfig {
        replicates: args.replicates,
        seed: args.seed,
        ..BootstrapConfig::default()
    };
    let comparisons: Vec<Comparison> = errors
        .iter()
        .map(|e| bootstrap::compare(&names, e, baseline, &boot))
        .collect::<Result<_, _>>()
        .context("comparing the variants")?;
    let json = serde_json::json!({
        "budget": budget_text,
        "seeds": seeds,
        "test_split": args.test_split,
        "estimator": comparisons[0],
        "refined": comparisons[1],
    });
    let json_path = args.out.join("ablation.json");
    cfpose_data::io::write_atomic(&json_path, serde_json::to_string_pretty(&json)?.as_bytes())?;
    let mut md = stats_table(&comparisons, &budget_text);
    md.push('\n');
    md.push_str(&format!(
        "Per object, seed {} only:\n\n{}",
        seeds[0],
        table(&cells, &test)
    ));
    let md_path = args.out.join("ablation.md");
    cfpose_data::io::write_atomic(&md_path, md.as_bytes())?;
    let chart = args.out.join("ablation.png");
    let chart_metrics = [
        CompareMetric::AdAuc,
        CompareMetric::AdiAuc,
        CompareMetric::AdiLt2cm,
        CompareMetric::AdLt01d,
    ];
    let categories: Vec<String> = chart_metrics
        .iter()
        .map(|m| m.label().to_string())
        .collect();
    let refined = &comparisons[1];
    let groups: Vec<BarGroup> = refined
        .variants
        .iter()
        .enumerate()
        .map(|(v, name)| BarGroup {
            name: format!("{name} +ref"),
            values: chart_metrics
                .iter()
                .map(|m| refined.stats[v][m].mean)
                .collect(),
            intervals: Some(
                chart_metrics
                    .iter()
                    .map(|m| {
                        let i = refined.stats[v][m].interval;
                        (i.lo, i.hi)
                    })
                    .collect(),
            ),
        })
        .collect();
    write_bar_chart(
        &chart,
        &format!(
            "fusion variants, {budget_text}, {} seed(s), refined, 95 % intervals",
            seeds.len()
        ),
        "percent",
        &categories,
        &groups,
        100.0,
    )?;
    println!("{md}");
    println!(
        "table: {}\njson: {}\nchart: {}",
        md_path.display(),
        json_path.display(),
        chart.display()
    );
    Ok(())
}

/// The first setting in which a stored run differs from the run this ablation would start
/// (`None` when it may be kept or continued). Threads and data workers are left out: they
/// change the speed, not what is trained.
fn resume_mismatch(stored: &RunConfig, want: &RunConfig) -> Option<&'static str> {
    let speed_free = |t: &TrainConfig| TrainConfig {
        threads: 0,
        workers: 0,
        ..t.clone()
    };
    if stored.preset != want.preset {
        Some("preset")
    } else if stored.model.fusion != want.model.fusion {
        Some("fusion")
    } else if speed_free(&stored.train) != speed_free(&want.train) {
        Some("training schedule (budget, clock, epochs, lr, seed, ...)")
    } else if stored.data != want.data {
        Some("dataset or split")
    } else {
        None
    }
}

/// Mean ± sd over seeds with the 95 % interval per variant, then the paired differences
/// from the baseline, for the estimator and the refined poses.
fn stats_table(comparisons: &[Comparison], budget: &str) -> String {
    let f = |v: f64| {
        if v.is_finite() {
            format!("{v:.1}")
        } else {
            "–".into()
        }
    };
    let mut md = String::new();
    let Some(c0) = comparisons.first() else {
        return md;
    };
    let _ = writeln!(
        md,
        "{} variants, {} seed(s) each, {budget} per run, {} test instances; intervals: {:.0} % \
         bootstrap ({} replicates) over seeds and test instances, paired across variants.\n",
        c0.variants.len(),
        c0.seeds,
        c0.instances,
        c0.config.level * 100.0,
        c0.config.replicates
    );
    for (c, what) in comparisons.iter().zip(["estimator", "refined"]) {
        let _ = writeln!(md, "**{what}**: mean ± sd over seeds [95 % interval]\n");
        let mut head = "| variant |".to_string();
        let mut rule = "| --- |".to_string();
        for m in CompareMetric::ALL {
            let _ = write!(head, " {} |", m.label());
            rule.push_str(" ---: |");
        }
        let _ = writeln!(md, "{head}\n{rule}");
        for (v, name) in c.variants.iter().enumerate() {
            let mut row = format!("| {name} |");
            for m in CompareMetric::ALL {
                let s = &c.stats[v][&m];
                let _ = write!(
                    row,
                    " {} ± {} [{}, {}] |",
                    f(s.mean),
                    f(s.sd),
                    f(s.interval.lo),
                    f(s.interval.hi)
                );
            }
            let _ = writeln!(md, "{row}");
        }
        let base = &c.variants[c.baseline];
        let _ = writeln!(
            md,
            "\n**{what}**: difference from {base} in points [95 % interval], p of the paired \
             sign-flip test; ✓ = better with 95 % confidence, ✗ = worse\n"
        );
        let _ = writeln!(md, "{head}\n{rule}");
        for (v, name) in c.variants.iter().enumerate() {
            if v == c.baseline {
                continue;
            }
            let mut row = format!("| {name} |");
            for m in CompareMetric::ALL {
                let d = &c.diffs[v][&m];
                let mark = if d.diff.lo > 0.0 {
                    " ✓"
                } else if d.diff.hi < 0.0 {
                    " ✗"
                } else {
                    ""
                };
                let _ = write!(
                    row,
                    " {:+.1} [{}, {}] p={:.3}{mark} |",
                    d.diff.value,
                    f(d.diff.lo),
                    f(d.diff.hi),
                    d.p_value
                );
            }
            let _ = writeln!(md, "{row}");
        }
        md.push('\n');
    }
    md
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
