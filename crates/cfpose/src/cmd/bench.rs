//! `cfpose bench`: per-stage time per image (the paper's Section IV-D) — segmentation,
//! sample building, estimator, refiner — mean and p95 over frames, and the gain of running a
//! frame's objects through the networks as one batch against one by one.
//!
//! Frames: a dataset split (`--frames DIR`) with its own masks, or generated frames of the
//! built-in objects (the default). Weights: a trained folder (`--weights`) or fresh weights of
//! a preset (`--preset`, for timing only).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use cfpose_data::masks::{InstanceMask, InstanceSplit};
use cfpose_data::sample::CropMode;
use cfpose_data::{RgbdFrame, frame_io};
use cfpose_geom::Intrinsics;
use cfpose_net::checkpoint::{Bundle, ModelCard, ObjectEntry, paper_card};
use cfpose_net::infer::{DEFAULT_MIN_MASK_PIXELS, EstimateOptions, Estimator, FrameTimings};
use cfpose_net::mask_source::{FrameRef, MaskSource};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::seg::{SegCard, Segmenter};
use clap::Args;
use serde::Serialize;

use super::args::{PresetArg, RuntimeArgs, SegPostArgs};

/// The paper's per-stage times on a 2080 Ti (Section IV-D), ms per image.
pub const PAPER_MS: [(&str, f64); 3] = [
    ("segmentation", 23.6),
    ("estimator", 17.3),
    ("refiner", 8.9),
];

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Trained weights; without them, fresh weights of --preset (timing only).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Preset of fresh weights: `small` times 320x240 frames, the paper presets 640x480.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: PresetArg,
    #[arg(long, default_value = "v2")]
    pub fusion: Fusion,
    /// A dataset folder whose split's frames and GT masks are timed; default: generated
    /// frames of the built-in objects.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Masks the poses use: `gt` (the dataset's, or the generated frames' own), or with
    /// --frames a folder of label PNGs `SSSSSS/IIIIII.png` or one label PNG.
    #[arg(long, default_value = "gt", value_parser = super::parse_masks)]
    pub masks: MaskSource,
    /// Objects per generated frame.
    #[arg(long, default_value_t = 5)]
    pub objects: usize,
    /// Frames timed (after one warm-up frame).
    #[arg(long, default_value_t = 20)]
    pub reps: usize,
    /// Refiner iterations.
    #[arg(long, default_value_t = super::infer::DEFAULT_REFINE_ITERATIONS)]
    pub refine: usize,
    /// Segmentation weights to time; without them, fresh weights of the default preset
    /// (`segments`) time the stage (the poses use the GT masks either way, so the figures do
    /// not depend on how well the segmenter is trained).
    #[arg(long)]
    pub seg: Option<PathBuf>,
    #[command(flatten)]
    pub seg_post: SegPostArgs,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Also write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Mean and 95th percentile of one stage, ms per image.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Stat {
    pub mean_ms: f64,
    pub p95_ms: f64,
}

fn stat(v: &[f64]) -> Stat {
    let mut s: Vec<f64> = v.iter().map(|x| x * 1e3).collect();
    s.sort_by(f64::total_cmp);
    let mean = s.iter().sum::<f64>() / s.len().max(1) as f64;
    // Nearest rank.
    let rank = ((0.95 * s.len() as f64).ceil() as usize).clamp(1, s.len().max(1)) - 1;
    Stat {
        mean_ms: mean,
        p95_ms: s.get(rank).copied().unwrap_or(0.0),
    }
}

#[derive(Debug, Serialize)]
struct Report {
    preset: String,
    device: String,
    threads: i32,
    frames: usize,
    image: (u32, u32),
    objects_per_frame: f64,
    segmentation: Stat,
    sampling: Stat,
    estimator: Stat,
    refiner: Stat,
    total: Stat,
    /// Estimator + refiner per frame with the objects one by one, and the ratio batched / one
    /// by one.
    one_by_one_networks: Stat,
    batched_networks: Stat,
    batch_over_one_by_one: f64,
}

/// A frame to time: images, camera, masks.
struct Case {
    frame: RgbdFrame,
    k: Intrinsics,
    masks: Vec<InstanceMask>,
}

