//! Pose overlays, the qualitative figure of the Correlation Fusion paper (Fig. 4): an RGB
//! frame with, per estimated object, its model points projected as semi-transparent dots in
//! the object's colour, its 3D bounding box, its axes at the model origin (x red, y green,
//! z blue) and an optional text label; the ground-truth box, when given, thin in light grey.
//!
//! Projection follows [`Intrinsics::project`] (OpenCV, pixel centres at integer coordinates):
//! the point `(u, v)` lands on pixel `(round(u), round(v))`. Points nearer than
//! [`NEAR_PLANE_M`] (or behind the camera) are skipped; box and axis segments are clipped to
//! that plane in 3D and to the image in 2D, so a pose far off-screen draws nothing and costs
//! nothing. An object with a non-finite pose is skipped with a warning.
//!
//! Layers, bottom to top: every object's dots, the ground-truth boxes, the estimated boxes,
//! the axes, the labels, so no object's dots hide another object's box.
//!
//! Tests: `cargo test -p cfpose-data --lib overlay` and `--test overlay` (the latter checks
//! the projection on the real YCB-Video sample when `shared/data` is present).

use std::path::Path;

use cfpose_geom::{Intrinsics, Pose, Vec3};
use image::RgbImage;
use image::imageops::{self, FilterType};
use plotters::backend::RGBPixel;
use plotters::prelude::*;

// Labels use `crate::plot`'s embedded font, so they render the same on a headless machine.
use crate::plot::write_png_rgb8;
use crate::plot::{FONT_FAMILY, register_font};
use crate::{DataError, Result};

/// Camera-frame depth (metres) below which a point is not projected and a segment is cut.
pub const NEAR_PLANE_M: f64 = 1e-3;
/// Axis colours: x red, y green, z blue.
pub const AXIS_COLOURS: [[u8; 3]; 3] = [[255, 0, 0], [0, 255, 0], [0, 0, 255]];
/// Colour of the ground-truth box.
pub const GT_BOX_COLOUR: [u8; 3] = [220, 220, 220];
/// Gap between the tiles of a [`contact_sheet`], pixels.
pub const CONTACT_SHEET_GAP_PX: u32 = 2;
/// Background of a [`contact_sheet`] (gaps and the unused part of a tile).
pub const CONTACT_SHEET_BACKGROUND: [u8; 3] = [32, 32, 32];
/// Largest dot radius and line width honoured; larger style values are clamped, so a typo
/// cannot turn one dot into a billion-pixel fill.
pub const MAX_STROKE_PX: u32 = 32;

/// Object colours, indexed by `obj_id % len`. 24 entries, so every YCB-Video class (1..21)
/// and every LineMOD object (1..15) has its own; none is pure red, green or blue (the axes)
/// or near-white (the ground truth), and none is dark enough to vanish on a dark scene.
const PALETTE: [[u8; 3]; 24] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
    [174, 199, 232],
    [255, 187, 120],
    [152, 223, 138],
    [255, 152, 150],
    [197, 176, 213],
    [196, 156, 148],
    [247, 182, 210],
    [219, 219, 141],
    [158, 218, 229],
    [0, 128, 128],
    [210, 245, 60],
    [240, 50, 230],
    [128, 128, 0],
    [255, 215, 0],
];

/// Points used to estimate a diameter when none is given (the exact diameter is O(n^2)).
const DIAMETER_SAMPLE_POINTS: usize = 1000;

const DEFAULT_POINT_RADIUS_PX: u32 = 1;
const DEFAULT_POINT_ALPHA: f32 = 0.5;
const DEFAULT_LINE_WIDTH_PX: u32 = 2;
const DEFAULT_GT_LINE_WIDTH_PX: u32 = 1;
/// Enough for every YCB-Video `points.xyz` (2621 points) to be drawn whole.
const DEFAULT_MAX_POINTS: usize = 3000;
const DEFAULT_AXIS_LENGTH_FRACTION: f64 = 0.5;
const DEFAULT_LABEL_FONT_PX: u32 = 14;

/// Padding around a label's text, pixels.
const LABEL_PADDING_PX: i32 = 2;
/// Opacity of the dark box behind a label.
const LABEL_BACKGROUND_ALPHA: f64 = 0.6;
const LABEL_TEXT_COLOUR: RGBColor = WHITE;

