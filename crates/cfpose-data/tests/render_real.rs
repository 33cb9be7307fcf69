//! The rasteriser against real annotations (issue 3): LM-O silhouettes reproduce BOP's
//! `bbox_obj` and `px_count_all`, and a YCB mesh posed with YCB-Video GT matches the sensor
//! depth. Skipped, with a printed reason, when `../shared/data` is absent.

// Tests may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use cfpose_data::Dataset;
use cfpose_data::imageio;
use cfpose_data::mesh::{LengthUnit, load_mesh};
use cfpose_data::render::{
    Camera, Light, RenderObject, RenderOptions, Shading, render, render_silhouette_bbox,
};
use cfpose_testkit::shared_data;

/// Largest |rendered - annotated| per `bbox_obj` coordinate, pixels.
const BBOX_TOLERANCE_PX: i32 = 2;
/// Largest relative |rendered - annotated| `px_count_all`.
const PX_COUNT_TOLERANCE: f64 = 0.02;
/// Largest relative `px_count_all` error on bop_toolkit's pixel grid (measured: 0.09 %).
const ALIGNED_PX_COUNT_TOLERANCE: f64 = 0.002;
/// Largest median |rendered - sensor| depth on the visible object, metres (README: 1.5 mm).
const YCB_DEPTH_MEDIAN_TOLERANCE_M: f64 = 0.005;
/// Fewest compared pixels for the depth check to mean anything.
const YCB_MIN_PIXELS: usize = 1000;
/// YCB-Video class index of 004_sugar_box.
const SUGAR_BOX_CLASS: u32 = 3;
/// Drake (google_16k) frame -> YCB-Video model frame for 004_sugar_box (data README §2), m.
const SUGAR_BOX_OFFSET_M: [f64; 3] = [0.008353, 0.015205, -0.092422];
/// LM-O objects in the sample.
const LMO_OBJECTS: usize = 8;
/// LM-O sample: 5 frames, 8 instances each.
const LMO_INSTANCES: usize = 40;

#[test]
fn lmo_silhouettes_reproduce_bbox_obj_and_px_count_all() {
    lmo_silhouettes(false, BBOX_TOLERANCE_PX, PX_COUNT_TOLERANCE);
}

#[test]
fn lmo_silhouettes_match_bop_toolkit_exactly_with_its_pixel_shift() {
    lmo_silhouettes(true, 0, ALIGNED_PX_COUNT_TOLERANCE);
}

/// Renders every LM-O sample instance and checks `bbox_obj` (within `bbox_tol` px) and
/// `px_count_all` (within `count_tol`, relative); `aligned` uses bop_toolkit's pixel grid.
fn lmo_silhouettes(aligned: bool, bbox_tol: i32, count_tol: f64) {
    let Some(root) = shared_data("lmo_bop_sample") else {
        return;
    };
    let ds = Dataset::open(&root, None, "test", None).unwrap();
    assert_eq!(ds.objects.len(), LMO_OBJECTS);
    let meshes: std::collections::BTreeMap<u32, _> = ds
        .objects
        .keys()
        .map(|&id| {
            let path = root.join(format!("models/obj_{id:06}.ply"));
            (id, load_mesh(&path, LengthUnit::Millimetre).unwrap())
        })
        .collect();
    let mut checked = 0;
    let mut worst_bbox = 0;
    let mut worst_count: f64 = 0.0;
    for f in &ds.frames {
        let camera = Camera {
            intrinsics: f.intrinsics,
            width: f.width,
            height: f.height,
        };
        let camera = if aligned {
            camera.bop_toolkit_aligned()
        } else {
            camera
        };
        for inst in &f.instances {
            let (bbox, count) = render_silhouette_bbox(&camera, &meshes[&inst.obj_id], &inst.pose);
            let want_bbox = inst.bbox_obj.unwrap();
            let want_count = inst.px_counts.unwrap().all;
            let bbox = bbox.unwrap();
            let d = (0..4)
                .map(|k| (bbox[k] - want_bbox[k]).abs())
                .max()
                .unwrap();
            let rel = (count as f64 - want_count as f64).abs() / want_count as f64;
            println!(
                "im {} obj {}: bbox {bbox:?} vs {want_bbox:?}, px {count} vs {want_count} ({:+.3} %)",
                f.im_id,
                inst.obj_id,
                100.0 * (count as f64 / want_count as f64 - 1.0)
            );
            assert!(
                d <= bbox_tol,
                "im {} obj {}: bbox off by {d} px",
                f.im_id,
                inst.obj_id
            );
            assert!(
                rel <= count_tol,
                "im {} obj {}: px count off {rel}",
                f.im_id,
                inst.obj_id
            );
            worst_bbox = worst_bbox.max(d);
            worst_count = worst_count.max(rel);
            checked += 1;
        }
    }
    assert_eq!(checked, LMO_INSTANCES);
    println!(
        "worst bbox error {worst_bbox} px, worst px_count_all error {:.3} %",
        100.0 * worst_count
    );
}

#[test]
fn ycb_sugar_box_depth_matches_the_sensor() {
    let (Some(ycb), Some(meshes)) = (shared_data("ycbv_sample"), shared_data("ycb_meshes_drake"))
    else {
        return;
    };
    let ds = Dataset::open(&ycb, None, "test", None).unwrap();
    let frame = ds
        .frames
        .iter()
        .find(|f| {
            f.rgb_path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("000002"))
        })
        .expect("frame 000002");
    let inst = frame
        .instances
        .iter()
        .find(|i| i.obj_id == SUGAR_BOX_CLASS)
        .expect("004_sugar_box in frame 000002");
    let mut mesh = load_mesh(
        &meshes.join("004_sugar_box_textured.obj"),
        LengthUnit::Metre,
    )
    .unwrap();
    for v in &mut mesh.vertices_m {
        for k in 0..3 {
            v[k] += SUGAR_BOX_OFFSET_M[k];
        }
    }
    let camera = Camera {
        intrinsics: frame.intrinsics,
        width: frame.width,
        height: frame.height,
    };
    let object = RenderObject {
        mesh: &mesh,
        pose: inst.pose,
        shading: Shading::VertexColors,
        instance_id: 1,
    };
    let options = RenderOptions {
        color: false,
        ..RenderOptions::default()
    };
    let out = render(&camera, &[object], &Light::default(), &options);
    let size = Some((frame.width, frame.height));
    let raw = imageio::read_depth_raw(frame.depth_path.as_ref().unwrap(), size).unwrap();
    let sensor_m = imageio::depth_to_metres(&raw, frame.depth_scale_mm);
    let label = imageio::read_label(frame.label_path.as_ref().unwrap(), size).unwrap();
    let mut diffs: Vec<f64> = out
        .depth_m
        .iter()
        .zip(&sensor_m)
        .zip(label.as_raw())
        .filter(|&((&r, &s), &l)| r > 0.0 && s > 0.0 && u32::from(l) == SUGAR_BOX_CLASS)
        .map(|((&r, &s), _)| f64::from((r - s).abs()))
        .collect();
    assert!(
        diffs.len() >= YCB_MIN_PIXELS,
        "{} pixels compared",
        diffs.len()
    );
    diffs.sort_by(f64::total_cmp);
    let median = diffs[diffs.len() / 2];
    println!(
        "004_sugar_box: {} rendered px, {} compared, median |rendered - sensor| {:.2} mm",
        out.pixel_count(1),
        diffs.len(),
        median * 1000.0
    );
    assert!(median < YCB_DEPTH_MEDIAN_TOLERANCE_M, "median {median} m");
}
