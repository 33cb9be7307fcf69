//! `cfpose import-densefusion`: DenseFusion's released PyTorch checkpoints into a weights
//! folder of ours (`model.toml` + safetensors, see `cfpose_net::checkpoint`).
//!
//! ```text
//! cfpose import-densefusion --estimator pose_model.pth --refiner pose_refine_model.pth \
//!     --preset paper-ycbv --out weights/ycbv
//! ```
//!
//! With `--fusion v2` (or another correlation variant) the MMCL blocks are added with λ = 0,
//! so the imported model still computes exactly what DenseFusion computes and can be
//! fine-tuned from there.

use std::path::PathBuf;

use anyhow::{Context, bail};
use cfpose_net::checkpoint::{
    ESTIMATOR_FILE, MODEL_CARD_FILE, NetImport, REFINER_FILE, import_densefusion, paper_card,
};
use cfpose_net::model::Fusion;
use clap::{Args, ValueEnum};

use super::args::OVERWRITE_ALIAS;

/// The presets DenseFusion released weights for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PaperPreset {
    /// YCB-Video: N = 1000 points, 21 classes.
    PaperYcbv,
    /// LineMOD: N = 500 points, 13 objects.
    PaperLm,
}

impl PaperPreset {
    fn name(self) -> &'static str {
        match self {
            Self::PaperYcbv => "paper-ycbv",
            Self::PaperLm => "paper-lm",
        }
    }
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// DenseFusion's estimator checkpoint (`pose_model_*.pth`, legacy or zip `torch.save`).
    #[arg(long)]
    pub estimator: PathBuf,
    /// Its refiner checkpoint (`pose_refine_model_*.pth`); without it the model has no refiner.
    #[arg(long)]
    pub refiner: Option<PathBuf>,
    /// The architecture the checkpoints were trained with.
    #[arg(long, value_enum)]
    pub preset: PaperPreset,
    /// Fusion variant of the imported model (densefusion, intra, inter, v1, v2, v3);
    /// correlation variants start with λ = 0, i.e. as DenseFusion.
    #[arg(long, default_value = "densefusion", value_parser = parse_fusion)]
    pub fusion: Fusion,
    /// Output folder for `model.toml`, `estimator.safetensors` and `refiner.safetensors`
    /// (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace a model already in `--out`.
    #[arg(long, alias = OVERWRITE_ALIAS)]
    pub overwrite: bool,
}

fn parse_fusion(s: &str) -> Result<Fusion, String> {
    s.parse().map_err(|e: cfpose_net::NetError| e.to_string())
}

/// Imports, writes the bundle and prints what was imported.
pub fn run(args: &ImportArgs) -> anyhow::Result<()> {
    let card_path = args.out.join(MODEL_CARD_FILE);
    if card_path.exists() && !args.overwrite {
        bail!(
            "{} already holds a model ({MODEL_CARD_FILE}); pass --overwrite to replace it",
            args.out.display()
        );
    }
    let file_name = |p: &PathBuf| {
        p.file_name()
            .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
    };
    let source = match &args.refiner {
        Some(r) => format!(
            "imported from DenseFusion: {} + {}",
            file_name(&args.estimator),
            file_name(r)
        ),
        None => format!("imported from DenseFusion: {}", file_name(&args.estimator)),
    };
    let card = paper_card(args.preset.name(), args.fusion, source)
        .with_context(|| format!("model card for preset {}", args.preset.name()))?;
    let (bundle, report) = import_densefusion(&args.estimator, args.refiner.as_deref(), card)
        .with_context(|| {
            format!(
                "importing {} as {} / {}",
                args.estimator.display(),
                args.preset.name(),
                args.fusion
            )
        })?;
    bundle
        .save(&args.out)
        .with_context(|| format!("writing the model to {}", args.out.display()))?;

    print_net(
        "estimator",
        &report.estimator,
        &args.out.join(ESTIMATOR_FILE),
    );
    match &report.refiner {
        Some(r) => print_net("refiner", r, &args.out.join(REFINER_FILE)),
        None => println!("refiner: none given (the model has no refiner)"),
    }
    println!(
        "model card {}: {}, fusion {}, {} objects",
        card_path.display(),
        args.preset.name(),
        args.fusion,
        bundle.card.objects.len()
    );
    Ok(())
}

fn print_net(what: &str, r: &NetImport, out: &std::path::Path) {
    println!(
        "{what} {}: {} tensors ({} values) -> {} ({} parameters)",
        r.path.display(),
        r.tensors,
        thousands(r.file_elements),
        out.display(),
        thousands(r.parameters)
    );
    if r.stripped_data_parallel_prefix {
        println!("  stripped the DataParallel prefix `module.` from every key");
    }
    if !r.kept_at_init.is_empty() {
        println!(
            "  {} MMCL tensors not in the checkpoint kept at init (lambda = 0): {}",
            r.kept_at_init.len(),
            r.kept_at_init.join(", ")
        );
    }
}

/// `21440800` → `21,440,800`.
fn thousands(n: i64) -> String {
    let digits = n.unsigned_abs().to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    if n < 0 { format!("-{out}") } else { out }
}

#[cfg(test)]
mod tests {
    use super::thousands;

    #[test]
    fn thousands_separators() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(21_440_800), "21,440,800");
        assert_eq!(thousands(-1_234), "-1,234");
    }
}