/// One object to draw.
#[derive(Debug, Clone)]
pub struct OverlayObject<'a> {
    /// Picks the colour ([`object_colour`]).
    pub obj_id: u32,
    /// Text drawn above the box (e.g. `"025_mug 0.93"`); `None` for no label.
    pub label: Option<String>,
    /// Estimated pose, model -> camera, metres.
    pub pose: Pose,
    /// Ground-truth pose, drawn as a thin grey box for comparison.
    pub gt_pose: Option<Pose>,
    /// Model points or mesh vertices, model frame, metres.
    pub points_m: &'a [Vec3],
    /// Diameter for the axis length; `None` estimates it from the points.
    pub diameter_m: Option<f64>,
}

impl<'a> OverlayObject<'a> {
    /// An object with no label, no ground truth and its diameter estimated from the points.
    pub fn new(obj_id: u32, pose: Pose, points_m: &'a [Vec3]) -> Self {
        Self {
            obj_id,
            label: None,
            pose,
            gt_pose: None,
            points_m,
            diameter_m: None,
        }
    }
}

/// What to draw and how thick.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlayStyle {
    /// Dot radius; 0 colours one pixel per point.
    pub point_radius_px: u32,
    /// Dot opacity in [0, 1]; overlapping dots of one object do not compound.
    pub point_alpha: f32,
    /// Width of the estimated box and the axes; 0 draws no lines.
    pub line_width_px: u32,
    /// Width of the ground-truth box; 0 hides it.
    pub gt_line_width_px: u32,
    pub bbox: bool,
    pub axes: bool,
    /// Axis length as a fraction of the object's diameter.
    pub axis_length_fraction: f64,
    pub labels: bool,
    /// Label font size (pixel height).
    pub label_font_px: u32,
    /// At most this many points per object are drawn (an even stride); 0 draws none.
    pub max_points: usize,
}

impl Default for OverlayStyle {
    fn default() -> Self {
        Self {
            point_radius_px: DEFAULT_POINT_RADIUS_PX,
            point_alpha: DEFAULT_POINT_ALPHA,
            line_width_px: DEFAULT_LINE_WIDTH_PX,
            gt_line_width_px: DEFAULT_GT_LINE_WIDTH_PX,
            bbox: true,
            axes: true,
            axis_length_fraction: DEFAULT_AXIS_LENGTH_FRACTION,
            labels: true,
            label_font_px: DEFAULT_LABEL_FONT_PX,
            max_points: DEFAULT_MAX_POINTS,
        }
    }
}

/// The colour of an object id, from a fixed palette of 24 (ids 24 apart share a colour).
pub fn object_colour(obj_id: u32) -> [u8; 3] {
    PALETTE[obj_id as usize % PALETTE.len()]
}

/// `rgb` with `objects` drawn on it, at the resolution of `rgb` (the intrinsics must be those
/// of this image). Never fails: objects with a non-finite pose, non-finite points and
/// intrinsics that are not finite with positive focal lengths are skipped with a warning.
pub fn draw_overlay(
    rgb: &RgbImage,
    intr: &Intrinsics,
    objects: &[OverlayObject],
    style: &OverlayStyle,
) -> RgbImage {
    let mut img = rgb.clone();
    if img.width() == 0 || img.height() == 0 {
        return img;
    }
    let k = [intr.fx, intr.fy, intr.cx, intr.cy];
    if !k.iter().all(|v| v.is_finite()) || intr.fx <= 0.0 || intr.fy <= 0.0 {
        tracing::warn!(?intr, "overlay: unusable intrinsics, nothing drawn");
        return img;
    }
    let style = Sanitised::new(style);
    let drawable: Vec<&OverlayObject> = objects
        .iter()
        .filter(|o| {
            let ok = pose_is_finite(&o.pose);
            if !ok {
                tracing::warn!(
                    obj_id = o.obj_id,
                    "overlay: non-finite pose, object skipped"
                );
            }
            ok
        })
        .collect();

    let mut canvas = Canvas::new(&mut img);
    for obj in &drawable {
        draw_points(&mut canvas, intr, obj, &style);
    }
    for obj in &drawable {
        match obj.gt_pose {
            Some(gt) if !pose_is_finite(&gt) => {
                tracing::warn!(
                    obj_id = obj.obj_id,
                    "overlay: non-finite GT pose, box skipped"
                );
            }
            Some(gt) if style.gt_line_width_px > 0 => {
                if let Some(b) = ModelBox::of(obj.points_m) {
                    draw_box(
                        &mut canvas,
                        intr,
                        &gt,
                        &b,
                        GT_BOX_COLOUR,
                        style.gt_line_width_px,
                    );
                }
            }
            _ => {}
        }
    }
    if style.bbox && style.line_width_px > 0 {
        for obj in &drawable {
            if let Some(b) = ModelBox::of(obj.points_m) {
                let colour = object_colour(obj.obj_id);
                draw_box(
                    &mut canvas,
                    intr,
                    &obj.pose,
                    &b,
                    colour,
                    style.line_width_px,
                );
            }
        }
    }
    if style.axes && style.line_width_px > 0 {
        for obj in &drawable {
            draw_axes(&mut canvas, intr, obj, &style);
        }
    }
    if style.labels {
        let labels: Vec<Label> = drawable
            .iter()
            .filter_map(|o| Label::place(&canvas, intr, o))
            .collect();
        if !labels.is_empty()
            && let Err(e) = draw_labels(&mut img, &labels, style.label_font_px)
        {
            tracing::warn!("overlay: labels not drawn: {e}");
        }
    }
    img
}

