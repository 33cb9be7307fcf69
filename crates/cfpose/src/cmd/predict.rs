//! `cfpose predict`: poses from camera frames (issue 6) — one RGB-D pair with its camera
//! file, or a folder (a dataset in BOP / YCB-Video / LineMOD layout, or plain
//! `NAME.png` + `NAME_depth.png` pairs). Writes `poses.json`, a BOP19 CSV and overlays.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cfpose_data::frame_io::{self, DEFAULT_DEPTH_SCALE_MM};
use cfpose_data::masks::{InstanceMask, InstanceSplit, LabelMap, read_boxes};
use cfpose_data::overlay::{OverlayObject, OverlayStyle, write_overlay};
use cfpose_data::{DatasetFormat, Estimate, FrameInfo, RgbdFrame};
use cfpose_geom::{Intrinsics, Pose};
use cfpose_net::DeviceSpec;
use cfpose_net::infer::{
    DEFAULT_MIN_FRACTION_OF_LARGEST, DEFAULT_MIN_MASK_PIXELS, EstimateOptions, Estimator,
    FramePoses, ObjectPose,
};
use clap::Args;
use serde::Serialize;

/// File names in the output folder.
pub const POSES_JSON: &str = "poses.json";
pub const RESULTS_CSV: &str = "results.csv";
pub const OVERLAY_PNG: &str = "overlay.png";
pub const OVERLAY_DIR: &str = "overlays";
/// Where `predict` looks for segmentation weights inside the weights folder.
pub const DEFAULT_SEG_DIR: &str = "segmentation";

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
    #[arg(long, default_value = "seg")]
    pub masks: String,
    /// Segmentation weights (`cfpose train-seg --out`); default: `WEIGHTS/segmentation`.
    #[arg(long)]
    pub seg: Option<PathBuf>,
    /// Only these object ids (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub objects: Vec<u32>,
    /// Refiner iterations (0 = estimator only).
    #[arg(long, default_value_t = super::infer::DEFAULT_REFINE_ITERATIONS)]
    pub refine: usize,
    /// Masks with fewer pixels are dropped as noise.
    #[arg(long, default_value_t = DEFAULT_MIN_MASK_PIXELS)]
    pub min_mask_pixels: usize,
    /// How a label PNG becomes instances: `class` (one per object id, `mask = label == id`,
    /// the YCB-Video convention) or `components` (one per connected component of ≥
    /// --min-mask-pixels). The segmentation network's own output is always split into
    /// components (with --min-fraction).
    #[arg(long, default_value_t = InstanceSplit::Class)]
    pub instances: InstanceSplit,
    /// With `seg`: components under this fraction of the object's largest one are dropped
    /// as fragments (0 keeps every component).
    #[arg(long, default_value_t = DEFAULT_MIN_FRACTION_OF_LARGEST)]
    pub min_fraction: f64,
    /// Do not draw overlays.
    #[arg(long)]
    pub no_overlay: bool,
    #[arg(long, default_value = "cpu")]
    pub device: DeviceSpec,
    /// libtorch threads (0 = its default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Output folder (`poses.json`, `results.csv`, `overlay.png` or `overlays/`).
    #[arg(long)]
    pub out: PathBuf,
}

/// Where a frame's masks come from.
#[derive(Debug, Clone, PartialEq, Eq)]
enum MaskSpec {
    Seg,
    Gt,
    LabelPng(PathBuf),
    LabelDir(PathBuf),
    Boxes(PathBuf),
}

