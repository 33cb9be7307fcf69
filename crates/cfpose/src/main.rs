//! `cfpose`: 6D object pose estimation from RGB-D images with Correlation Fusion.
//!
//! Subcommands are added as the project grows (DESIGN.md); each lives in `cmd/`.

mod cmd;

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

/// 6D object pose estimation from RGB-D images (Correlation Fusion, ICPR 2020).
#[derive(Debug, Parser)]
#[command(name = "cfpose", version, about, long_about = None)]
struct Cli {
    /// Log filter (`error`, `warn`, `info`, `debug`, `trace`, or a tracing filter); RUST_LOG
    /// overrides it.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train every fusion variant with the same budget and compare them (the paper's
    /// Tables I–II on your data).
    Ablate(cmd::ablate::AblateArgs),
    /// Per-stage time per image (segmentation, estimator, refiner; mean and p95) and the
    /// gain of batching a frame's objects.
    Bench(cmd::bench::BenchArgs),
    /// The whole method in minutes: synthesise the built-in objects, train small/v2 on the
    /// CPU, evaluate with and without refinement, draw overlays.
    Demo(cmd::demo::DemoArgs),
    /// Score pose results against a dataset's ground truth (ADD, ADD-S, AUC, <2 cm,
    /// ADD(-S)<0.1d, BOP MSSD/MSPD).
    Eval(cmd::eval::EvalArgs),
    /// Score a segmentation network on a dataset split: per-class IoU, mIoU, pixel accuracy.
    EvalSeg(cmd::seg::EvalSegArgs),
    /// Convert DenseFusion's released PyTorch checkpoints (.pth) into a cfpose weights folder.
    ImportDensefusion(cmd::import::ImportArgs),
    /// The paper's grasp experiment (Table IV) in simulation: settled objects, rendered
    /// frames, estimated poses, antipodal grasps, a two-finger gripper (rapier3d).
    Grasp(cmd::grasp::GraspArgs),
    /// Run trained weights over a dataset split and write BOP19 results.
    Infer(cmd::infer::InferArgs),
    /// Show what the linked libtorch provides (threads, CUDA devices).
    Info,
    /// Build a BOP models/ folder (mm PLYs, textures, models_info.json, names.json) from
    /// textured meshes of real objects.
    Models(cmd::models::ModelsArgs),
    /// Poses from camera frames: one RGB-D pair or a folder; writes poses.json, a BOP19 CSV
    /// and overlays.
    Predict(cmd::predict::PredictArgs),
    /// Render a synthetic RGB-D dataset (BOP format) from built-in objects or meshes.
    Synth(cmd::synth::SynthArgs),
    /// Train the estimator, then the refiner, on a dataset.
    Train(cmd::train::TrainArgs),
    /// Train the segmentation network (SegNet) on a dataset's ground-truth masks.
    TrainSeg(cmd::seg::TrainSegArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let filter = EnvFilter::try_from_default_env()
        .or_else(|_| EnvFilter::try_new(&cli.log))
        .unwrap_or_else(|_| EnvFilter::new("info"));
    // Colour only on a terminal, so logs written to files stay plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Ablate(args) => cmd::ablate::run(&args),
        Command::Bench(args) => cmd::bench::run(&args),
        Command::Demo(args) => cmd::demo::run(&args),
        Command::Eval(args) => cmd::eval::run(&args),
        Command::EvalSeg(args) => cmd::seg::eval(&args),
        Command::Grasp(args) => cmd::grasp::run(&args),
        Command::ImportDensefusion(args) => cmd::import::run(&args),
        Command::Infer(args) => cmd::infer::run(&args),
        Command::Info => cmd::info::run(),
        Command::Models(args) => cmd::models::run(&args),
        Command::Predict(args) => cmd::predict::run(&args),
        Command::Synth(args) => cmd::synth::run(&args),
        Command::Train(args) => cmd::train::run(&args),
        Command::TrainSeg(args) => cmd::seg::train(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line, skipping a cause whose text the message already
/// holds (library errors print their source inline).
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Command {
        match Cli::try_parse_from([&["cfpose"], args].concat()) {
            Ok(cli) => cli.command,
            Err(e) => panic!("{args:?}: {e}"),
        }
    }

    #[test]
    fn old_overwrite_spelling_still_parses() {
        let import = ["import-densefusion", "--estimator", "e.pth"];
        let rest = ["--preset", "paper-lm", "--out", "w"];
        for flag in ["--overwrite", "--force"] {
            match parse(&[&import[..], &rest[..], &[flag]].concat()) {
                Command::ImportDensefusion(a) => assert!(a.overwrite, "{flag}"),
                c => panic!("{c:?}"),
            }
        }
        match parse(&["synth", "--out", "d", "--force"]) {
            Command::Synth(a) => assert!(a.overwrite),
            c => panic!("{c:?}"),
        }
    }

    #[test]
    fn old_budget_spellings_still_parse() {
        for flag in ["--minutes", "--budget-minutes", "--budget"] {
            match parse(&["train", "--dataset", "d", "--out", "r", flag, "2.5"]) {
                Command::Train(a) => assert_eq!(a.minutes, Some(2.5), "{flag}"),
                c => panic!("{c:?}"),
            }
            match parse(&["train-seg", "--dataset", "d", "--out", "r", flag, "3"]) {
                Command::TrainSeg(a) => assert_eq!(a.minutes, Some(3.0), "{flag}"),
                c => panic!("{c:?}"),
            }
            match parse(&["ablate", "--dataset", "d", flag, "7"]) {
                Command::Ablate(a) => assert_eq!(a.minutes, Some(7.0), "{flag}"),
                c => panic!("{c:?}"),
            }
        }
    }

    #[test]
    fn old_spellings_are_hidden_from_help() {
        use clap::CommandFactory;
        let mut cmd = Cli::command();
        let help = |cmd: &mut clap::Command, name: &str| {
            let sub = cmd.find_subcommand_mut(name).map(|c| c.render_long_help());
            sub.map(|h| h.to_string()).unwrap_or_default()
        };
        let train = help(&mut cmd, "train");
        // `--budget-clock` is a flag of its own; the old spellings of `--minutes` are not shown.
        let words: Vec<&str> = train
            .split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
            .collect();
        assert!(
            train.contains("--minutes")
                && train.contains("--budget-clock")
                && !words.contains(&"--budget")
                && !words.contains(&"--budget-minutes"),
            "{train}"
        );
        let import = help(&mut cmd, "import-densefusion");
        assert!(
            import.contains("--overwrite") && !import.contains("--force"),
            "{import}"
        );
    }

    #[test]
    fn cli_is_well_formed() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
