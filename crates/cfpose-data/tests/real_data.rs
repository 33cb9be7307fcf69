//! End-to-end checks of the dataset readers on the real sample files of `shared/data` (see its
//! README): LM-O in BOP format, the flat YCB-Video sample and DenseFusion's LineMOD
//! `models_info.yml`. Each test prints a reason and passes when the folder is absent.
//!
//! Run with `cargo test -p cfpose-data --test real_data`.

// A test file: helpers outside `#[test]` functions may panic on bad data too.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cfpose_data::dataset::bop::{self, BopWriteOptions};
use cfpose_data::dataset::{linemod, ycbv};
use cfpose_data::mesh::load_mesh;
use cfpose_data::{Dataset, DatasetFormat, imageio};
use cfpose_geom::Vec3;
use cfpose_testkit::shared_data;

/// LM-O sample: 5 frames with 8 objects each, 38 BOP19 targets in its trimmed file.
const LMO_FRAMES: usize = 5;
const LMO_INSTANCES: usize = 40;
const LMO_TARGETS: usize = 38;
const LMO_OBJECTS: usize = 8;
/// bbox_obj is reproduced by projecting the models_eval vertices to within this (README).
const BBOX_TOLERANCE_PX: f64 = 2.0;
/// YCB sample: 2 frames, 7 instances, every class has a `points.xyz`.
const YCB_FRAMES: usize = 2;
const YCB_INSTANCES: usize = 7;
/// Least fraction of an object's projected points that fall on its own label.
const MIN_INSIDE_LABEL: f64 = 0.70;
const CENTER_TOLERANCE_PX: f64 = 1e-6;
const ROUND_TRIP_POSE_TOLERANCE: f64 = 1e-9;

fn lmo() -> Option<Dataset> {
    let root = shared_data("lmo_bop_sample")?;
    Some(Dataset::open(&root, None, "test", None).unwrap())
}

fn ycb() -> Option<Dataset> {
    let root = shared_data("ycbv_sample")?;
    Some(Dataset::open(&root, None, "test", None).unwrap())
}

fn vertices(path: &Path, unit: cfpose_data::mesh::LengthUnit) -> Vec<Vec3> {
    load_mesh(path, unit).unwrap().vertices_m
}

#[test]
fn lmo_every_frame_and_model_loads() {
    let Some(ds) = lmo() else { return };
    assert_eq!(ds.format, DatasetFormat::Bop);
    assert_eq!(ds.frames.len(), LMO_FRAMES);
    assert_eq!(
        ds.frames.iter().map(|f| f.instances.len()).sum::<usize>(),
        LMO_INSTANCES
    );
    assert_eq!(ds.targets.len(), LMO_TARGETS);
    assert_eq!(ds.objects.len(), LMO_OBJECTS);
    for not_target in [(27, 6), (36, 1)] {
        assert!(
            !ds.targets.iter().any(|t| (t.im_id, t.obj_id) == not_target),
            "{not_target:?}"
        );
    }
    let symmetric: Vec<u32> = ds
        .objects
        .values()
        .filter(|o| o.symmetric)
        .map(|o| o.obj_id)
        .collect();
    assert_eq!(symmetric, vec![10, 11]);
    assert!((ds.objects[&1].diameter_m - 0.102099).abs() < 1e-12);
    for f in &ds.frames {
        assert_eq!(f.scene_id, 2);
        assert_eq!((f.width, f.height), (640, 480));
        assert!(f.depth_path.is_none(), "the LM-O sample has no depth");
        imageio::read_rgb(&f.rgb_path, Some((f.width, f.height))).unwrap();
        assert!(
            f.instances
                .iter()
                .all(|i| i.bbox_obj.is_some() && i.px_counts.is_some())
        );
    }
    for o in ds.objects.values() {
        assert!(!vertices(&o.eval_model_path, o.eval_model_unit).is_empty());
        let mesh = load_mesh(o.mesh_path.as_ref().unwrap(), o.eval_model_unit).unwrap();
        assert!(!mesh.faces.is_empty(), "{}", o.name);
    }
}

