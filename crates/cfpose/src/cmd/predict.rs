//! `cfpose predict`: poses from camera frames (issue 6) — one RGB-D pair with its camera
//! file, or a folder (a dataset in BOP / YCB-Video / LineMOD layout, or plain
//! `NAME.png` + `NAME_depth.png` pairs). Writes `poses.json`, a BOP19 CSV and overlays.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cfpose_data::frame_io::{self, CameraFile, DEFAULT_DEPTH_SCALE_MM};
use cfpose_data::masks::InstanceSplit;
use cfpose_data::overlay::{OverlayObject, OverlayStyle, write_overlay};
use cfpose_data::poses_file::{POSES_UNITS, PosesFile};
use cfpose_data::{DatasetFormat, Estimate, FrameInfo, RgbdFrame};
use cfpose_geom::Intrinsics;
use cfpose_net::infer::{
    DEFAULT_MIN_FRACTION_OF_LARGEST, DEFAULT_MIN_MASK_PIXELS, EstimateOptions, Estimator,
    FramePoses,
};
use cfpose_net::mask_source::{FrameRef, MaskSource};
use clap::Args;

use super::args::{GrowArgs, IcpArgs, RuntimeArgs, SegPostArgs};

/// File names in the output folder.
pub use cfpose_data::poses_file::POSES_JSON;
pub const RESULTS_CSV: &str = "results.csv";
pub const OVERLAY_PNG: &str = "overlay.png";
pub const OVERLAY_DIR: &str = "overlays";
/// Where `predict` looks for segmentation weights inside the weights folder.
pub use cfpose_net::infer::DEFAULT_SEG_DIR;

#[derive(Debug, Args)]
pub struct PredictArgs {
    /// A run directory (its `best/` is used when present) or a weights folder.
    #[arg(long)]
    pub weights: PathBuf,
    /// RGB image of a single frame (with --depth and --camera).
    #[arg(long, conflicts_with = "frames", requires = "depth")]
    pub rgb: Option<PathBuf>,
    /// 16-bit depth PNG of the single frame.
    #[arg(long, requires = "rgb")]
    pub depth: Option<PathBuf>,
    /// Camera file: BOP `camera.json` (fx, fy, cx, cy[, width, height, depth_scale]) or an
    /// object with a row-major `cam_K`. Needed for single frames and plain pairs.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// A folder of frames: a dataset root (BOP, YCB-Video, LineMOD; with --split) or plain
    /// `NAME.png` + `NAME_depth.png` pairs (with --camera).
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Split of a dataset folder.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Layout of a dataset folder (`bop`, `ycbv`, `linemod`); detected when omitted.
    #[arg(long)]
    pub format: Option<DatasetFormat>,
    /// Millimetres per raw depth unit. Default: the camera file's / dataset's `depth_scale`,
    /// else BOP's 1.0.
    #[arg(long)]
    pub depth_scale: Option<f64>,
    /// Where the object masks come from: `seg` (the segmentation network), `gt` (a dataset's
    /// own masks: BOP mask_visib, YCB-Video labels), a label PNG (pixel = object id; a
    /// folder of them in folder mode: `SSSSSS/IIIIII.png` or `NAME.png`), or a boxes JSON
    /// (`[{"obj_id": N, "bbox": [x, y, w, h]}]`, segmented inside each box by the network).
    #[arg(long, default_value = "seg", value_parser = super::parse_masks)]
    pub masks: MaskSource,
    /// Segmentation weights (`cfpose train-seg --out`); default: `WEIGHTS/segmentation`.
    #[arg(long)]
    pub seg: Option<PathBuf>,
    #[command(flatten)]
    pub seg_post: SegPostArgs,
    #[command(flatten)]
    pub grow: GrowArgs,
    /// Only these object ids (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub objects: Vec<u32>,
    /// Refiner iterations (0 = estimator only).
    #[arg(long, default_value_t = super::infer::DEFAULT_REFINE_ITERATIONS)]
    pub refine: usize,
    #[command(flatten)]
    pub icp: IcpArgs,
    /// Masks with fewer pixels are dropped as noise.
    #[arg(long, default_value_t = DEFAULT_MIN_MASK_PIXELS)]
    pub min_mask_pixels: usize,
    /// How a label PNG becomes instances: `class` (one per object id, `mask = label == id`,
    /// the YCB-Video convention) or `components` (one per connected component of ≥
    /// --min-mask-pixels). The segmentation network's own output is split into
    /// components (with --min-fraction), one kept per object unless --every-component.
    #[arg(long, default_value_t = InstanceSplit::Class)]
    pub instances: InstanceSplit,
    /// With `seg`: components under this fraction of the object's largest one are dropped
    /// as fragments (0 keeps every component).
    #[arg(long, default_value_t = DEFAULT_MIN_FRACTION_OF_LARGEST)]
    pub min_fraction: f64,
    /// With `seg`: keep every component the network gives an object as an instance of its
    /// own. By default an object has one instance per frame (the YCB-Video convention, as
    /// for label PNGs): of several separate components, each is estimated and fitted to the
    /// depth (ICP), and only the one whose pose explains its depth and colours best stays.
    #[arg(long)]
    pub every_component: bool,
    /// Do not draw overlays.
    #[arg(long)]
    pub no_overlay: bool,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Output folder (`poses.json`, `results.csv`, `overlay.png` or `overlays/`).
    #[arg(long)]
    pub out: PathBuf,
}

