//! `cfpose synth`: renders a synthetic RGB-D dataset in BOP scenewise format from the
//! built-in objects or a folder of meshes (issue 3).

use std::path::PathBuf;

use super::args::{DEFAULT_SEED, OVERWRITE_ALIAS};
use anyhow::{Context, bail};
use cfpose_data::mesh::LengthUnit;
use cfpose_data::synth::{
    self, OutputMode, Placement, SensorConfig, SynthConfig, default_intrinsics,
};
use cfpose_geom::Intrinsics;
use clap::{Args, ValueEnum};

/// Split folders `synth` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Split {
    Train,
    Test,
    Val,
}

impl Split {
    fn as_str(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Test => "test",
            Self::Val => "val",
        }
    }
}

#[derive(Debug, Args)]
pub struct SynthArgs {
    /// `builtin` for the procedural set, or a folder of `.ply`/`.obj` meshes.
    #[arg(long, default_value = "builtin")]
    pub objects: String,
    /// Length unit of the mesh files in `--objects DIR` (mm, cm, m).
    #[arg(long, default_value = "mm", value_parser = parse_unit)]
    pub unit: LengthUnit,
    /// Output dataset folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Split folder to write; `test` also writes `test_targets_bop19.json`.
    #[arg(long, value_enum, default_value = "train")]
    pub split: Split,
    /// Number of scenes (fixed object arrangements).
    #[arg(long, default_value_t = 1)]
    pub scenes: u32,
    /// Frames (viewpoints) per scene.
    #[arg(long, default_value_t = 10)]
    pub frames: u32,
    /// Random seed; the same seed gives byte-identical output.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Image size `WIDTHxHEIGHT`.
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Camera intrinsics `fx,fy,cx,cy` in pixels (default: LineMOD's focal length scaled to
    /// the width, centred principal point).
    #[arg(long, value_parser = parse_intrinsics)]
    pub intrinsics: Option<Intrinsics>,
    /// Annotated objects per scene, `N` or `MIN-MAX`.
    #[arg(long, default_value = "3-6", value_parser = parse_range)]
    pub objects_per_frame: (usize, usize),
    /// Unannotated distractor primitives per scene, `N` or `MIN-MAX`.
    #[arg(long, default_value = "1-4", value_parser = parse_range)]
    pub distractors: (usize, usize),
    /// Float objects above the table in random orientations instead of resting on it.
    #[arg(long)]
    pub free_floating: bool,
    /// A perfect sensor: no depth noise or dropout, no RGB noise or blur.
    #[arg(long)]
    pub ideal_sensor: bool,
    /// Add scenes to an existing dataset with the same objects.
    #[arg(long, conflicts_with = "overwrite")]
    pub append: bool,
    /// Replace an existing output folder.
    #[arg(long, alias = OVERWRITE_ALIAS)]
    pub overwrite: bool,
}

fn parse_unit(s: &str) -> Result<LengthUnit, String> {
    s.parse()
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let err = || format!("expected WIDTHxHEIGHT such as 640x480, got {s:?}");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(err)?;
    let w: u32 = w.trim().parse().map_err(|_| err())?;
    let h: u32 = h.trim().parse().map_err(|_| err())?;
    if w == 0 || h == 0 {
        return Err(err());
    }
    Ok((w, h))
}

fn parse_intrinsics(s: &str) -> Result<Intrinsics, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected fx,fy,cx,cy (4 numbers), got {s:?}"))?;
    let [fx, fy, cx, cy] = v[..] else {
        return Err(format!("expected fx,fy,cx,cy (4 numbers), got {s:?}"));
    };
    Intrinsics::new(fx, fy, cx, cy).map_err(|e| e.to_string())
}

fn parse_range(s: &str) -> Result<(usize, usize), String> {
    let err = || format!("expected N or MIN-MAX, got {s:?}");
    let (a, b) = s.split_once('-').unwrap_or((s, s));
    let (a, b): (usize, usize) = (
        a.trim().parse().map_err(|_| err())?,
        b.trim().parse().map_err(|_| err())?,
    );
    if a > b {
        return Err(err());
    }
    Ok((a, b))
}

/// Runs the generator with a progress bar and prints the summary.
pub fn run(args: &SynthArgs) -> anyhow::Result<()> {
    let objects = if args.objects == "builtin" {
        synth::builtin_synth_objects()
    } else {
        let dir = PathBuf::from(&args.objects);
        if !dir.is_dir() {
            bail!(
                "--objects {}: not `builtin` and not a folder of meshes",
                dir.display()
            );
        }
        synth::load_object_dir(&dir, args.unit)
            .with_context(|| format!("loading meshes from {}", dir.display()))?
    };
    let (width, height) = args.size;
    let cfg = SynthConfig {
        width,
        height,
        intrinsics: args
            .intrinsics
            .unwrap_or_else(|| default_intrinsics(width, height)),
        scenes: args.scenes,
        frames_per_scene: args.frames,
        seed: args.seed,
        split: args.split.as_str().into(),
        objects_per_frame: args.objects_per_frame,
        distractors: args.distractors,
        placement: if args.free_floating {
            Placement::FreeFloating
        } else {
            Placement::Table
        },
        sensor: if args.ideal_sensor {
            SensorConfig::ideal()
        } else {
            SensorConfig::default()
        },
        ..SynthConfig::default()
    };
    let mode = match (args.append, args.overwrite) {
        (true, _) => OutputMode::Append,
        (_, true) => OutputMode::Overwrite,
        _ => OutputMode::Create,
    };
    let total = u64::from(args.scenes) * u64::from(args.frames);
    let bar = super::progress::bar(total, "synth", "frames");
    tracing::info!(
        "synth: {} objects, {} scenes x {} frames at {width}x{height} -> {}",
        objects.len(),
        args.scenes,
        args.frames,
        args.out.display()
    );
    let result = synth::generate(&args.out, &objects, &cfg, mode, &|| bar.inc(1));
    bar.finish_and_clear();
    let s = result.with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{} frames, {} instances, mean visibility {:.3}, {:.2} s, {:.1} frames/s (scenes {}..={}) -> {}",
        s.frames,
        s.instances,
        s.mean_visib_fract,
        s.seconds,
        s.frames_per_second(),
        s.scene_ids.0,
        s.scene_ids.1,
        args.out.display()
    );
    println!("contact sheet: {}", s.contact_sheet.display());
    Ok(())
}
