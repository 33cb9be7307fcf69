//! `cfpose synth`: renders a synthetic RGB-D dataset in BOP scenewise format from the
//! built-in objects or a folder of meshes (issue 3).

use std::path::PathBuf;

use super::args::{DEFAULT_SEED, OVERWRITE_ALIAS};
use anyhow::{Context, bail};
use cfpose_data::mesh::LengthUnit;
use cfpose_data::synth::realism::{YCBV_DISTANCE_M, YCBV_SIZE};
use cfpose_data::synth::{self, CameraPreset, OutputMode, Placement, SensorConfig, SynthConfig};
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

/// Camera models `--camera` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Camera {
    /// LineMOD's focal length scaled to `--size`, centred principal point, 0.5-0.9 m.
    Default,
    /// YCB-Video's camera: fx 1066.778, fy 1067.487, cx 312.9869, cy 241.3109 at 640x480,
    /// viewpoints 0.5-1.5 m.
    Ycbv,
}

/// Domain-randomisation elements `--disable` switches off (all are on by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Element {
    /// 1-3 random point or directional lights of random colour temperature, tint and
    /// strength, random ambient (off: one white light).
    Lights,
    /// Random Blinn-Phong highlights per surface (off: Lambert only).
    Specular,
    /// Procedural table, far-background and distractor textures (off: the plain table
    /// textures, a gradient background and flat-coloured distractors).
    Background,
    /// Per-frame jitter of the intrinsics, 1 % focal, 3 px principal point.
    IntrinsicsJitter,
    /// The colour camera's white balance, exposure and gamma errors.
    SensorColor,
    /// Missing depth on dark and specular surfaces.
    DepthHoles,
    /// Stable resting poses from each mesh's hull and centre of mass (off: a random box face
    /// down).
    RestingPoses,
    /// Every element above, and the dark and specular surface maps behind the depth holes:
    /// the plain look (`--plain`).
    All,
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
    /// Image size `WIDTHxHEIGHT` (default 640x480; `--camera ycbv` needs 640x480).
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// Camera model: `default` (LineMOD's focal length scaled to the width) or `ycbv`
    /// (YCB-Video's intrinsics at 640x480 and viewpoints 0.5-1.5 m away).
    #[arg(long, value_enum, default_value = "default")]
    pub camera: Camera,
    /// Camera intrinsics `fx,fy,cx,cy` in pixels, instead of the `--camera` model's.
    #[arg(long, value_parser = parse_intrinsics, conflicts_with = "camera")]
    pub intrinsics: Option<Intrinsics>,
    /// Camera distance to the scene centre, metres, `D` or `MIN-MAX` (default: the camera
    /// model's, 0.5-0.9 or 0.5-1.5 for ycbv).
    #[arg(long, value_parser = parse_distance)]
    pub distance: Option<(f64, f64)>,
    /// Switch off all domain randomisation (lights, highlights, procedural backgrounds,
    /// intrinsics jitter, sensor colour errors, depth holes, stable resting poses): the plain
    /// look, byte-identical to the generator before issue 13.
    #[arg(long)]
    pub plain: bool,
    /// Switch off some domain-randomisation elements, comma-separated (for ablations):
    /// lights, specular, background, intrinsics-jitter, sensor-color, depth-holes,
    /// resting-poses, or all.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub disable: Vec<Element>,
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

fn parse_distance(s: &str) -> Result<(f64, f64), String> {
    let err = || format!("expected D or MIN-MAX in metres (0 < MIN <= MAX), got {s:?}");
    let (a, b) = s.split_once('-').unwrap_or((s, s));
    let (a, b): (f64, f64) = (
        a.trim().parse().map_err(|_| err())?,
        b.trim().parse().map_err(|_| err())?,
    );
    if !(a.is_finite() && b.is_finite() && a > 0.0 && a <= b) {
        return Err(err());
    }
    Ok((a, b))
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

/// `cfg` with the `elements` switched off.
pub fn disable(cfg: SynthConfig, elements: &[Element]) -> SynthConfig {
    elements.iter().fold(cfg, |cfg, e| match e {
        Element::All => cfg.without_randomisation(),
        Element::Lights => SynthConfig {
            lights: None,
            ..cfg
        },
        Element::Specular => SynthConfig {
            specular: None,
            ..cfg
        },
        Element::Background => SynthConfig {
            procedural_background: false,
            ..cfg
        },
        Element::IntrinsicsJitter => SynthConfig {
            intrinsics_jitter: None,
            ..cfg
        },
        Element::SensorColor => SynthConfig {
            sensor: SensorConfig {
                white_balance: 0.0,
                exposure_jitter_ev: 0.0,
                gamma_jitter: 0.0,
                ..cfg.sensor
            },
            ..cfg
        },
        Element::DepthHoles => SynthConfig {
            sensor: SensorConfig {
                hole_dropout: 0.0,
                ..cfg.sensor
            },
            ..cfg
        },
        Element::RestingPoses => SynthConfig {
            placement: match cfg.placement {
                Placement::Resting => Placement::Table,
                other => other,
            },
            ..cfg
        },
    })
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
    let (preset, (width, height)) = match args.camera {
        Camera::Default => (CameraPreset::Default, args.size.unwrap_or((640, 480))),
        Camera::Ycbv => match args.size {
            None => (CameraPreset::Ycbv, YCBV_SIZE),
            Some(size) if size == YCBV_SIZE => (CameraPreset::Ycbv, YCBV_SIZE),
            Some((w, h)) => bail!(
                "--camera ycbv is calibrated at {}x{}; drop --size {w}x{h} or give --intrinsics",
                YCBV_SIZE.0,
                YCBV_SIZE.1
            ),
        },
    };
    let base = SynthConfig {
        width,
        height,
        ..SynthConfig::default()
    }
    .with_camera(preset);
    let distance_m = args.distance.unwrap_or(match args.camera {
        Camera::Default => base.distance_m,
        Camera::Ycbv => YCBV_DISTANCE_M,
    });
    let sensor = if args.ideal_sensor {
        SensorConfig::ideal()
    } else {
        SensorConfig::default()
    };
    let cfg = SynthConfig {
        width,
        height,
        intrinsics: args.intrinsics.unwrap_or(base.intrinsics),
        distance_m,
        scenes: args.scenes,
        frames_per_scene: args.frames,
        seed: args.seed,
        split: args.split.as_str().into(),
        objects_per_frame: args.objects_per_frame,
        distractors: args.distractors,
        placement: if args.free_floating {
            Placement::FreeFloating
        } else {
            Placement::Resting
        },
        sensor,
        ..base
    };
    let cfg = if args.plain {
        cfg.without_randomisation()
    } else {
        disable(cfg, &args.disable)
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
