//! `cfpose infer`: runs trained weights over a dataset split and writes BOP19 results
//! (issue 5); `cfpose eval` scores them.

use std::path::PathBuf;

use super::args::{DatasetSplitArgs, IcpArgs, RuntimeArgs};
use anyhow::Context;
use cfpose_data::sample::CropMode;
use cfpose_net::engine::Precision;
use cfpose_net::infer::{EstimateOptions, Estimator, infer_dataset};
use cfpose_net::mask_source::MaskSource;
use clap::Args;

pub use cfpose_net::infer::DEFAULT_REFINE_ITERATIONS;

#[derive(Debug, Args)]
pub struct InferArgs {
    #[command(flatten)]
    pub data: DatasetSplitArgs,
    /// A run directory (its `best/` is used when present) or a weights folder.
    #[arg(long)]
    pub weights: PathBuf,
    /// `gt` (the dataset's masks) or a folder of label PNGs `SSSSSS/IIIIII.png` whose pixel
    /// values are object ids.
    #[arg(long, default_value = "gt", value_parser = super::parse_masks)]
    pub masks: MaskSource,
    /// Refiner iterations (0 = estimator only).
    #[arg(long, default_value_t = DEFAULT_REFINE_ITERATIONS)]
    pub refine: usize,
    /// Hypotheses the estimator's pose averages: the most confident ones, weighted by
    /// confidence (1 = the reference's single best).
    #[arg(long, default_value_t = cfpose_net::infer::DEFAULT_VOTES)]
    pub votes: usize,
    #[command(flatten)]
    pub icp: IcpArgs,
    /// Crop mode (`reference` or `resize:S`); default: the run's training crop, or
    /// `reference` for imported weights.
    #[arg(long, value_parser = super::train::parse_crop)]
    pub crop: Option<CropMode>,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// `f32`, or `mixed` (CUDA autocast, f16 convolutions and products).
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
    /// Output BOP19 CSV.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: &InferArgs) -> anyhow::Result<()> {
    let device = args.runtime.apply()?;
    let est = Estimator::load(&args.weights, device)
        .with_context(|| format!("loading weights from {}", args.weights.display()))?
        .with_precision(args.precision)?
        .with_options(EstimateOptions {
            votes: args.votes,
            icp: args.icp.config()?,
            turns: args.icp.turns_config()?,
            ..EstimateOptions::default()
        });
    args.icp.warn_if_unusable(&est, &args.weights);
    let crop = match args.crop {
        Some(c) => c,
        None => est.trained_crop,
    };
    let masks = args.masks.dataset_input().context("--masks")?;
    let (root, split) = (&args.data.source.dataset, &args.data.split);
    let dataset = cfpose_data::Dataset::open(root, args.data.source.format, split, None)
        .with_context(|| format!("opening {} split {split}", root.display()))?;
    let bar = super::progress::bar(dataset.frames.len() as u64, "infer", "frames");
    let out = infer_dataset(&est, dataset, &masks, crop, args.refine, &mut |k, _| {
        bar.set_position(k as u64);
    })?;
    bar.finish_and_clear();
    cfpose_data::results::write_bop19_csv(&args.out, &out.estimates)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{} estimates over {} frames ({} objects lost: no valid pixel on their mask), {:.1} ms \
         per image, refine {} -> {}",
        out.estimates.len(),
        out.frames,
        out.lost.len(),
        out.mean_image_s * 1e3,
        if est.has_refiner() { args.refine } else { 0 },
        args.out.display()
    );
    Ok(())
}
