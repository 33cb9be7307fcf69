//! Why the segmenter misses an object: for each GT object of which a folder of label maps
//! (the demo's `seg_labels/`) has no pixel, the depth segments that overlap it, their size,
//! the share of them it covers and of it they cover, and the classifier's three most
//! probable classes for each (object id: probability; 0 is background).
//!
//! `cargo run --release -p cfpose-net --example missed_diag -- DATASET SPLIT RUN_DIR LABELS_DIR`
//! (`RUN_DIR/segmentation` holds the segmenter), e.g. `runs/demo/data test runs/demo/run
//! runs/demo/seg_labels`.
use cfpose_data::Dataset;
use cfpose_data::depth_seg::DepthSegments;
use cfpose_data::masks::LabelMap;
use cfpose_data::sample::FrameImages;
use cfpose_net::seg::segments::segment_probs;
use cfpose_net::seg::{Segmenter, gt_label_map};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(root), Some(split), Some(run), Some(labels_dir)) =
        (args.get(1), args.get(2), args.get(3), args.get(4))
    else {
        return Err("usage: missed_diag DATASET SPLIT RUN_DIR LABELS_DIR".into());
    };
    let ds = Dataset::open(root.as_ref(), None, split, None)?;
    let seg = Segmenter::load(
        &std::path::Path::new(run).join("segmentation"),
        tch::Device::Cpu,
    )?;
    let cfg = seg.depth_refine.clone().unwrap_or_default();
    let ids = seg.card.obj_ids();
    for f in &ds.frames {
        let images = FrameImages::load(f)?;
        let gt = gt_label_map(f)?;
        let lab = LabelMap::read_png(
            &std::path::Path::new(labels_dir)
                .join(format!("{:06}", f.scene_id))
                .join(format!("{:06}.png", f.im_id)),
            None,
        )?;
        let segs = DepthSegments::new(images.width(), images.height(), &images.depth_m, &cfg)?;
        for inst in &f.instances {
            let o = inst.obj_id;
            let gpx = gt.labels.iter().filter(|&&g| g == o).count();
            if gpx == 0 || lab.labels.contains(&o) {
                continue;
            }
            println!("{} {} obj {o}: {gpx} GT px", f.scene_id, f.im_id);
            let over: Vec<usize> = (0..segs.segments.len())
                .filter(|&s| segs.segments[s].iter().any(|&i| gt.labels[i as usize] == o))
                .collect();
            let probs = segment_probs(&seg, &images, &segs, &over)?;
            for (s, row) in probs {
                let px = segs.segments[s].len();
                let ov = segs.segments[s]
                    .iter()
                    .filter(|&&i| gt.labels[i as usize] == o)
                    .count();
                let mut top: Vec<(usize, f32)> = row.iter().copied().enumerate().collect();
                top.sort_by(|a, b| b.1.total_cmp(&a.1));
                let t: Vec<String> = top
                    .iter()
                    .take(3)
                    .map(|(c, p)| format!("{}:{p:.2}", ids[*c]))
                    .collect();
                println!(
                    "   seg {s} px {px} overlap {ov} ({:.0} % of seg, {:.0} % of GT) large {} {}",
                    100.0 * ov as f64 / px as f64,
                    100.0 * ov as f64 / gpx as f64,
                    px >= cfg.min_segment_px,
                    t.join(" ")
                );
            }
        }
    }
    Ok(())
}