#[test]
fn lmo_projected_models_reproduce_bbox_obj() {
    let Some(ds) = lmo() else { return };
    let models: BTreeMap<u32, Vec<Vec3>> = ds
        .objects
        .values()
        .map(|o| (o.obj_id, vertices(&o.eval_model_path, o.eval_model_unit)))
        .collect();
    let mut checked = 0;
    for f in &ds.frames {
        for inst in &f.instances {
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &models[&inst.obj_id] {
                let uv = f.intrinsics.project(&inst.pose.transform(p)).unwrap();
                for k in 0..2 {
                    lo[k] = lo[k].min(uv[k]);
                    hi[k] = hi[k].max(uv[k]);
                }
            }
            let b = inst.bbox_obj.unwrap().map(f64::from);
            // Pixels whose centre (integer coordinates) the silhouette covers: the first is
            // ceil(min), the last floor(max); BOP's w = x_max - x_min of those pixels.
            let (x0, y0) = (lo[0].ceil(), lo[1].ceil());
            let got = [x0, y0, hi[0].floor() - x0, hi[1].floor() - y0];
            for k in 0..4 {
                assert!(
                    (got[k] - b[k]).abs() <= BBOX_TOLERANCE_PX,
                    "im {} obj {}: projected box {got:?} vs bbox_obj {b:?}",
                    f.im_id,
                    inst.obj_id
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, LMO_INSTANCES);
}

/// Paths relative to the dataset root, so two copies of a dataset compare equal.
fn relative(ds: &Dataset) -> Dataset {
    let mut d = ds.clone();
    let strip = |p: &mut PathBuf| *p = p.strip_prefix(&ds.root).unwrap().to_path_buf();
    d.root = PathBuf::new();
    for o in d.objects.values_mut() {
        strip(&mut o.eval_model_path);
        if let Some(m) = o.mesh_path.as_mut() {
            strip(m);
        }
    }
    for f in &mut d.frames {
        strip(&mut f.rgb_path);
        assert!(f.depth_path.is_none() && f.label_path.is_none());
        for i in &f.instances {
            assert!(i.mask_path.is_none() && i.mask_visib_path.is_none());
        }
    }
    d
}

fn assert_pose_close(a: &cfpose_geom::Pose, b: &cfpose_geom::Pose, what: &str) {
    let dr = (a.r - b.r).abs().max();
    let dt = (a.t - b.t).abs().max();
    assert!(
        dr <= ROUND_TRIP_POSE_TOLERANCE && dt <= ROUND_TRIP_POSE_TOLERANCE,
        "{what}: dR {dr:e}, dt {dt:e}"
    );
}

#[test]
fn lmo_bop_write_read_round_trip() {
    let Some(ds) = lmo() else { return };
    let boxes = bop::read_model_boxes(&ds.root.join("models_eval/models_info.json")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let opts = BopWriteOptions {
        copy_images: false,
        model_boxes: Some(&boxes),
    };
    bop::write_bop_split(out.path(), "test", &ds, &opts).unwrap();
    let back = Dataset::open(out.path(), None, "test", None).unwrap();
    assert_eq!(
        bop::read_model_boxes(&out.path().join("models_eval/models_info.json")).unwrap(),
        boxes
    );

    let (mut a, mut b) = (relative(&ds), relative(&back));
    // Poses go through mm and back: equal to 1e-9, then everything else must be identical.
    for (fa, fb) in a.frames.iter_mut().zip(b.frames.iter_mut()) {
        assert_eq!(fa.instances.len(), fb.instances.len());
        for (ia, ib) in fa.instances.iter_mut().zip(fb.instances.iter_mut()) {
            assert_pose_close(
                &ia.pose,
                &ib.pose,
                &format!("im {} gt {}", fa.im_id, ia.gt_index),
            );
            ib.pose = ia.pose;
        }
    }
    for (oa, ob) in a.objects.values_mut().zip(b.objects.values_mut()) {
        assert_eq!(oa.symmetries.discrete.len(), ob.symmetries.discrete.len());
        for (sa, sb) in oa.symmetries.discrete.iter().zip(&ob.symmetries.discrete) {
            assert_pose_close(sa, sb, &oa.name);
        }
        ob.symmetries = oa.symmetries.clone();
    }
    assert_eq!(a, b);
}

#[test]
fn ycb_every_frame_and_model_loads() {
    let Some(ds) = ycb() else { return };
    assert_eq!(ds.format, DatasetFormat::Ycbv);
    assert_eq!(ds.frames.len(), YCB_FRAMES);
    assert_eq!(
        ds.frames.iter().map(|f| f.instances.len()).sum::<usize>(),
        YCB_INSTANCES
    );
    assert_eq!(
        ds.targets.len(),
        YCB_INSTANCES,
        "one instance per class per frame"
    );
    assert_eq!(ds.objects.len(), ycbv::YCBV_CLASSES.len());
    let classes: Vec<Vec<u32>> = ds
        .frames
        .iter()
        .map(|f| f.instances.iter().map(|i| i.obj_id).collect())
        .collect();
    assert_eq!(classes, vec![vec![8, 14, 21], vec![1, 3, 9, 11]]);
    for f in &ds.frames {
        assert_eq!((f.scene_id, f.width, f.height), (0, 640, 480));
        assert!(
            (f.intrinsics.fx - 1066.778).abs() < 1e-9 && (f.intrinsics.cy - 241.3109).abs() < 1e-9
        );
        assert!((f.depth_scale_mm - 0.1).abs() < 1e-12);
        let size = Some((f.width, f.height));
        imageio::read_rgb(&f.rgb_path, size).unwrap();
        let depth = imageio::read_depth_raw(f.depth_path.as_ref().unwrap(), size).unwrap();
        let metres = imageio::depth_to_metres(&depth, f.depth_scale_mm);
        assert!(metres.iter().any(|&d| d > 0.3 && d < 3.0));
        imageio::read_label(f.label_path.as_ref().unwrap(), size).unwrap();
        assert_eq!(f.rois.len(), f.instances.len());
        let roi_classes: Vec<u32> = f.rois.iter().map(|r| r.obj_id).collect();
        assert_eq!(
            roi_classes,
            f.instances.iter().map(|i| i.obj_id).collect::<Vec<_>>()
        );
    }
    for o in ds.objects.values() {
        let pts = vertices(&o.eval_model_path, o.eval_model_unit);
        assert_eq!(pts.len(), 2621, "{}", o.name);
        assert!(
            o.diameter_m > 0.05 && o.diameter_m < 0.6,
            "{} {}",
            o.name,
            o.diameter_m
        );
    }
}

#[test]
fn ycb_projected_points_fall_on_their_label_and_origin_on_center() {
    let Some(ds) = ycb() else { return };
    for f in &ds.frames {
        let label =
            imageio::read_label(f.label_path.as_ref().unwrap(), Some((f.width, f.height))).unwrap();
        let meta = ycbv::read_meta_mat(
            &f.rgb_path
                .with_file_name(format!("{:06}-meta.mat", f.im_id)),
        )
        .unwrap();
        let center = meta.center.unwrap();
        for inst in &f.instances {
            let pts = vertices(
                &ds.objects[&inst.obj_id].eval_model_path,
                cfpose_data::mesh::LengthUnit::Metre,
            );
            let inside = pts
                .iter()
                .filter(|p| {
                    let [u, v] = f.intrinsics.project(&inst.pose.transform(p)).unwrap();
                    let (x, y) = (u.round(), v.round());
                    x >= 0.0
                        && y >= 0.0
                        && x < f64::from(f.width)
                        && y < f64::from(f.height)
                        && u32::from(label[(x as u32, y as u32)][0]) == inst.obj_id
                })
                .count();
            let frac = inside as f64 / pts.len() as f64;
            assert!(
                frac >= MIN_INSIDE_LABEL,
                "im {} class {}: {frac:.3} inside its label",
                f.im_id,
                inst.obj_id
            );
            let uv = f.intrinsics.project(&inst.pose.t_array()).unwrap();
            let c = center[inst.gt_index];
            assert!(
                (uv[0] - c[0]).abs() < CENTER_TOLERANCE_PX
                    && (uv[1] - c[1]).abs() < CENTER_TOLERANCE_PX,
                "im {} class {}: origin {uv:?} vs center {c:?}",
                f.im_id,
                inst.obj_id
            );
        }
    }
}

#[test]
fn densefusion_linemod_models_info_parses() {
    let Some(dir) = shared_data("densefusion_config") else {
        return;
    };
    let info = linemod::read_models_info_yml(&dir.join("linemod_models_info.yml")).unwrap();
    assert_eq!(info.len(), 15);
    assert!(
        (info[&1].diameter_m - 0.1020987).abs() < 1e-7,
        "{}",
        info[&1].diameter_m
    );
    assert!((info[&1].bbox.min_m[0] + 0.0379343).abs() < 1e-12);
}
