//! Pose overlays: dots, boxes and axes land on hand-computed pixels, nothing outside the view
//! is drawn (and nothing panics), the PNG writer round-trips, and on the real YCB-Video sample
//! (when `shared/data` is present) the projected model points fall on their objects' labels.
//!
//! Run with `cargo test -p cfpose-data --test overlay`.

#![allow(clippy::unwrap_used)]

use cfpose_data::mesh::load_mesh;
use cfpose_data::overlay::{
    AXIS_COLOURS, CONTACT_SHEET_BACKGROUND, CONTACT_SHEET_GAP_PX, GT_BOX_COLOUR, OverlayObject,
    OverlayStyle, contact_sheet, draw_overlay, object_colour, write_overlay,
};
use cfpose_data::{Dataset, imageio};
use cfpose_geom::{Intrinsics, Pose, Vec3};
use cfpose_testkit::shared_data;
use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Vector3};

const BACKGROUND: [u8; 3] = [10, 20, 30];
/// Least fraction of an object's drawn dots on its own label (the data README measures 74-99 %
/// per object, lower where occluded), and over all objects of the sample together.
const MIN_ON_LABEL_PER_OBJECT: f64 = 0.70;
const MIN_ON_LABEL_POOLED: f64 = 0.80;
/// A pose this far off (metres, along camera x) must fail the label check: the control that
/// shows the check can fail.
const CONTROL_SHIFT_M: f64 = 0.05;
const MAX_ON_LABEL_SHIFTED: f64 = 0.5;

fn intr(f: f64, cx: f64, cy: f64) -> Intrinsics {
    Intrinsics::new(f, f, cx, cy).unwrap()
}

fn background(w: u32, h: u32) -> RgbImage {
    RgbImage::from_pixel(w, h, Rgb(BACKGROUND))
}

fn translation(x: f64, y: f64, z: f64) -> Pose {
    Pose::new(Matrix3::identity(), Vector3::new(x, y, z))
}

/// Pixels where `a` and `b` differ.
fn changed(a: &RgbImage, b: &RgbImage) -> Vec<(u32, u32)> {
    a.enumerate_pixels()
        .filter(|(x, y, p)| b.get_pixel(*x, *y) != *p)
        .map(|(x, y, _)| (x, y))
        .collect()
}

fn px(img: &RgbImage, x: u32, y: u32) -> [u8; 3] {
    img.get_pixel(x, y).0
}

/// Only dots: no box, axes or label.
fn dots(radius: u32, alpha: f32) -> OverlayStyle {
    OverlayStyle {
        point_radius_px: radius,
        point_alpha: alpha,
        bbox: false,
        axes: false,
        labels: false,
        ..OverlayStyle::default()
    }
}

/// Only the estimated box, 1 px wide.
fn box_only() -> OverlayStyle {
    OverlayStyle {
        max_points: 0,
        line_width_px: 1,
        axes: false,
        labels: false,
        ..OverlayStyle::default()
    }
}

/// The 8 corners of an axis-aligned cube of half-side `h` centred at the model origin.
fn cube(h: f64) -> Vec<Vec3> {
    (0..8)
        .map(|i| {
            let s = |bit: usize| if i & (1 << bit) != 0 { h } else { -h };
            [s(0), s(1), s(2)]
        })
        .collect()
}

fn blend(c: [u8; 3], bg: [u8; 3], a: f64) -> [u8; 3] {
    std::array::from_fn(|k| (a * f64::from(c[k]) + (1.0 - a) * f64::from(bg[k])).round() as u8)
}

#[test]
fn a_point_colours_its_hand_computed_pixel_and_nothing_else() {
    let k = intr(100.0, 32.0, 24.0);
    let bg = background(64, 48);
    let origin = [[0.0, 0.0, 0.0]];
    let colour = object_colour(3);
    // u = 100 * 0.1 / 1 + 32 = 42, v = 100 * 0.05 / 1 + 24 = 29.
    let obj = OverlayObject::new(3, translation(0.1, 0.05, 1.0), &origin);
    let img = draw_overlay(&bg, &k, std::slice::from_ref(&obj), &dots(0, 0.5));
    assert_eq!(changed(&img, &bg), vec![(42, 29)]);
    assert_eq!(px(&img, 42, 29), blend(colour, BACKGROUND, 0.5));

    let img = draw_overlay(&bg, &k, &[obj], &dots(0, 1.0));
    assert_eq!(px(&img, 42, 29), colour);

    // Radius 1: the plus of pixels within 1 px of the centre.
    let obj = OverlayObject::new(3, translation(0.1, 0.05, 1.0), &origin);
    let mut got = changed(&draw_overlay(&bg, &k, &[obj], &dots(1, 0.5)), &bg);
    got.sort_unstable();
    assert_eq!(got, vec![(41, 29), (42, 28), (42, 29), (42, 30), (43, 29)]);

    // Pixel centres are at integer coordinates: u = 42.4 is pixel 42, u = 42.6 pixel 43.
    for (tx, want_x) in [(0.104, 42), (0.106, 43)] {
        let obj = OverlayObject::new(3, translation(tx, 0.05, 1.0), &origin);
        let img = draw_overlay(&bg, &k, &[obj], &dots(0, 1.0));
        assert_eq!(changed(&img, &bg), vec![(want_x, 29)], "tx {tx}");
    }
}

