//! How far the depth clean-up alone can take a segmentation: feeds it the GT labels of a
//! split (optionally coarsened FACTOR× as a lower-resolution network would give them) and
//! scores three things against the GT: the labels as given, [`refine_labels`] of them, and
//! one GT class per depth segment (what a perfect segment classifier gives), as painted and
//! with the feet grown by colour.
//!
//! `cargo run --release -p cfpose-net --example depth_refine_oracle -- DATASET SPLIT [FACTOR]`
//! (`GROW=steps` overrides `grow_px`, `COLOR_TOL=levels` the colour tolerance of the feet,
//! `PLANE_SIGMAS` and `PLANE_MIN_MM` the support plane's tolerance, `JUMP_MM` and
//! `JUMP_SIGMAS` the depth jump and `STEP_MM` and `STEP_SIGMAS` the median-depth step that
//! separate two segments; `VERBOSE=1` lists each frame's segments with their GT votes).

use cfpose_data::Dataset;
use cfpose_data::depth_seg::{DepthRefineConfig, DepthSegments, refine_labels, segment_oracle};
use cfpose_data::masks::LabelMap;
use cfpose_data::sample::FrameImages;
use cfpose_net::seg::segments::MAJORITY_SHARE;
use cfpose_net::seg::{Confusion, SegReport, data::gt_label_map};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(root), Some(split)) = (args.get(1), args.get(2)) else {
        return Err("usage: depth_refine_oracle DATASET SPLIT [FACTOR]".into());
    };
    let root = std::path::PathBuf::from(root);
    let factor: usize = args.get(3).map_or(Ok(1), |s| s.parse())?;
    if factor == 0 {
        return Err("FACTOR must be at least 1".into());
    }
    let ds = Dataset::open(&root, None, split, None)?;
    let mut ids: Vec<u32> = vec![0];
    ids.extend(ds.objects.keys().copied());
    let (mut raw, mut refined, mut major, mut major_grown) = (
        Confusion::new(&ids),
        Confusion::new(&ids),
        Confusion::new(&ids),
        Confusion::new(&ids),
    );
    let mut cfg = DepthRefineConfig::default();
    if let Ok(t) = std::env::var("COLOR_TOL") {
        cfg.feet_color_tol = t.parse()?;
    }
    if let Ok(g) = std::env::var("GROW") {
        cfg.grow_px = g.parse()?;
    }
    if let Ok(v) = std::env::var("PLANE_SIGMAS") {
        cfg.plane_sigmas = v.parse()?;
    }
    if let Ok(v) = std::env::var("PLANE_MIN_MM") {
        cfg.plane_min_m = v.parse::<f64>()? / 1000.0;
    }
    if let Ok(v) = std::env::var("JUMP_MM") {
        cfg.jump_m = v.parse::<f64>()? / 1000.0;
    }
    if let Ok(v) = std::env::var("JUMP_SIGMAS") {
        cfg.jump_sigmas = v.parse()?;
    }
    if let Ok(v) = std::env::var("STEP_MM") {
        cfg.step_m = v.parse::<f64>()? / 1000.0;
    }
    if let Ok(v) = std::env::var("STEP_SIGMAS") {
        cfg.step_sigmas = v.parse()?;
    }
    let verbose = std::env::var_os("VERBOSE").is_some();
    for f in &ds.frames {
        let gt = gt_label_map(f)?;
        let img = FrameImages::load(f)?;
        // Coarsen: nearest-neighbour down by `factor`, then up again.
        let (w, h) = (gt.width as usize, gt.height as usize);
        let coarse: Vec<u32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let (cx, cy) = (
                    x / factor * factor + factor / 2,
                    y / factor * factor + factor / 2,
                );
                gt.labels[cy.min(h - 1) * w + cx.min(w - 1)]
            })
            .collect();
        let net = LabelMap::new(gt.width, gt.height, coarse)?;
        let (out, _) = refine_labels(&net, &img.depth_m, &cfg)?;
        raw.add(&gt, &net)?;
        // One class per segment: the GT class of most of its pixels (background when that is
        // under half of them).
        let segs = DepthSegments::new(gt.width, gt.height, &img.depth_m, &cfg)?;
        let mut classes = vec![0; segs.segments.len()];
        for s in segs.large(cfg.min_segment_px) {
            classes[s] = segs.majority_class(s, &gt.labels, MAJORITY_SHARE);
        }
        if verbose {
            let plane_share = segs.plane.map_or(0.0, |(_, s)| s);
            println!(
                "{}: plane share {plane_share:.2}, {} segments",
                f.rgb_path.display(),
                segs.segments.len()
            );
            for s in segs.large(cfg.min_segment_px) {
                println!(
                    "  segment {s}: {} px, box {:?}, GT votes {:?} -> {}",
                    segs.segments[s].len(),
                    segs.bbox(s),
                    segs.votes(s, &gt.labels),
                    classes[s]
                );
            }
        }
        let painted = segs.paint(&classes, &img.depth_m)?;
        major.add(&gt, &painted)?;
        // The same, grown into the feet by colour similarity.
        let grown = segment_oracle(&gt, img.rgb.as_raw(), &img.depth_m, &cfg)?;
        major_grown.add(&gt, &grown)?;
        refined.add(&gt, &out)?;
    }
    for (name, c) in [
        ("coarsened GT", &raw),
        ("refined", &refined),
        ("segment majority", &major),
        ("majority + colour feet", &major_grown),
    ] {
        let r = SegReport::from_confusion(c, &|_| None, &|_| true);
        println!("{name}: mIoU {:.1} %", r.miou.unwrap_or(0.0) * 100.0);
        for k in &r.classes {
            print!(" {}:{:.1}", k.obj_id, k.iou.unwrap_or(0.0) * 100.0);
        }
        println!();
    }
    Ok(())
}