/// One frame to predict.
struct Job {
    /// File stem of its overlay.
    name: String,
    scene_id: u32,
    im_id: u32,
    rgb: PathBuf,
    depth: PathBuf,
    intrinsics: Intrinsics,
    depth_scale_mm: f64,
    expected_size: Option<(u32, u32)>,
    /// The dataset's annotations, for `--masks gt`.
    info: Option<FrameInfo>,
}

pub fn run(args: &PredictArgs) -> anyhow::Result<()> {
    let device = args.runtime.apply()?;
    let folder_mode = args.frames.is_some();
    if !folder_mode && args.rgb.is_none() {
        bail!("give a frame (--rgb, --depth, --camera) or a folder of frames (--frames)");
    }
    let masks = &args.masks;
    masks.check_frames(folder_mode).context("--masks")?;
    let mut est = Estimator::load(&args.weights, device)
        .with_context(|| format!("loading weights from {}", args.weights.display()))?
        .with_options(EstimateOptions {
            refine: args.refine,
            objects: (!args.objects.is_empty()).then(|| args.objects.clone()),
            min_mask_pixels: args.min_mask_pixels,
            min_fraction_of_largest: args.min_fraction,
            icp: args.icp.config()?,
            turns: args.icp.turns_config()?,
            one_per_object: !args.every_component,
            grow_masks: args.grow.tolerance_m()?,
            ..EstimateOptions::default()
        });
    args.icp.warn_if_unusable(&est, &args.weights);
    for id in &args.objects {
        if est.object_name(*id).is_none() {
            bail!(
                "--objects: object id {id} is not one these weights know (they know {:?})",
                est.obj_ids()
            );
        }
    }
    if masks.needs_segmenter() {
        let dir = args
            .seg
            .clone()
            .unwrap_or_else(|| args.weights.join(DEFAULT_SEG_DIR));
        est = est.with_segmenter_from(&dir).with_context(|| {
            format!(
                "loading segmentation weights from {} (train them with `cfpose train-seg`, \
                     pass --seg DIR, or give masks with --masks)",
                dir.display()
            )
        })?;
        est.segmenter = est.segmenter.map(|s| args.seg_post.apply(s));
    }
    let jobs = jobs(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut frames_json = Vec::new();
    let mut estimates = Vec::new();
    for job in &jobs {
        let frame =
            frame_io::load_rgbd(&job.rgb, &job.depth, job.depth_scale_mm, job.expected_size)?;
        let at = FrameRef {
            scene_id: job.scene_id,
            im_id: job.im_id,
            name: &job.name,
            info: job.info.as_ref(),
        };
        let masks_started = std::time::Instant::now();
        let instance_masks = masks
            .instances(&est, &frame, at, args.instances, args.min_mask_pixels)
            .with_context(|| format!("masks of {}", job.rgb.display()))?;
        let masks_s = masks_started.elapsed().as_secs_f64();
        let mut out = est
            .estimate_frame(&frame, &job.intrinsics, instance_masks.as_deref())
            .with_context(|| format!("estimating poses in {}", job.rgb.display()))?;
        if masks.needs_segmenter() && instance_masks.is_some() {
            // Boxes: the network segmented inside them before the estimator saw the masks.
            out.timings.segmentation_s += masks_s;
            out.timings.total_s += masks_s;
        }
        for l in &out.lost {
            tracing::warn!(frame = %job.name, obj_id = l.obj_id, reason = %l.reason, "object lost");
        }
        for p in &out.poses {
            estimates.push(Estimate {
                scene_id: job.scene_id,
                im_id: job.im_id,
                obj_id: p.obj_id,
                score: p.score(),
                pose: p.pose,
                time_s: out.timings.total_s,
            });
        }
        if !args.no_overlay {
            let path = if folder_mode {
                args.out.join(OVERLAY_DIR).join(format!("{}.png", job.name))
            } else {
                args.out.join(OVERLAY_PNG)
            };
            draw(&est, &frame, &job.intrinsics, &out, &path)?;
        }
        println!(
            "{}: {} objects{} in {:.0} ms",
            job.name,
            out.poses.len(),
            if out.lost.is_empty() {
                String::new()
            } else {
                format!(" ({} lost)", out.lost.len())
            },
            out.timings.total_s * 1e3
        );
        frames_json.push(out.record(job.name.clone(), job.scene_id, job.im_id, job.rgb.clone()));
    }
    let poses = PosesFile {
        weights: args.weights.clone(),
        units: POSES_UNITS.into(),
        frames: frames_json,
    };
    let pj = args.out.join(POSES_JSON);
    poses.write(&pj)?;
    let csv = args.out.join(RESULTS_CSV);
    cfpose_data::results::write_bop19_csv(&csv, &estimates)?;
    println!(
        "{} frames, {} poses -> {}, {}",
        jobs.len(),
        estimates.len(),
        pj.display(),
        csv.display()
    );
    Ok(())
}

/// The frames of the arguments, in order.
fn jobs(args: &PredictArgs) -> anyhow::Result<Vec<Job>> {
    let camera = args
        .camera
        .as_deref()
        .map(frame_io::read_camera)
        .transpose()?;
    if let (Some(rgb), Some(depth)) = (&args.rgb, &args.depth) {
        let Some(cam) = camera else {
            bail!("--camera is needed with --rgb/--depth (a camera.json with fx, fy, cx, cy)");
        };
        return Ok(vec![pair_job(args, &cam, 0, rgb.clone(), depth.clone())]);
    }
    let Some(dir) = &args.frames else {
        bail!("give --rgb/--depth/--camera or --frames");
    };
    if !dir.is_dir() {
        bail!("--frames {}: not a folder", dir.display());
    }
    // A dataset folder when one of the readers recognises it.
    if let Ok(ds) = cfpose_data::Dataset::open(dir, args.format, &args.split, None) {
        return Ok(ds
            .frames
            .into_iter()
            .filter_map(|f| {
                let depth = f.depth_path.clone()?;
                Some(Job {
                    name: format!("{:06}_{:06}", f.scene_id, f.im_id),
                    scene_id: f.scene_id,
                    im_id: f.im_id,
                    rgb: f.rgb_path.clone(),
                    depth,
                    intrinsics: f.intrinsics,
                    depth_scale_mm: args.depth_scale.unwrap_or(f.depth_scale_mm),
                    expected_size: Some((f.width, f.height)),
                    info: Some(f),
                })
            })
            .collect());
    }
    if args.format.is_some() {
        // The user said it is a dataset: show the reader's error.
        cfpose_data::Dataset::open(dir, args.format, &args.split, None)?;
    }
    let Some(cam) = camera else {
        bail!(
            "{}: not a dataset folder, so it is read as NAME.png + NAME_depth.png pairs, which \
             need --camera",
            dir.display()
        );
    };
    let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            (n.ends_with(".png") || n.ends_with(".jpg"))
                && !n.ends_with("_depth.png")
                && !n.ends_with("_label.png")
        })
        .collect();
    names.sort();
    let mut out = Vec::new();
    for (i, rgb) in names.into_iter().enumerate() {
        let name = stem(&rgb);
        let depth = dir.join(format!("{name}_depth.png"));
        if !depth.is_file() {
            tracing::warn!(rgb = %rgb.display(), "no {name}_depth.png beside it; skipped");
            continue;
        }
        out.push(pair_job(args, &cam, i as u32, rgb, depth));
    }
    if out.is_empty() {
        bail!(
            "{}: no NAME.png + NAME_depth.png pairs (and not a dataset folder)",
            dir.display()
        );
    }
    Ok(out)
}