#[test]
fn overlapping_dots_of_one_object_do_not_compound() {
    let k = intr(100.0, 32.0, 24.0);
    let bg = background(64, 48);
    let twice = [[0.0, 0.0, 0.0], [0.0005, 0.0, 0.0], [0.0, 0.0, 0.0]];
    let obj = OverlayObject::new(4, translation(0.1, 0.05, 1.0), &twice);
    let img = draw_overlay(&bg, &k, &[obj], &dots(0, 0.5));
    assert_eq!(px(&img, 42, 29), blend(object_colour(4), BACKGROUND, 0.5));
}

#[test]
fn cube_box_lands_on_hand_computed_pixels() {
    // fx 120, cube half-side 0.1 at z 1.1: the front face (z 1.0) spans 40 +- 12, 30 +- 12;
    // the back face (z 1.2) spans 40 +- 10, 30 +- 10.
    let k = intr(120.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = cube(0.1);
    let obj = OverlayObject::new(5, translation(0.0, 0.0, 1.1), &pts);
    let img = draw_overlay(&bg, &k, &[obj], &box_only());
    let c = object_colour(5);
    let corners = [
        (28, 18),
        (52, 18),
        (28, 42),
        (52, 42),
        (30, 20),
        (50, 20),
        (30, 40),
        (50, 40),
    ];
    for (x, y) in corners {
        assert_eq!(px(&img, x, y), c, "corner ({x}, {y})");
    }
    // Edge midpoints: front top and left, back top and left, one front-to-back edge.
    for (x, y) in [(40, 18), (28, 30), (40, 20), (30, 30), (29, 19), (51, 41)] {
        assert_eq!(px(&img, x, y), c, "edge pixel ({x}, {y})");
    }
    // Between the edges and inside the box the image is untouched.
    for (x, y) in [(40, 19), (40, 16), (40, 30), (29, 30), (26, 30)] {
        assert_eq!(px(&img, x, y), BACKGROUND, "off-edge pixel ({x}, {y})");
    }
    // Perimeters of the 25 px and 21 px squares, plus the middle pixel of each of the four
    // 2-px diagonals joining them.
    assert_eq!(changed(&img, &bg).len(), 4 * 24 + 4 * 20 + 4);
}

#[test]
fn ground_truth_box_is_drawn_grey_under_the_estimate() {
    let k = intr(120.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = cube(0.1);
    let mut obj = OverlayObject::new(5, translation(0.0, 0.0, 1.1), &pts);
    // The GT shifted by 0.01 m in x: its front face starts at u = 40 + 120 * -0.09 = 29.2.
    obj.gt_pose = Some(translation(0.01, 0.0, 1.1));
    let img = draw_overlay(&bg, &k, &[obj], &box_only());
    assert_eq!(px(&img, 29, 30), GT_BOX_COLOUR);
    assert_eq!(px(&img, 28, 30), object_colour(5));
}

#[test]
fn axes_colours_appear_at_projected_tips() {
    // fx 100, origin at (0.2, 0.1, 1.0) -> pixel (100, 70); axis length 0.5 * 0.5 = 0.25 m.
    let k = intr(100.0, 80.0, 60.0);
    let bg = background(160, 120);
    let style = OverlayStyle {
        max_points: 0,
        bbox: false,
        labels: false,
        line_width_px: 1,
        axis_length_fraction: 0.5,
        ..OverlayStyle::default()
    };
    let mut obj = OverlayObject::new(6, translation(0.2, 0.1, 1.0), &[]);
    obj.diameter_m = Some(0.5);
    let img = draw_overlay(&bg, &k, std::slice::from_ref(&obj), &style);
    let [red, green, blue] = AXIS_COLOURS;
    // x tip (0.45, 0.1, 1) -> (125, 70); y tip (0.2, 0.35, 1) -> (100, 95);
    // z tip (0.2, 0.1, 1.25) -> (96, 68).
    assert_eq!(px(&img, 125, 70), red);
    assert_eq!(px(&img, 112, 70), red);
    assert_eq!(px(&img, 100, 95), green);
    assert_eq!(px(&img, 100, 82), green);
    assert_eq!(px(&img, 96, 68), blue);
    assert_eq!(px(&img, 126, 70), BACKGROUND);
    assert_eq!(px(&img, 100, 96), BACKGROUND);

    // Rotated 90 degrees about camera z: model x now points down the image, model y left.
    obj.pose = Pose::new(
        Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        Vector3::new(0.2, 0.1, 1.0),
    );
    let img = draw_overlay(&bg, &k, &[obj], &style);
    assert_eq!(px(&img, 100, 95), red);
    assert_eq!(px(&img, 75, 70), green);
    assert_eq!(px(&img, 125, 70), BACKGROUND);
}

#[test]
fn objects_behind_the_camera_or_far_off_screen_draw_nothing() {
    let k = intr(120.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = cube(0.1);
    let everything = OverlayStyle::default();
    let poses = [
        translation(0.0, 0.0, -1.1),
        translation(0.0, 0.0, -0.2),
        translation(1000.0, 0.0, 1.0),
        translation(0.0, -1000.0, 1.0),
        translation(1e200, 1e200, 1.0),
        translation(-1e300, 0.0, 1e-300),
    ];
    for pose in poses {
        let mut obj = OverlayObject::new(7, pose, &pts);
        obj.label = Some("cube 0.50".into());
        obj.gt_pose = Some(pose);
        let img = draw_overlay(&bg, &k, &[obj], &everything);
        assert!(
            changed(&img, &bg).is_empty(),
            "pose t {:?} drew {} pixels",
            pose.t,
            changed(&img, &bg).len()
        );
    }
}

#[test]
fn non_finite_poses_and_points_are_skipped() {
    let k = intr(120.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = cube(0.1);
    let mut nan_pose = translation(0.0, 0.0, 1.1);
    nan_pose.r[(1, 2)] = f64::NAN;
    let nan_points = [[f64::NAN, 0.0, 0.0], [0.0, f64::INFINITY, 0.0]];
    let objects = [
        OverlayObject::new(1, nan_pose, &pts),
        OverlayObject::new(2, translation(0.0, 0.0, 1.1), &nan_points),
    ];
    let img = draw_overlay(&bg, &k, &objects, &OverlayStyle::default());
    assert!(changed(&img, &bg).is_empty());

    // A good estimate with a NaN ground truth keeps the estimate and drops the GT box.
    let mut obj = OverlayObject::new(5, translation(0.0, 0.0, 1.1), &pts);
    obj.gt_pose = Some(nan_pose);
    let img = draw_overlay(&bg, &k, &[obj], &box_only());
    assert_eq!(px(&img, 28, 18), object_colour(5));
    assert!(!img.pixels().any(|p| p.0 == GT_BOX_COLOUR));

    let bad_k = Intrinsics {
        fx: f64::NAN,
        ..intr(120.0, 40.0, 30.0)
    };
    let obj = OverlayObject::new(5, translation(0.0, 0.0, 1.1), &pts);
    assert!(changed(&draw_overlay(&bg, &bad_k, &[obj], &box_only()), &bg).is_empty());
}

#[test]
fn a_box_through_the_camera_plane_is_clipped_not_mirrored() {
    // A box from z = -1 to z = 3 in front of and behind the camera; its far face (z 3) spans
    // 40 +- 4, 30 +- 4, and its long edges run from those corners radially to the border.
    let k = intr(120.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = [[-0.1, -0.1, -2.0], [0.1, 0.1, 2.0]];
    let obj = OverlayObject::new(8, translation(0.0, 0.0, 1.0), &pts);
    let img = draw_overlay(&bg, &k, &[obj], &box_only());
    let c = object_colour(8);
    for (x, y) in [(36, 26), (44, 34), (40, 26), (32, 22), (59, 49), (20, 10)] {
        assert_eq!(px(&img, x, y), c, "({x}, {y})");
    }
    // Projecting the behind-camera corners naively would mirror them through the centre,
    // drawing across the far face.
    for (x, y) in [(38, 28), (40, 30), (42, 32)] {
        assert_eq!(px(&img, x, y), BACKGROUND, "({x}, {y})");
    }
}

#[test]
fn a_line_partly_outside_the_image_is_clipped() {
    // fx 100, cube half-side 0.1 at (0.35, 0, 1.1): the front top edge runs from (65, 20) to
    // (85, 20), past the right border (last column 79).
    let k = intr(100.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = cube(0.1);
    let obj = OverlayObject::new(9, translation(0.35, 0.0, 1.1), &pts);
    let img = draw_overlay(&bg, &k, &[obj], &box_only());
    for x in 65..80 {
        assert_eq!(px(&img, x, 20), object_colour(9), "({x}, 20)");
    }
    assert_eq!(px(&img, 70, 19), BACKGROUND);
    assert_eq!(px(&img, 70, 21), BACKGROUND);
    // Thick lines at the border paint their inside half.
    let thick = OverlayStyle {
        line_width_px: 5,
        ..box_only()
    };
    let obj = OverlayObject::new(9, translation(0.35, 0.0, 1.1), &pts);
    let img = draw_overlay(&bg, &k, &[obj], &thick);
    assert_eq!(px(&img, 79, 18), object_colour(9));
}

#[test]
fn labels_draw_text_near_the_box() {
    let k = intr(120.0, 80.0, 60.0);
    let bg = background(160, 120);
    let pts = cube(0.1);
    let style = OverlayStyle {
        max_points: 0,
        bbox: false,
        axes: false,
        ..OverlayStyle::default()
    };
    let mut obj = OverlayObject::new(10, translation(0.0, 0.2, 1.1), &pts);
    let plain = draw_overlay(&bg, &k, std::slice::from_ref(&obj), &style);
    assert!(changed(&plain, &bg).is_empty());
    obj.label = Some("meat 0.93".into());
    let img = draw_overlay(&bg, &k, &[obj], &style);
    let diff = changed(&img, &bg);
    assert!(diff.len() > 50, "only {} label pixels", diff.len());
    // The box's top-left is (68, 70) (front face, z 1.0): the label sits just above it.
    let (min_x, min_y) = diff
        .iter()
        .fold((u32::MAX, u32::MAX), |(a, b), &(x, y)| (a.min(x), b.min(y)));
    let max_y = diff.iter().map(|p| p.1).max().unwrap();
    assert_eq!(min_x, 68);
    assert!(min_y > 40 && max_y <= 70, "label rows {min_y}..={max_y}");
    // The swatch carries the object's colour.
    assert!(img.pixels().any(|p| p.0 == object_colour(10)));
}

#[test]
fn write_overlay_round_trips_as_png() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("overlay.png");
    let k = intr(120.0, 40.0, 30.0);
    let bg = background(80, 60);
    let pts = cube(0.1);
    let mut obj = OverlayObject::new(11, translation(0.0, 0.0, 1.1), &pts);
    obj.label = Some("cube".into());
    let style = OverlayStyle::default();
    write_overlay(&path, &bg, &k, std::slice::from_ref(&obj), &style).unwrap();
    let back = imageio::read_rgb(&path, Some((80, 60))).unwrap();
    assert_eq!(back, draw_overlay(&bg, &k, &[obj], &style));

    // A parent that is a file cannot be created as a folder.
    let file = dir.path().join("file");
    std::fs::write(&file, b"x").unwrap();
    assert!(write_overlay(&file.join("overlay.png"), &bg, &k, &[], &style).is_err());
}

#[test]
fn contact_sheet_tiles_row_major() {
    let colours = [[200, 0, 0], [0, 200, 0], [0, 0, 200]];
    let images: Vec<RgbImage> = colours
        .iter()
        .map(|c| RgbImage::from_pixel(80, 60, Rgb(*c)))
        .collect();
    let sheet = contact_sheet(&images, 2, 40).unwrap();
    let gap = CONTACT_SHEET_GAP_PX;
    assert_eq!(sheet.dimensions(), (2 * 40 + gap, 2 * 30 + gap));
    assert_eq!(px(&sheet, 10, 10), colours[0]);
    assert_eq!(px(&sheet, 40 + gap + 10, 10), colours[1]);
    assert_eq!(px(&sheet, 10, 30 + gap + 10), colours[2]);
    assert_eq!(
        px(&sheet, 40 + gap + 10, 30 + gap + 10),
        CONTACT_SHEET_BACKGROUND
    );
    assert_eq!(px(&sheet, 40, 10), CONTACT_SHEET_BACKGROUND);

    // More columns than images: one row.
    assert_eq!(
        contact_sheet(&images, 5, 40).unwrap().dimensions(),
        (3 * 40 + 2 * gap, 30)
    );
    assert!(contact_sheet(&images, 0, 40).is_err());
    assert!(contact_sheet(&images, 2, 0).is_err());
    assert!(contact_sheet(&[], 2, 40).is_err());
}

/// Fraction of the pixels the overlay draws for `obj` (opaque single-pixel dots on black)
/// whose label is `obj.obj_id`; also returns how many pixels were drawn.
fn on_label(
    obj: &OverlayObject,
    k: &Intrinsics,
    label: &image::GrayImage,
    (w, h): (u32, u32),
) -> (usize, usize) {
    let blank = RgbImage::new(w, h);
    let img = draw_overlay(&blank, k, std::slice::from_ref(obj), &dots(0, 1.0));
    let drawn = changed(&img, &blank);
    let on = drawn
        .iter()
        .filter(|&&(x, y)| u32::from(label.get_pixel(x, y)[0]) == obj.obj_id)
        .count();
    (on, drawn.len())
}

#[test]
fn ycb_gt_overlays_fall_on_their_labels() {
    let Some(root) = shared_data("ycbv_sample") else {
        return;
    };
    let ds = Dataset::open(&root, None, "test", None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (mut on_all, mut drawn_all, mut on_shifted, mut drawn_shifted) = (0, 0, 0, 0);
    for f in &ds.frames {
        let size = (f.width, f.height);
        let label = imageio::read_label(f.label_path.as_ref().unwrap(), Some(size)).unwrap();
        let rgb = imageio::read_rgb(&f.rgb_path, Some(size)).unwrap();
        let models: Vec<Vec<Vec3>> = f
            .instances
            .iter()
            .map(|i| {
                let o = &ds.objects[&i.obj_id];
                load_mesh(&o.eval_model_path, o.eval_model_unit)
                    .unwrap()
                    .vertices_m
            })
            .collect();
        let mut objects = Vec::new();
        for (inst, pts) in f.instances.iter().zip(&models) {
            assert_ne!(object_colour(inst.obj_id), [0, 0, 0]);
            let mut obj = OverlayObject::new(inst.obj_id, inst.pose, pts);
            obj.diameter_m = Some(ds.objects[&inst.obj_id].diameter_m);
            let (on, drawn) = on_label(&obj, &f.intrinsics, &label, size);
            let frac = on as f64 / drawn as f64;
            println!(
                "im {} class {}: {on}/{drawn} = {frac:.3}",
                f.im_id, inst.obj_id
            );
            assert!(
                drawn > 100,
                "im {} class {}: {drawn} px",
                f.im_id,
                inst.obj_id
            );
            assert!(
                frac >= MIN_ON_LABEL_PER_OBJECT,
                "im {} class {}: {frac:.3} of the dots on its label",
                f.im_id,
                inst.obj_id
            );
            on_all += on;
            drawn_all += drawn;

            let mut off = obj.clone();
            off.pose.t.x += CONTROL_SHIFT_M;
            let (on, drawn) = on_label(&off, &f.intrinsics, &label, size);
            on_shifted += on;
            drawn_shifted += drawn;

            obj.label = Some(format!("{} 1.00", ds.objects[&inst.obj_id].name));
            obj.gt_pose = Some(inst.pose);
            objects.push(obj);
        }
        let pooled = on_all as f64 / drawn_all as f64;
        assert!(pooled >= MIN_ON_LABEL_POOLED, "pooled {pooled:.3}");

        let path = dir.path().join(format!("{:06}-overlay.png", f.im_id));
        write_overlay(
            &path,
            &rgb,
            &f.intrinsics,
            &objects,
            &OverlayStyle::default(),
        )
        .unwrap();
        let back = imageio::read_rgb(&path, Some(size)).unwrap();
        assert!(changed(&back, &rgb).len() > 1000);
    }
    let shifted = on_shifted as f64 / drawn_shifted as f64;
    println!(
        "pooled {:.3}, shifted by {CONTROL_SHIFT_M} m {shifted:.3}",
        on_all as f64 / drawn_all as f64
    );
    assert!(
        shifted < MAX_ON_LABEL_SHIFTED,
        "shifted control {shifted:.3}"
    );
}