/// Draws the overlay ([`draw_overlay`]) and writes it to `path` as PNG, atomically.
pub fn write_overlay(
    path: &Path,
    rgb: &RgbImage,
    intr: &Intrinsics,
    objects: &[OverlayObject],
    style: &OverlayStyle,
) -> Result<()> {
    let img = draw_overlay(rgb, intr, objects, style);
    write_png_rgb8(path, img.width(), img.height(), img.as_raw())
}

/// A grid of `images`, `cols` per row, each scaled to `tile_width` pixels wide (aspect kept,
/// bilinear), row-major in input order, tiles [`CONTACT_SHEET_GAP_PX`] apart. Tiles are as
/// tall as the tallest scaled image; shorter images sit at the top of theirs.
pub fn contact_sheet(images: &[RgbImage], cols: usize, tile_width: u32) -> Result<RgbImage> {
    let config = |field: &str, reason: String| DataError::Config {
        field: format!("contact_sheet.{field}"),
        reason,
    };
    if images.is_empty() {
        return Err(config("images", "no images".into()));
    }
    if cols == 0 {
        return Err(config("cols", "must be at least 1".into()));
    }
    if tile_width == 0 {
        return Err(config("tile_width", "must be at least 1".into()));
    }
    let mut tiles = Vec::with_capacity(images.len());
    for (i, im) in images.iter().enumerate() {
        if im.width() == 0 || im.height() == 0 {
            return Err(config(
                "images",
                format!("image {i} is empty ({}x{})", im.width(), im.height()),
            ));
        }
        let h = (f64::from(im.height()) * f64::from(tile_width) / f64::from(im.width()))
            .round()
            .max(1.0) as u32;
        tiles.push(imageops::resize(im, tile_width, h, FilterType::Triangle));
    }
    let tile_height = tiles.iter().map(RgbImage::height).max().unwrap_or(1);
    let cols = cols.min(tiles.len());
    let rows = tiles.len().div_ceil(cols);
    let extent = |n: usize, tile: u32| -> Result<u32> {
        u32::try_from(n)
            .ok()
            .and_then(|n| {
                let gaps = n.checked_sub(1)?.checked_mul(CONTACT_SHEET_GAP_PX)?;
                n.checked_mul(tile)?.checked_add(gaps)
            })
            .ok_or_else(|| config("tile_width", format!("a {n}-tile side overflows u32")))
    };
    let (w, h) = (extent(cols, tile_width)?, extent(rows, tile_height)?);
    let mut sheet = RgbImage::from_pixel(w, h, image::Rgb(CONTACT_SHEET_BACKGROUND));
    for (i, tile) in tiles.iter().enumerate() {
        let (c, r) = ((i % cols) as u32, (i / cols) as u32);
        let x = c * (tile_width + CONTACT_SHEET_GAP_PX);
        let y = r * (tile_height + CONTACT_SHEET_GAP_PX);
        imageops::replace(&mut sheet, tile, i64::from(x), i64::from(y));
    }
    Ok(sheet)
}