/// A frame outside a dataset (scene 0, image `im_id`): its camera file's intrinsics, size and
/// depth scale (`--depth-scale` first, BOP's 1.0 last).
fn pair_job(args: &PredictArgs, cam: &CameraFile, im_id: u32, rgb: PathBuf, depth: PathBuf) -> Job {
    Job {
        name: stem(&rgb),
        scene_id: 0,
        im_id,
        rgb,
        depth,
        intrinsics: cam.intrinsics,
        depth_scale_mm: args
            .depth_scale
            .or(cam.depth_scale_mm)
            .unwrap_or(DEFAULT_DEPTH_SCALE_MM),
        expected_size: cam.size,
        info: None,
    }
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("frame")
        .to_string()
}

/// Draws a frame's poses: model points in the object's colour, 3D box, axes and label.
fn draw(
    est: &Estimator,
    frame: &RgbdFrame,
    k: &Intrinsics,
    out: &FramePoses,
    path: &Path,
) -> anyhow::Result<()> {
    let empty = Vec::new();
    let objects: Vec<OverlayObject> = out
        .poses
        .iter()
        .map(|p| {
            let points = est
                .object_points
                .as_ref()
                .and_then(|m| m.get(&p.obj_id))
                .unwrap_or(&empty);
            OverlayObject {
                obj_id: p.obj_id,
                label: Some(format!("{} {:.2}", p.name, p.confidence)),
                pose: p.pose,
                gt_pose: None,
                points_m: points,
                diameter_m: est
                    .bundle
                    .card
                    .objects
                    .iter()
                    .find(|o| o.obj_id == p.obj_id)
                    .and_then(|o| o.diameter_m),
            }
        })
        .collect();
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    write_overlay(path, &frame.rgb, k, &objects, &OverlayStyle::default())
        .with_context(|| format!("writing {}", path.display()))
}