fn fresh_estimator(args: &BenchArgs, device: cfpose_net::Device) -> anyhow::Result<Estimator> {
    let preset = Preset::from(args.preset);
    let card = if preset == Preset::Small {
        let objects = ObjectEntry::builtin();
        ModelCard::new(
            preset
                .model_config()
                .with_fusion(args.fusion)
                .with_objects(objects.len()),
            objects,
            "bench".into(),
        )?
    } else {
        paper_card(preset.as_str(), args.fusion, "bench".into())?
    };
    Ok(Estimator {
        bundle: Bundle::new(card, device)?,
        device,
        precision: cfpose_net::engine::Precision::F32,
        trained_crop: preset.default_crop(),
        object_points: None,
        point_colours: None,
        icp_index: Default::default(),
        options: EstimateOptions::default(),
        segmenter: None,
    })
}

fn cases(args: &BenchArgs, est: &Estimator, image: (u32, u32)) -> anyhow::Result<Vec<Case>> {
    let n = args.reps + 1;
    if args.masks.needs_segmenter() {
        bail!(
            "--masks {}: bench times the segmentation stage on its own; the poses take gt or \
             label masks",
            args.masks
        );
    }
    if let Some(dir) = &args.frames {
        let ds = cfpose_data::Dataset::open(dir, None, &args.split, None)
            .with_context(|| format!("opening {} split {}", dir.display(), args.split))?;
        let mut out = Vec::new();
        for f in ds.frames.iter().filter(|f| f.depth_path.is_some()).take(n) {
            let Some(depth) = &f.depth_path else { continue };
            let frame = frame_io::load_rgbd(&f.rgb_path, depth, f.depth_scale_mm, None)?;
            let name = format!("{:06}_{:06}", f.scene_id, f.im_id);
            let at = FrameRef {
                scene_id: f.scene_id,
                im_id: f.im_id,
                name: &name,
                info: Some(f),
            };
            let masks = args
                .masks
                .instances(
                    est,
                    &frame,
                    at,
                    InstanceSplit::default(),
                    DEFAULT_MIN_MASK_PIXELS,
                )
                .with_context(|| format!("--masks of {}", f.rgb_path.display()))?
                .unwrap_or_default();
            out.push(Case {
                frame,
                k: f.intrinsics,
                masks,
            });
        }
        if out.is_empty() {
            bail!(
                "{}: no frame with depth and masks in split {}",
                dir.display(),
                args.split
            );
        }
        return Ok(out);
    }
    if args.masks != MaskSource::Gt {
        bail!(
            "--masks {}: generated frames carry their own masks only (gt); give --frames",
            args.masks
        );
    }
    // Generated frames with at least `--objects` objects in view (a scene places that many,
    // but some may fall outside the image or be hidden).
    let mut out = Vec::new();
    for seed in 100..100 + 20 * n as u64 {
        if out.len() == n {
            break;
        }
        let ex = cfpose_data::synth::example_frame(image.0, image.1, args.objects, seed)?;
        if ex.instances.len() < args.objects {
            continue;
        }
        out.push(ex);
    }
    if out.len() < n {
        bail!(
            "found only {} generated frames with {} objects in view; ask for fewer --objects",
            out.len(),
            args.objects
        );
    }
    out.into_iter()
        .map(|ex| {
            let (w, h) = (ex.frame.width(), ex.frame.height());
            let masks = ex
                .instances
                .iter()
                .map(|i| InstanceMask::new(i.obj_id, w, h, i.mask.clone()))
                .collect::<Result<_, _>>()?;
            Ok(Case {
                frame: ex.frame,
                k: ex.intrinsics,
                masks,
            })
        })
        .collect()
}

pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let device = args.runtime.apply()?;
    let mut est = match &args.weights {
        Some(w) => Estimator::load(w, device)
            .with_context(|| format!("loading weights from {}", w.display()))?,
        None => fresh_estimator(args, device)?,
    };
    est = est.with_options(EstimateOptions {
        refine: args.refine,
        min_mask_pixels: 1,
        ..EstimateOptions::default()
    });
    // Frames the size the preset is meant for.
    let image = match est.trained_crop {
        CropMode::Resize { .. } => (320, 240),
        CropMode::Reference => (640, 480),
    };
    let seg = match &args.seg {
        Some(dir) => args.seg_post.apply(
            Segmenter::load(dir, device)
                .with_context(|| format!("loading segmentation weights from {}", dir.display()))?,
        ),
        None => {
            let objects: Vec<(u32, String)> = est
                .bundle
                .card
                .objects
                .iter()
                .map(|o| (o.obj_id, o.name.clone()))
                .collect();
            let preset = cfpose_net::seg::preset::SegPreset::default();
            let card = SegCard::new(preset.model_config(0), &objects, "bench".into())?;
            Segmenter::new(card, device)?
        }
    };
    let cases = cases(args, &est, image)?;
    let (mut seg_s, mut sampling, mut estimator, mut refiner, mut total) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut batched, mut single) = (Vec::new(), Vec::new());
    let mut objects = 0usize;
    for (i, c) in cases.iter().enumerate() {
        let t0 = Instant::now();
        seg.instances(&c.frame, DEFAULT_MIN_MASK_PIXELS)?;
        let seg_t = t0.elapsed().as_secs_f64();
        let out = est.estimate_frame(&c.frame, &c.k, Some(&c.masks))?;
        let mut one: FrameTimings = FrameTimings::default();
        for m in &c.masks {
            let o = est.estimate_frame(&c.frame, &c.k, Some(std::slice::from_ref(m)))?;
            one.estimator_s += o.timings.estimator_s;
            one.refiner_s += o.timings.refiner_s;
        }
        if i == 0 {
            continue; // warm-up
        }
        objects += out.poses.len();
        seg_s.push(seg_t);
        let t = out.timings;
        sampling.push(t.sampling_s);
        estimator.push(t.estimator_s);
        refiner.push(t.refiner_s);
        total.push(t.total_s + seg_t);
        batched.push(t.estimator_s + t.refiner_s);
        single.push(one.estimator_s + one.refiner_s);
    }
    let frames = cases.len().saturating_sub(1);
    let report = Report {
        preset: match &args.weights {
            Some(w) => w.display().to_string(),
            None => format!("fresh {}/{}", Preset::from(args.preset), args.fusion),
        },
        device: args.runtime.device.to_string(),
        threads: cfpose_net::engine::engine_info().threads,
        frames,
        image: (cases[0].frame.width(), cases[0].frame.height()),
        objects_per_frame: objects as f64 / frames.max(1) as f64,
        segmentation: stat(&seg_s),
        sampling: stat(&sampling),
        estimator: stat(&estimator),
        refiner: stat(&refiner),
        total: stat(&total),
        one_by_one_networks: stat(&single),
        batched_networks: stat(&batched),
        batch_over_one_by_one: batched.iter().sum::<f64>() / single.iter().sum::<f64>().max(1e-12),
    };
    print_report(&report, args);
    if let Some(p) = &args.json {
        cfpose_data::io::write_atomic(p, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    Ok(())
}

fn print_report(r: &Report, args: &BenchArgs) {
    println!(
        "{} frames of {}x{}, {:.1} objects each, {} with {} threads, refine {}",
        r.frames, r.image.0, r.image.1, r.objects_per_frame, r.device, r.threads, args.refine
    );
    println!(
        "{:<14} {:>10} {:>10} {:>14}",
        "stage", "mean ms", "p95 ms", "paper (2080Ti)"
    );
    let paper = |name: &str| {
        PAPER_MS
            .iter()
            .find(|(n, _)| *n == name)
            .map_or("-".to_string(), |(_, v)| format!("{v:.1}"))
    };
    let row = |name: &str, s: Option<Stat>| {
        let (m, p) = s.map_or(("-".into(), "-".into()), |s| {
            (format!("{:.1}", s.mean_ms), format!("{:.1}", s.p95_ms))
        });
        println!("{name:<14} {m:>10} {p:>10} {:>14}", paper(name));
    };
    row("segmentation", Some(r.segmentation));
    row("sampling", Some(r.sampling));
    row("estimator", Some(r.estimator));
    row("refiner", Some(r.refiner));
    row("total", Some(r.total));
    println!(
        "estimator + refiner per frame: batched {:.1} ms, one by one {:.1} ms (ratio {:.2})",
        r.batched_networks.mean_ms, r.one_by_one_networks.mean_ms, r.batch_over_one_by_one
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_mean_and_nearest_rank_p95() {
        let v: Vec<f64> = (1..=20).map(|i| f64::from(i) / 1e3).collect();
        let s = stat(&v);
        assert!((s.mean_ms - 10.5).abs() < 1e-9);
        assert!((s.p95_ms - 19.0).abs() < 1e-9);
        let one = stat(&[0.004]);
        assert!((one.p95_ms - 4.0).abs() < 1e-9 && (one.mean_ms - 4.0).abs() < 1e-9);
    }
}