fn pose_is_finite(p: &Pose) -> bool {
    p.r.iter().chain(p.t.iter()).all(|v| v.is_finite())
}

fn point_is_finite(p: &Vec3) -> bool {
    p.iter().all(|v| v.is_finite())
}

/// The style with out-of-range values made harmless.
struct Sanitised {
    point_radius_px: i64,
    point_alpha: f64,
    line_width_px: u32,
    gt_line_width_px: u32,
    bbox: bool,
    axes: bool,
    axis_length_fraction: f64,
    labels: bool,
    label_font_px: u32,
    max_points: usize,
}

impl Sanitised {
    fn new(s: &OverlayStyle) -> Self {
        let alpha = if s.point_alpha.is_finite() {
            f64::from(s.point_alpha).clamp(0.0, 1.0)
        } else {
            f64::from(DEFAULT_POINT_ALPHA)
        };
        let fraction = if s.axis_length_fraction.is_finite() && s.axis_length_fraction > 0.0 {
            s.axis_length_fraction
        } else {
            DEFAULT_AXIS_LENGTH_FRACTION
        };
        Self {
            point_radius_px: i64::from(s.point_radius_px.min(MAX_STROKE_PX)),
            point_alpha: alpha,
            line_width_px: s.line_width_px.min(MAX_STROKE_PX),
            gt_line_width_px: s.gt_line_width_px.min(MAX_STROKE_PX),
            bbox: s.bbox,
            axes: s.axes,
            axis_length_fraction: fraction,
            labels: s.labels && s.label_font_px > 0,
            label_font_px: s.label_font_px,
            max_points: s.max_points,
        }
    }
}

/// At most `max` of `points`, an even stride through them (all when they fit).
fn subsample(points: &[Vec3], max: usize) -> impl Iterator<Item = &Vec3> {
    let stride = if max == 0 {
        usize::MAX
    } else {
        points.len().div_ceil(max).max(1)
    };
    points.iter().step_by(stride).take(max)
}

/// The image as a pixel grid addressed by signed coordinates; writes outside are dropped.
struct Canvas<'a> {
    img: &'a mut RgbImage,
    w: i64,
    h: i64,
}

impl<'a> Canvas<'a> {
    fn new(img: &'a mut RgbImage) -> Self {
        let (w, h) = (i64::from(img.width()), i64::from(img.height()));
        Self { img, w, h }
    }

    #[inline]
    fn contains(&self, x: i64, y: i64) -> bool {
        x >= 0 && y >= 0 && x < self.w && y < self.h
    }

    #[inline]
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if self.contains(x, y) {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }

    /// A `width` x `width` square centred on (x, y) (for even widths, one more pixel to the
    /// right and below).
    fn stamp(&mut self, x: i64, y: i64, width: u32, c: [u8; 3]) {
        let lo = -(i64::from(width.saturating_sub(1)) / 2);
        let hi = lo + i64::from(width) - 1;
        for dy in lo..=hi {
            for dx in lo..=hi {
                self.put(x + dx, y + dy, c);
            }
        }
    }
}

/// Projects a camera-frame point in front of the near plane to a pixel-space position whose
/// rounding is the pixel; `None` when not in front or not finite.
fn project(intr: &Intrinsics, p_cam: &Vec3) -> Option<[f64; 2]> {
    if p_cam[2].is_nan() || p_cam[2] < NEAR_PLANE_M {
        return None;
    }
    let uv = intr.project_unchecked(p_cam);
    (uv[0].is_finite() && uv[1].is_finite()).then_some(uv)
}

