//! `cfpose eval`: scores pose results against a dataset's ground truth and writes
//! `report.json`, `report.md`, `records.csv` and `accuracy_curves.png`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use cfpose_data::eval::{self, EvalConfig, Metric, write_report};
use cfpose_data::{Dataset, Estimate, results};
use cfpose_geom::metrics::AdiDirection;
use clap::{Args, ValueEnum};

use super::args::DatasetSplitArgs;

/// Layouts of a results input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ResultsFormat {
    /// BOP19 CSV: `scene_id,im_id,obj_id,score,R,t,time`, mm, row-major.
    Bop19,
    /// DenseFusion's YCB output: a folder with `NNNN.mat` (or `.txt`) per frame of the split,
    /// in frame order, one `[qw qx qy qz tx ty tz]` row per ROI of the frame's `-box.txt`.
    DensefusionYcb,
}

/// ADD-S nearest-neighbour direction on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Direction {
    /// GT -> estimate (bop_toolkit, YCB-Video toolbox).
    GtToEst,
    /// Estimate -> GT (DenseFusion's eval_linemod.py).
    EstToGt,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub data: DatasetSplitArgs,
    /// Targets file (BOP19 layout); default: the dataset's `test_targets_bop19.json` for test
    /// splits, else every annotated (image, object).
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Results to score.
    #[arg(
        long,
        required_unless_present = "gt_as_results",
        conflicts_with = "gt_as_results"
    )]
    pub results: Option<PathBuf>,
    /// Layout of `--results`.
    #[arg(long, value_enum, default_value = "bop19")]
    pub results_format: ResultsFormat,
    /// Score the ground truth itself (a sanity check: every number must be 100).
    #[arg(long)]
    pub gt_as_results: bool,
    /// Metrics to compute (repeat or comma-separate): add, adi (add-s, add-s-auc), mssd,
    /// mspd. Default: all.
    #[arg(long = "metric", value_delimiter = ',')]
    pub metrics: Vec<String>,
    /// ADD-S nearest-neighbour direction.
    #[arg(long, value_enum, default_value = "gt-to-est")]
    pub adi_direction: Direction,
    /// Output folder for the report.
    #[arg(long)]
    pub out: PathBuf,
}

fn read_densefusion_ycb(dir: &Path, dataset: &Dataset) -> anyhow::Result<Vec<Estimate>> {
    let mut out = Vec::new();
    for (i, frame) in dataset.frames.iter().enumerate() {
        let mat = dir.join(format!("{i:04}.mat"));
        let txt = dir.join(format!("{i:04}.txt"));
        let (path, rows) = if mat.exists() {
            (mat.clone(), results::read_densefusion_ycb_mat(&mat)?)
        } else if txt.exists() {
            (txt.clone(), results::read_densefusion_ycb_txt(&txt)?)
        } else {
            bail!(
                "{}: no {i:04}.mat or {i:04}.txt for frame {i} (scene {}, image {})",
                dir.display(),
                frame.scene_id,
                frame.im_id
            );
        };
        out.extend(results::densefusion_rows_to_estimates(&rows, frame, &path)?);
    }
    Ok(out)
}

/// Runs the evaluation.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let root = &args.data.source.dataset;
    let dataset = Dataset::open(
        root,
        args.data.source.format,
        &args.data.split,
        args.targets.as_deref(),
    )
    .with_context(|| format!("opening dataset {}", root.display()))?;
    tracing::info!(
        "dataset {} ({}, split {}): {} frames, {} objects, {} targets",
        dataset.root.display(),
        dataset.format.as_str(),
        dataset.split,
        dataset.frames.len(),
        dataset.objects.len(),
        dataset.targets.len()
    );
    let (estimates, results_name) = if args.gt_as_results {
        (
            eval::gt_as_results(&dataset),
            PathBuf::from("<ground truth>"),
        )
    } else {
        let path = args.results.clone().context("--results is required")?;
        let ests = match args.results_format {
            ResultsFormat::Bop19 => results::read_bop19_csv(&path)?,
            ResultsFormat::DensefusionYcb => read_densefusion_ycb(&path, &dataset)?,
        };
        (ests, path)
    };
    let metrics: BTreeSet<Metric> = if args.metrics.is_empty() {
        Metric::ALL.into_iter().collect()
    } else {
        args.metrics
            .iter()
            .map(|m| m.parse::<Metric>().map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()
            .context("--metric")?
    };
    let config = EvalConfig {
        metrics,
        adi_direction: match args.adi_direction {
            Direction::GtToEst => AdiDirection::GtToEst,
            Direction::EstToGt => AdiDirection::EstToGt,
        },
        ..EvalConfig::default()
    };
    let ev = eval::evaluate(&dataset, &estimates, &results_name, &config)
        .with_context(|| format!("evaluating {}", results_name.display()))?;
    let (report, paths) = write_report(&ev, &args.out)
        .with_context(|| format!("writing the report to {}", args.out.display()))?;
    let s = &report.overall;
    let pct = |v: Option<f64>| v.map_or_else(|| "–".into(), |x| format!("{x:.2}"));
    println!(
        "{} estimates, {} instances ({} missed) in {:.2} s",
        estimates.len(),
        s.count,
        s.missed,
        started.elapsed().as_secs_f64()
    );
    println!(
        "ALL: ADD-S AUC {}  ADD-S<2cm {}  ADD AUC {}  ADD(-S)<0.1d {}  MSSD {}  MSPD {}  (ADD-S {})",
        pct(s.adi_auc),
        pct(s.adi_lt_2cm),
        pct(s.add_auc),
        pct(s.ad_lt_01d),
        pct(s.mssd_recall),
        pct(s.mspd_recall),
        report.adi_direction
    );
    println!("report: {}", paths.json.display());
    println!("table:  {}", paths.markdown.display());
    println!("curves: {}", paths.curves_png.display());
    Ok(())
}