fn parse_masks(s: &str, folder_mode: bool) -> anyhow::Result<MaskSpec> {
    let p = PathBuf::from(s);
    Ok(match s {
        "seg" => MaskSpec::Seg,
        "gt" if folder_mode => MaskSpec::Gt,
        "gt" => bail!("--masks gt needs --frames with a dataset (a single frame has no GT)"),
        _ if p.is_dir() && folder_mode => MaskSpec::LabelDir(p),
        _ if p.is_dir() => bail!("--masks {s}: a folder of label PNGs needs --frames"),
        _ if !p.is_file() => bail!(
            "--masks {s}: no such file (expected seg, gt, a label PNG, a folder of them, or a boxes JSON)"
        ),
        _ if s.ends_with(".json") => MaskSpec::Boxes(p),
        _ => MaskSpec::LabelPng(p),
    })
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

/// A pose as written to `poses.json`.
#[derive(Debug, Serialize)]
struct PoseJson {
    /// Row-major rotation, model → camera.
    #[serde(rename = "R")]
    r: [[f64; 3]; 3],
    /// Translation in metres.
    t_m: [f64; 3],
    quaternion_wxyz: [f64; 4],
}

impl From<&Pose> for PoseJson {
    fn from(p: &Pose) -> Self {
        let m = p.r_row_major();
        Self {
            r: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
            t_m: p.t_array(),
            quaternion_wxyz: p.quaternion_wxyz(),
        }
    }
}

#[derive(Debug, Serialize)]
struct ObjectJson {
    obj_id: u32,
    name: String,
    #[serde(flatten)]
    pose: PoseJson,
    confidence: f64,
    refine_iterations: usize,
    /// The estimator's pose before refinement.
    unrefined: PoseJson,
}

#[derive(Debug, Serialize)]
struct FrameJson {
    name: String,
    scene_id: u32,
    im_id: u32,
    rgb: PathBuf,
    objects: Vec<ObjectJson>,
    lost: Vec<cfpose_net::infer::LostObject>,
    timings_ms: cfpose_net::infer::FrameTimings,
}

#[derive(Debug, Serialize)]
struct PosesFile {
    weights: PathBuf,
    units: &'static str,
    frames: Vec<FrameJson>,
}

fn object_json(p: &ObjectPose) -> ObjectJson {
    ObjectJson {
        obj_id: p.obj_id,
        name: p.name.clone(),
        pose: (&p.pose).into(),
        confidence: p.confidence,
        refine_iterations: p.refine_iterations,
        unrefined: (&p.unrefined).into(),
    }
}

pub fn run(args: &PredictArgs) -> anyhow::Result<()> {
    cfpose_net::engine::set_threads(args.threads);
    let device = args.device.to_device()?;
    let folder_mode = args.frames.is_some();
    if !folder_mode && args.rgb.is_none() {
        bail!("give a frame (--rgb, --depth, --camera) or a folder of frames (--frames)");
    }
    let masks = parse_masks(&args.masks, folder_mode)?;
    let mut est = Estimator::load(&args.weights, device)
        .with_context(|| format!("loading weights from {}", args.weights.display()))?
        .with_options(EstimateOptions {
            refine: args.refine,
            objects: (!args.objects.is_empty()).then(|| args.objects.clone()),
            min_mask_pixels: args.min_mask_pixels,
            min_fraction_of_largest: args.min_fraction,
            ..EstimateOptions::default()
        });
    for id in &args.objects {
        if est.object_name(*id).is_none() {
            bail!(
                "--objects: object id {id} is not one these weights know (they know {:?})",
                est.obj_ids()
            );
        }
    }
    if matches!(masks, MaskSpec::Seg | MaskSpec::Boxes(_)) {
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
    }
    let jobs = jobs(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut frames_json = Vec::new();
    let mut estimates = Vec::new();
    for job in &jobs {
        let frame =
            frame_io::load_rgbd(&job.rgb, &job.depth, job.depth_scale_mm, job.expected_size)?;
        let instance_masks = frame_masks(&est, &masks, job, &frame, args)?;
        let out = est
            .estimate_frame(&frame, &job.intrinsics, instance_masks.as_deref())
            .with_context(|| format!("estimating poses in {}", job.rgb.display()))?;
        for l in &out.lost {
            tracing::warn!(frame = %job.name, obj_id = l.obj_id, reason = %l.reason, "object lost");
        }
        for p in &out.poses {
            estimates.push(Estimate {
                scene_id: job.scene_id,
                im_id: job.im_id,
                obj_id: p.obj_id,
                score: p.confidence,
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
        frames_json.push(FrameJson {
            name: job.name.clone(),
            scene_id: job.scene_id,
            im_id: job.im_id,
            rgb: job.rgb.clone(),
            objects: out.poses.iter().map(object_json).collect(),
            lost: out.lost.clone(),
            timings_ms: scale_ms(out.timings),
        });
    }
    let poses = PosesFile {
        weights: args.weights.clone(),
        units: "R row-major model->camera; t_m metres; timings milliseconds",
        frames: frames_json,
    };
    let json = serde_json::to_string_pretty(&poses)?;
    let pj = args.out.join(POSES_JSON);
    cfpose_data::io::write_atomic(&pj, json.as_bytes())?;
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

fn scale_ms(t: cfpose_net::infer::FrameTimings) -> cfpose_net::infer::FrameTimings {
    cfpose_net::infer::FrameTimings {
        segmentation_s: t.segmentation_s * 1e3,
        sampling_s: t.sampling_s * 1e3,
        estimator_s: t.estimator_s * 1e3,
        refiner_s: t.refiner_s * 1e3,
        total_s: t.total_s * 1e3,
    }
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
        return Ok(vec![Job {
            name: stem(rgb),
            scene_id: 0,
            im_id: 0,
            rgb: rgb.clone(),
            depth: depth.clone(),
            intrinsics: cam.intrinsics,
            depth_scale_mm: args
                .depth_scale
                .or(cam.depth_scale_mm)
                .unwrap_or(DEFAULT_DEPTH_SCALE_MM),
            expected_size: cam.size,
            info: None,
        }]);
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
        out.push(Job {
            name,
            scene_id: 0,
            im_id: i as u32,
            rgb,
            depth,
            intrinsics: cam.intrinsics,
            depth_scale_mm: args
                .depth_scale
                .or(cam.depth_scale_mm)
                .unwrap_or(DEFAULT_DEPTH_SCALE_MM),
            expected_size: cam.size,
            info: None,
        });
    }
    if out.is_empty() {
        bail!(
            "{}: no NAME.png + NAME_depth.png pairs (and not a dataset folder)",
            dir.display()
        );
    }
    Ok(out)
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("frame")
        .to_string()
}

/// The instance masks of a job, or `None` for the segmentation network.
fn frame_masks(
    est: &Estimator,
    spec: &MaskSpec,
    job: &Job,
    frame: &RgbdFrame,
    args: &PredictArgs,
) -> anyhow::Result<Option<Vec<InstanceMask>>> {
    let size = Some((frame.width(), frame.height()));
    let split = |p: &Path| -> anyhow::Result<Vec<InstanceMask>> {
        let found = LabelMap::read_png(p, size)?.split_instances(
            args.instances,
            args.min_mask_pixels,
            Some(p),
        );
        if let Some(why) = &found.empty_reason {
            tracing::warn!(frame = %job.name, "no object instance: {why}");
        }
        Ok(found.masks)
    };
    Ok(match spec {
        MaskSpec::Seg => None,
        MaskSpec::LabelPng(p) => Some(split(p)?),
        MaskSpec::LabelDir(dir) => {
            let candidates = [
                dir.join(format!("{:06}", job.scene_id))
                    .join(format!("{:06}.png", job.im_id)),
                dir.join(format!("{}.png", job.name)),
            ];
            let Some(p) = candidates.iter().find(|p| p.is_file()) else {
                bail!(
                    "no label image for {} in {} (looked for {})",
                    job.rgb.display(),
                    dir.display(),
                    candidates
                        .iter()
                        .map(|p| p.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            };
            Some(split(p)?)
        }
        MaskSpec::Boxes(p) => Some(est.segment_boxes(frame, &read_boxes(p)?)?),
        MaskSpec::Gt => {
            let Some(info) = &job.info else {
                bail!("--masks gt needs a dataset folder");
            };
            Some(gt_masks(info, size)?)
        }
    })
}

/// A dataset frame's own masks: BOP `mask_visib` (else `mask`) per instance, or the
/// YCB-Video label image split by GT object.
fn gt_masks(info: &FrameInfo, size: Option<(u32, u32)>) -> anyhow::Result<Vec<InstanceMask>> {
    let mut out = Vec::new();
    let label = info
        .label_path
        .as_deref()
        .map(|p| LabelMap::read_png(p, size))
        .transpose()?;
    for inst in &info.instances {
        if let Some(p) = inst.mask_visib_path.as_ref().or(inst.mask_path.as_ref()) {
            out.push(InstanceMask::read_png(p, inst.obj_id, size)?);
        } else if let Some(l) = &label {
            let mask = l.labels.iter().map(|&v| v == inst.obj_id).collect();
            out.push(InstanceMask::new(inst.obj_id, l.width, l.height, mask)?);
        } else {
            bail!(
                "{}: instance {} (object {}) has no mask file and the frame no label image",
                info.rgb_path.display(),
                inst.gt_index,
                inst.obj_id
            );
        }
    }
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_specs_parse_by_name_and_kind() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("l.png");
        let json = dir.path().join("b.json");
        std::fs::write(&png, b"x").unwrap();
        std::fs::write(&json, b"[]").unwrap();
        assert_eq!(parse_masks("seg", false).unwrap(), MaskSpec::Seg);
        assert_eq!(parse_masks("gt", true).unwrap(), MaskSpec::Gt);
        assert!(parse_masks("gt", false).is_err());
        let s = |p: &Path| p.to_str().unwrap().to_string();
        assert_eq!(
            parse_masks(&s(&png), false).unwrap(),
            MaskSpec::LabelPng(png.clone())
        );
        assert_eq!(
            parse_masks(&s(&json), false).unwrap(),
            MaskSpec::Boxes(json.clone())
        );
        assert_eq!(
            parse_masks(&s(dir.path()), true).unwrap(),
            MaskSpec::LabelDir(dir.path().to_path_buf())
        );
        assert!(parse_masks(&s(dir.path()), false).is_err());
        let e = parse_masks("nope.png", false).unwrap_err().to_string();
        assert!(e.contains("nope.png"), "{e}");
    }
}