/// One object's dots, blended once per covered pixel so the tint is uniform.
fn draw_points(canvas: &mut Canvas, intr: &Intrinsics, obj: &OverlayObject, style: &Sanitised) {
    if style.max_points == 0 || style.point_alpha <= 0.0 {
        return;
    }
    let (w, h) = (canvas.w, canvas.h);
    let r = style.point_radius_px;
    let rf = r as f64;
    let mut covered = vec![false; (w * h) as usize];
    let mut any = false;
    for p in subsample(obj.points_m, style.max_points) {
        if !point_is_finite(p) {
            continue;
        }
        let Some([u, v]) = project(intr, &obj.pose.transform(p)) else {
            continue;
        };
        let (x, y) = (u.round(), v.round());
        // Range check before the cast, so a far-off point is dropped, not saturated.
        if x < -rf || y < -rf || x >= w as f64 + rf || y >= h as f64 + rf {
            continue;
        }
        let (x, y) = (x as i64, y as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r && canvas.contains(x + dx, y + dy) {
                    covered[((y + dy) * w + x + dx) as usize] = true;
                    any = true;
                }
            }
        }
    }
    if !any {
        return;
    }
    let colour = object_colour(obj.obj_id).map(f64::from);
    let a = style.point_alpha;
    for (i, _) in covered.iter().enumerate().filter(|(_, c)| **c) {
        let (x, y) = ((i as i64 % w) as u32, (i as i64 / w) as u32);
        let px = canvas.img.get_pixel_mut(x, y);
        for (channel, c) in px.0.iter_mut().zip(colour) {
            *channel = (a * c + (1.0 - a) * f64::from(*channel)).round() as u8;
        }
    }
}

/// The model-frame axis-aligned box of an object's points.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ModelBox {
    min: Vec3,
    max: Vec3,
}

impl ModelBox {
    /// Pairs of corner indices joined by an edge: corners differing in exactly one axis bit.
    const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (2, 3),
        (4, 5),
        (6, 7),
        (0, 2),
        (1, 3),
        (4, 6),
        (5, 7),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];

    /// The box of the finite points; `None` when there are none.
    fn of(points: &[Vec3]) -> Option<Self> {
        let mut finite = points.iter().filter(|p| point_is_finite(p));
        let first = *finite.next()?;
        let (mut min, mut max) = (first, first);
        for p in finite {
            for k in 0..3 {
                min[k] = min[k].min(p[k]);
                max[k] = max[k].max(p[k]);
            }
        }
        Some(Self { min, max })
    }

    /// Corner `i`: bit 0 picks max x, bit 1 max y, bit 2 max z.
    fn corners(&self) -> [Vec3; 8] {
        std::array::from_fn(|i| {
            std::array::from_fn(|k| {
                if i & (1 << k) != 0 {
                    self.max[k]
                } else {
                    self.min[k]
                }
            })
        })
    }
}

fn draw_box(
    canvas: &mut Canvas,
    intr: &Intrinsics,
    pose: &Pose,
    b: &ModelBox,
    colour: [u8; 3],
    width: u32,
) {
    let corners = b.corners().map(|c| pose.transform(&c));
    for (i, j) in ModelBox::EDGES {
        draw_segment(canvas, intr, corners[i], corners[j], colour, width);
    }
}

/// The diameter used for the axis length: the given one, else the largest distance within a
/// subsample of the points; `None` when neither is positive.
fn axis_diameter(obj: &OverlayObject) -> Option<f64> {
    if let Some(d) = obj.diameter_m.filter(|d| d.is_finite() && *d > 0.0) {
        return Some(d);
    }
    let sample: Vec<Vec3> = subsample(obj.points_m, DIAMETER_SAMPLE_POINTS)
        .filter(|p| point_is_finite(p))
        .copied()
        .collect();
    let d = cfpose_geom::model::diameter(&sample);
    (d > 0.0).then_some(d)
}

fn draw_axes(canvas: &mut Canvas, intr: &Intrinsics, obj: &OverlayObject, style: &Sanitised) {
    let Some(diameter_m) = axis_diameter(obj) else {
        return;
    };
    let length_m = style.axis_length_fraction * diameter_m;
    let origin = obj.pose.t_array();
    for (k, colour) in AXIS_COLOURS.iter().enumerate() {
        let mut tip = [0.0; 3];
        tip[k] = length_m;
        let tip_cam = obj.pose.transform(&tip);
        draw_segment(canvas, intr, origin, tip_cam, *colour, style.line_width_px);
    }
}

