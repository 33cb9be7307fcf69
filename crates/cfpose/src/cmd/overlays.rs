//! Overlay images of estimates on dataset frames (demo, infer): projected model points, 3D
//! boxes and axes of each estimate, the GT box thin for comparison.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use cfpose_data::mesh::load_mesh;
use cfpose_data::overlay::{OverlayObject, OverlayStyle, write_overlay};
use cfpose_data::{Dataset, Estimate};
use cfpose_geom::Vec3;

/// Writes `overlay_SSSSSS_IIIIII.png` into `out` for up to `count` frames of `dataset`
/// (spread over the split) that have estimates; returns the paths.
pub fn write_overlays(
    dataset: &Dataset,
    estimates: &[Estimate],
    out: &Path,
    count: usize,
) -> anyhow::Result<Vec<PathBuf>> {
    let mut models: BTreeMap<u32, Vec<Vec3>> = BTreeMap::new();
    for (id, info) in &dataset.objects {
        let mesh = load_mesh(&info.eval_model_path, info.eval_model_unit)
            .with_context(|| format!("loading the model of object {id}"))?;
        models.insert(*id, mesh.vertices_m);
    }
    let with_est: Vec<_> = dataset
        .frames
        .iter()
        .filter(|f| {
            estimates
                .iter()
                .any(|e| e.scene_id == f.scene_id && e.im_id == f.im_id)
        })
        .collect();
    let step = (with_est.len() / count.max(1)).max(1);
    let mut paths = Vec::new();
    for frame in with_est.into_iter().step_by(step).take(count) {
        let rgb = cfpose_data::imageio::read_rgb(&frame.rgb_path, None)?;
        let objects: Vec<OverlayObject> = estimates
            .iter()
            .filter(|e| e.scene_id == frame.scene_id && e.im_id == frame.im_id)
            .filter_map(|e| {
                let points = models.get(&e.obj_id)?;
                let info = dataset.objects.get(&e.obj_id)?;
                let gt = frame.instances.iter().find(|g| g.obj_id == e.obj_id);
                Some(OverlayObject {
                    obj_id: e.obj_id,
                    label: Some(format!("{} {:.2}", info.name, e.score)),
                    pose: e.pose,
                    gt_pose: gt.map(|g| g.pose),
                    points_m: points,
                    diameter_m: Some(info.diameter_m),
                })
            })
            .collect();
        let path = out.join(format!(
            "overlay_{:06}_{:06}.png",
            frame.scene_id, frame.im_id
        ));
        write_overlay(
            &path,
            &rgb,
            &frame.intrinsics,
            &objects,
            &OverlayStyle::default(),
        )
        .with_context(|| format!("writing {}", path.display()))?;
        paths.push(path);
    }
    Ok(paths)
}