/// Cuts the camera-frame segment `a`-`b` to the half-space `z >= NEAR_PLANE_M`; `None` when
/// nothing of it is in front (or it is not finite).
fn clip_near(a: Vec3, b: Vec3) -> Option<(Vec3, Vec3)> {
    if !point_is_finite(&a) || !point_is_finite(&b) {
        return None;
    }
    let (da, db) = (a[2] - NEAR_PLANE_M, b[2] - NEAR_PLANE_M);
    if da < 0.0 && db < 0.0 {
        return None;
    }
    let cut = |from: Vec3, to: Vec3, d_from: f64, d_to: f64| -> Vec3 {
        let t = d_from / (d_from - d_to);
        let mut p: Vec3 = std::array::from_fn(|k| from[k] + t * (to[k] - from[k]));
        // Rounding may leave the cut a hair behind the plane.
        p[2] = p[2].max(NEAR_PLANE_M);
        p
    };
    match (da < 0.0, db < 0.0) {
        (true, false) => Some((cut(a, b, da, db), b)),
        (false, true) => Some((a, cut(b, a, db, da))),
        _ => Some((a, b)),
    }
}

/// Liang-Barsky: the part of segment `p0`-`p1` inside `[lo, hi]` on both axes.
fn clip_rect(
    p0: [f64; 2],
    p1: [f64; 2],
    lo: [f64; 2],
    hi: [f64; 2],
) -> Option<([f64; 2], [f64; 2])> {
    let d = [p1[0] - p0[0], p1[1] - p0[1]];
    if !d.iter().all(|v| v.is_finite()) {
        // Wider than f64 can span: nothing of it is worth drawing.
        return None;
    }
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for k in 0..2 {
        for (p, q) in [(-d[k], p0[k] - lo[k]), (d[k], hi[k] - p0[k])] {
            if p == 0.0 {
                if q < 0.0 {
                    return None;
                }
            } else {
                let t = q / p;
                if p < 0.0 {
                    t0 = t0.max(t);
                } else {
                    t1 = t1.min(t);
                }
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    let at = |t: f64| [p0[0] + t * d[0], p0[1] + t * d[1]];
    Some((at(t0), at(t1)))
}

/// Draws a camera-frame segment, cut to the near plane and to the image.
fn draw_segment(
    canvas: &mut Canvas,
    intr: &Intrinsics,
    a_cam: Vec3,
    b_cam: Vec3,
    colour: [u8; 3],
    width: u32,
) {
    let Some((a, b)) = clip_near(a_cam, b_cam) else {
        return;
    };
    let (Some(pa), Some(pb)) = (project(intr, &a), project(intr, &b)) else {
        return;
    };
    // The rectangle of pixel centres, widened by the stroke so a thick line just outside
    // still paints its inner half.
    let margin = f64::from(width);
    let lo = [-0.5 - margin; 2];
    let hi = [
        canvas.w as f64 - 0.5 + margin,
        canvas.h as f64 - 0.5 + margin,
    ];
    let Some((p0, p1)) = clip_rect(pa, pb, lo, hi) else {
        return;
    };
    // After clipping the segment spans at most the widened image, so the step count is
    // bounded by its diagonal.
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let steps = dx.abs().max(dy.abs()).ceil().max(1.0) as i64;
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let x = (p0[0] + t * dx).round() as i64;
        let y = (p0[1] + t * dy).round() as i64;
        canvas.stamp(x, y, width, colour);
    }
}

/// A label and where its text goes (top-left, pixels).
struct Label {
    text: String,
    colour: [u8; 3],
    /// Top-left of the projected box (or the projected origin when no corner is in front).
    anchor: [f64; 2],
}

impl Label {
    /// Places `obj`'s label at the top-left of its projected box; `None` without a label or
    /// when the object is not in view.
    fn place(canvas: &Canvas, intr: &Intrinsics, obj: &OverlayObject) -> Option<Self> {
        let text = obj.label.as_ref().filter(|t| !t.is_empty())?;
        let projected: Vec<[f64; 2]> = match ModelBox::of(obj.points_m) {
            Some(b) => b
                .corners()
                .iter()
                .filter_map(|c| project(intr, &obj.pose.transform(c)))
                .collect(),
            None => Vec::new(),
        };
        let projected = if projected.is_empty() {
            vec![project(intr, &obj.pose.t_array())?]
        } else {
            projected
        };
        let min = |k: usize| projected.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
        let max = |k: usize| {
            projected
                .iter()
                .map(|p| p[k])
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let (w, h) = (canvas.w as f64, canvas.h as f64);
        if max(0) < 0.0 || max(1) < 0.0 || min(0) > w || min(1) > h {
            return None;
        }
        Some(Self {
            text: text.clone(),
            colour: object_colour(obj.obj_id),
            anchor: [min(0), min(1)],
        })
    }
}

/// Draws each label above its anchor (inside the image), white on a dark box with a swatch
/// of the object's colour.
fn draw_labels(
    img: &mut RgbImage,
    labels: &[Label],
    font_px: u32,
) -> std::result::Result<(), String> {
    register_font();
    let (w, h) = img.dimensions();
    let backend = BitMapBackend::<RGBPixel>::with_buffer_and_format(img, (w, h))
        .map_err(|e| e.to_string())?;
    let root = backend.into_drawing_area();
    let font = (FONT_FAMILY, f64::from(font_px))
        .into_font()
        .color(&LABEL_TEXT_COLOUR);
    let (wi, hi) = (w as i32, h as i32);
    for label in labels {
        let (tw, th) = root
            .estimate_text_size(&label.text, &font)
            .map_err(|e| e.to_string())?;
        let (tw, th) = (tw as i32, th as i32);
        let swatch = th;
        let box_w = swatch + tw + 3 * LABEL_PADDING_PX;
        let box_h = th + 2 * LABEL_PADDING_PX;
        // Above the box when there is room, else just inside its top; always on the image.
        let x = (label.anchor[0].round() as i32).clamp(0, (wi - box_w).max(0));
        let above = label.anchor[1].round() as i32 - box_h;
        let y = if above >= 0 {
            above
        } else {
            label.anchor[1].round() as i32
        }
        .clamp(0, (hi - box_h).max(0));
        let [r, g, b] = label.colour;
        root.draw(&Rectangle::new(
            [(x, y), (x + box_w, y + box_h)],
            BLACK.mix(LABEL_BACKGROUND_ALPHA).filled(),
        ))
        .map_err(|e| e.to_string())?;
        let sx = x + LABEL_PADDING_PX;
        let sy = y + LABEL_PADDING_PX;
        root.draw(&Rectangle::new(
            [(sx, sy), (sx + swatch, sy + swatch)],
            RGBColor(r, g, b).filled(),
        ))
        .map_err(|e| e.to_string())?;
        root.draw(&Text::new(
            label.text.clone(),
            (sx + swatch + LABEL_PADDING_PX, sy),
            font.clone(),
        ))
        .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn palette_colours_are_distinct_and_avoid_axes_and_gt() {
        for (i, a) in PALETTE.iter().enumerate() {
            for b in &PALETTE[i + 1..] {
                assert_ne!(a, b);
            }
            assert!(!AXIS_COLOURS.contains(a));
            assert_ne!(*a, GT_BOX_COLOUR);
        }
        assert_eq!(object_colour(1), PALETTE[1]);
        assert_eq!(object_colour(25), PALETTE[1]);
        // Every YCB-Video class id has its own colour.
        let ycb: Vec<[u8; 3]> = (1..=21).map(object_colour).collect();
        for (i, a) in ycb.iter().enumerate() {
            assert!(!ycb[i + 1..].contains(a));
        }
    }

    #[test]
    fn subsample_strides_evenly_and_caps() {
        let pts: Vec<Vec3> = (0..10).map(|i| [f64::from(i), 0.0, 0.0]).collect();
        let xs = |max| subsample(&pts, max).map(|p| p[0]).collect::<Vec<_>>();
        assert_eq!(xs(100).len(), 10);
        assert_eq!(xs(5), vec![0.0, 2.0, 4.0, 6.0, 8.0]);
        // ceil(10 / 3) = 4: 0, 4, 8.
        assert_eq!(xs(3), vec![0.0, 4.0, 8.0]);
        assert!(xs(0).is_empty());
    }

    #[test]
    fn box_has_eight_corners_and_twelve_unit_edges() {
        let b = ModelBox::of(&[[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [f64::NAN, 9.0, 9.0]]).unwrap();
        assert_eq!(b.min, [0.0; 3]);
        assert_eq!(b.max, [1.0, 2.0, 3.0]);
        let c = b.corners();
        assert_eq!(c[0], [0.0, 0.0, 0.0]);
        assert_eq!(c[7], [1.0, 2.0, 3.0]);
        assert_eq!(c[5], [1.0, 0.0, 3.0]);
        for (i, j) in ModelBox::EDGES {
            // An edge changes exactly one coordinate.
            let changed = (0..3).filter(|&k| c[i][k] != c[j][k]).count();
            assert_eq!(changed, 1, "edge {i}-{j}");
        }
        let mut seen = ModelBox::EDGES.to_vec();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 12);
        assert!(ModelBox::of(&[]).is_none());
        assert!(ModelBox::of(&[[f64::INFINITY, 0.0, 0.0]]).is_none());
    }

    #[test]
    fn near_clip_cuts_at_the_plane() {
        assert!(clip_near([0.0, 0.0, -1.0], [1.0, 0.0, -2.0]).is_none());
        let (a, b) = clip_near([0.0, 0.0, -1.0], [2.0, 0.0, 1.0]).unwrap();
        // z goes -1 -> 1 along x 0 -> 2: the plane z = 1e-3 is crossed at x = 1 + 1e-3.
        assert!((a[0] - (1.0 + NEAR_PLANE_M)).abs() < 1e-12);
        assert!(a[2] >= NEAR_PLANE_M);
        assert_eq!(b, [2.0, 0.0, 1.0]);
        let (a, b) = clip_near([2.0, 0.0, 1.0], [0.0, 0.0, -1.0]).unwrap();
        assert_eq!(a, [2.0, 0.0, 1.0]);
        assert!((b[0] - (1.0 + NEAR_PLANE_M)).abs() < 1e-12);
        assert!(clip_near([f64::NAN, 0.0, 1.0], [0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn rect_clip_keeps_inside_part() {
        let (lo, hi) = ([0.0, 0.0], [10.0, 10.0]);
        let (a, b) = clip_rect([-5.0, 5.0], [15.0, 5.0], lo, hi).unwrap();
        assert_eq!((a, b), ([0.0, 5.0], [10.0, 5.0]));
        let (a, b) = clip_rect([2.0, 3.0], [4.0, 5.0], lo, hi).unwrap();
        assert_eq!((a, b), ([2.0, 3.0], [4.0, 5.0]));
        // Diagonal from (-10, -10) to (20, 20) keeps (0, 0)-(10, 10).
        let (a, b) = clip_rect([-10.0, -10.0], [20.0, 20.0], lo, hi).unwrap();
        assert_eq!((a, b), ([0.0, 0.0], [10.0, 10.0]));
        assert!(clip_rect([-5.0, -1.0], [15.0, -1.0], lo, hi).is_none());
        assert!(clip_rect([11.0, 0.0], [20.0, 10.0], lo, hi).is_none());
        assert!(clip_rect([1e300, 1e300], [2e300, -1e300], lo, hi).is_none());
    }

    #[test]
    fn sanitised_style_clamps() {
        let s = Sanitised::new(&OverlayStyle {
            point_radius_px: u32::MAX,
            point_alpha: f32::NAN,
            line_width_px: 1000,
            axis_length_fraction: -1.0,
            ..OverlayStyle::default()
        });
        assert_eq!(s.point_radius_px, i64::from(MAX_STROKE_PX));
        assert_eq!(s.point_alpha, f64::from(DEFAULT_POINT_ALPHA));
        assert_eq!(s.line_width_px, MAX_STROKE_PX);
        assert_eq!(s.axis_length_fraction, DEFAULT_AXIS_LENGTH_FRACTION);
        let s = Sanitised::new(&OverlayStyle {
            point_alpha: 7.0,
            ..OverlayStyle::default()
        });
        assert_eq!(s.point_alpha, 1.0);
    }

    #[test]
    fn stamp_widths() {
        let mut img = RgbImage::new(5, 5);
        let mut c = Canvas::new(&mut img);
        c.stamp(2, 2, 1, [9, 9, 9]);
        c.stamp(0, 0, 2, [7, 7, 7]);
        c.stamp(4, 4, 3, [5, 5, 5]);
        let lit = |img: &RgbImage| img.pixels().filter(|p| p.0 != [0, 0, 0]).count();
        // 1 + 4 + (the 2x2 of a 3x3 at the corner that lands inside).
        assert_eq!(lit(&img), 1 + 4 + 4);
        assert_eq!(img.get_pixel(1, 1).0, [7, 7, 7]);
        assert_eq!(img.get_pixel(3, 3).0, [5, 5, 5]);
    }
}
