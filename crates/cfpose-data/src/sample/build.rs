//! One sample from a frame held in memory: crop, pixel choice, back-projection, normalised
//! image, model points and target (steps 1-5 of the [module docs](super)).

use cfpose_geom::{DepthView, Intrinsics, Pose};
use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::augment::{JitterParams, ProceduralBackground, add_gaussian_noise};
use super::choose::choose_indices;
use super::crop::{CropMode, PixelBox, crop_box, place_crop};
use super::{LostReason, LostSample, Sample, SampleConfig, SampleId, SampleOutcome, normalise};
use crate::synth::sensor::GaussTable;
use crate::{DataError, FrameInfo, Result, imageio};

/// Colour channels of the RGB crop.
const CHANNELS: usize = 3;

/// The images of one frame: 8-bit RGB and depth in metres (row-major, one value per
/// pixel; 0, negative, NaN or infinite = no reading).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameImages {
    pub rgb: RgbImage,
    pub depth_m: Vec<f32>,
}

impl FrameImages {
    /// Checks that the depth has one value per RGB pixel.
    pub fn new(rgb: RgbImage, depth_m: Vec<f32>) -> Result<Self> {
        let f = Self { rgb, depth_m };
        f.check()?;
        Ok(f)
    }

    /// Reads a dataset frame's RGB and depth (converted with its `depth_scale_mm`), checking
    /// both against the frame's stated size. A frame without depth is an error naming it.
    pub fn load(frame: &FrameInfo) -> Result<Self> {
        let size = Some((frame.width, frame.height));
        let Some(depth_path) = &frame.depth_path else {
            return Err(DataError::invalid(
                &frame.rgb_path,
                "depth_path",
                "frame has no depth image; the sample builder needs depth",
            ));
        };
        let rgb = imageio::read_rgb(&frame.rgb_path, size)?;
        let raw = imageio::read_depth_raw(depth_path, size)?;
        Ok(Self {
            rgb,
            depth_m: imageio::depth_to_metres(&raw, frame.depth_scale_mm),
        })
    }

    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    pub fn height(&self) -> u32 {
        self.rgb.height()
    }

    /// Whether pixel `idx` (row-major) has a usable depth: finite and positive.
    #[inline]
    pub fn depth_valid(&self, idx: usize) -> bool {
        let d = self.depth_m[idx];
        d.is_finite() && d > 0.0
    }

    fn check(&self) -> Result<()> {
        let pixels = self.width() as usize * self.height() as usize;
        if self.depth_m.len() != pixels {
            return Err(DataError::Config {
                field: "depth_m".into(),
                reason: format!(
                    "{} depth values for a {}x{} RGB image",
                    self.depth_m.len(),
                    self.width(),
                    self.height()
                ),
            });
        }
        Ok(())
    }
}

/// The GT of a training or test sample.
#[derive(Debug, Clone, Copy)]
pub struct GtInput<'a> {
    /// Model -> camera, metres.
    pub pose: Pose,
    /// All model points, object frame, metres (M are picked per sample).
    pub model_points_m: &'a [[f32; 3]],
}

/// The object to sample in a frame.
#[derive(Debug, Clone, Copy)]
pub struct ObjectInput<'a> {
    pub id: SampleId,
    pub obj_id: u32,
    pub class_index: usize,
    pub symmetric: bool,
    /// Row-major mask over the whole frame: the object's pixels (GT, label or segmentation).
    pub mask: &'a [bool],
    /// The tight box to crop around (GT box, detector ROI); `None` = the mask's tight box.
    pub tight_box: Option<PixelBox>,
    pub gt: Option<GtInput<'a>>,
}

impl ObjectInput<'_> {
    /// The tight box: the given one, or the mask's; `None` when the mask is empty.
    pub fn resolve_box(&self, width: u32, height: u32) -> Option<PixelBox> {
        self.tight_box
            .filter(|b| !b.is_empty())
            .or_else(|| PixelBox::from_mask(self.mask, width, height))
    }
}

/// Image layers composited over the crop in training (crate-internal; [`super::set`] builds
/// them).
#[derive(Debug, Default)]
pub(crate) struct Layers<'a> {
    /// Jitter of the frame's own pixels.
    pub jitter: Option<JitterParams>,
    pub background: Option<BackgroundLayer<'a>>,
    pub noise: Option<Noise<'a>>,
    pub front: Option<FrontLayer<'a>>,
}

/// Replaces the frame's background pixels.
#[derive(Debug)]
pub(crate) struct BackgroundLayer<'a> {
    /// Row-major over the frame: pixels of no annotated object.
    pub is_background: &'a [bool],
    pub source: BackgroundSource<'a>,
}

#[derive(Debug)]
pub(crate) enum BackgroundSource<'a> {
    Frame {
        rgb: &'a RgbImage,
        jitter: Option<JitterParams>,
    },
    Procedural(ProceduralBackground),
}

/// Additive Gaussian RGB noise.
#[derive(Debug)]
pub(crate) struct Noise<'a> {
    pub sigma: f32,
    pub table: &'a GaussTable,
    pub seed: u64,
}

/// Occluder pixels pasted from another frame.
#[derive(Debug)]
pub(crate) struct FrontLayer<'a> {
    pub rgb: &'a RgbImage,
    /// Row-major over the frame: the pasted pixels.
    pub is_front: &'a [bool],
    pub jitter: Option<JitterParams>,
}

/// Builds the sample of one object in a frame.
///
/// * `crop_size`: a `(height, width)` crop to use instead of the snapped one (a batch's
///   common size, see the module docs); ignored by [`CropMode::Resize`].
/// * `rng`: the pixel subset and the model-point subset are drawn from it.
///
/// Returns [`SampleOutcome::Lost`] when the mask is empty or the crop has fewer valid pixels
/// than `cfg.min_valid_pixels` (at least one is always needed); errors only on inconsistent
/// input (sizes, settings).
pub fn build_sample(
    frame: &FrameImages,
    intrinsics: &Intrinsics,
    object: &ObjectInput<'_>,
    cfg: &SampleConfig,
    crop_size: Option<(u32, u32)>,
    rng: &mut impl Rng,
) -> Result<SampleOutcome> {
    build_with(
        frame,
        intrinsics,
        object,
        cfg,
        crop_size,
        &Layers::default(),
        rng,
    )
}

fn config_error(field: &str, reason: String) -> DataError {
    DataError::Config {
        field: field.into(),
        reason,
    }
}

fn check_inputs(frame: &FrameImages, object: &ObjectInput<'_>, cfg: &SampleConfig) -> Result<()> {
    frame.check()?;
    let pixels = frame.width() as usize * frame.height() as usize;
    if object.mask.len() != pixels {
        return Err(config_error(
            "mask",
            format!(
                "{} mask values for a {}x{} frame",
                object.mask.len(),
                frame.width(),
                frame.height()
            ),
        ));
    }
    if cfg.num_points == 0 {
        return Err(config_error("num_points", "must be at least 1".into()));
    }
    if cfg.crop == (CropMode::Resize { size: 0 }) {
        return Err(config_error("crop.size", "must be at least 1".into()));
    }
    if let Some(gt) = &object.gt
        && cfg.num_model_points > 0
        && gt.model_points_m.is_empty()
    {
        return Err(config_error(
            "model_points_m",
            format!("object {} has no model points", object.obj_id),
        ));
    }
    Ok(())
}

/// The crop of `object` under `cfg`, or `None` when its mask is empty.
pub(crate) fn object_crop(
    frame: &FrameImages,
    object: &ObjectInput<'_>,
    cfg: &SampleConfig,
    crop_size: Option<(u32, u32)>,
) -> Option<PixelBox> {
    let (w, h) = (frame.width(), frame.height());
    let tight = object.resolve_box(w, h)?;
    Some(match (cfg.crop, crop_size) {
        (CropMode::Reference, Some(size)) => place_crop(&tight, size, w, h),
        (mode, _) => crop_box(&tight, mode, w, h),
    })
}

/// The source row (or column) offset inside a crop side of `src` pixels that output index
/// `i` of `out` samples by nearest neighbour (pixel centres aligned).
#[inline]
fn nearest(i: u32, out: u32, src: u32) -> u32 {
    (((2 * u64::from(i) + 1) * u64::from(src)) / (2 * u64::from(out))).min(u64::from(src) - 1)
        as u32
}

pub(crate) fn build_with(
    frame: &FrameImages,
    intrinsics: &Intrinsics,
    object: &ObjectInput<'_>,
    cfg: &SampleConfig,
    crop_size: Option<(u32, u32)>,
    layers: &Layers<'_>,
    rng: &mut impl Rng,
) -> Result<SampleOutcome> {
    check_inputs(frame, object, cfg)?;
    let lost = |reason| {
        Ok(SampleOutcome::Lost(LostSample {
            id: object.id,
            obj_id: object.obj_id,
            reason,
        }))
    };
    let Some(crop) = object_crop(frame, object, cfg, crop_size) else {
        return lost(LostReason::EmptyMask);
    };
    let (out_h, out_w) = match cfg.crop {
        CropMode::Reference => (crop.height(), crop.width()),
        CropMode::Resize { size } => (size, size),
    };
    // The model-point draw gets its own stream, so it does not depend on the pixel count.
    let mut model_rng = ChaCha8Rng::seed_from_u64(rng.random());

    let fw = frame.width() as usize;
    let (ch, cw) = (crop.height(), crop.width());
    // Valid output pixels: (output index, source row, source column).
    let mut candidates: Vec<(u32, u32, u32)> = Vec::new();
    for i in 0..out_h {
        let r = crop.rmin
            + if out_h == ch {
                i
            } else {
                nearest(i, out_h, ch)
            };
        for j in 0..out_w {
            let c = crop.cmin
                + if out_w == cw {
                    j
                } else {
                    nearest(j, out_w, cw)
                };
            let idx = r as usize * fw + c as usize;
            if object.mask[idx] && frame.depth_valid(idx) {
                candidates.push((i * out_w + j, r, c));
            }
        }
    }
    let num_valid = candidates.len();
    let needed = cfg.min_valid_pixels.max(1);
    if num_valid == 0 {
        return lost(LostReason::NoValidPixels);
    }
    if num_valid < needed {
        return lost(LostReason::TooFewValidPixels {
            found: num_valid,
            needed,
        });
    }
    let chosen = choose_indices(num_valid, cfg.num_points, rng);
    let mut choose = Vec::with_capacity(chosen.len());
    let mut cloud_m = Vec::with_capacity(chosen.len());
    for &k in &chosen {
        let (out_idx, r, c) = candidates[k];
        let z = frame.depth_m[r as usize * fw + c as usize];
        let p = intrinsics.backproject(f64::from(c), f64::from(r), f64::from(z));
        choose.push(i64::from(out_idx));
        cloud_m.push(p.map(|v| v as f32));
    }

    let (model_points_m, target_m) = match &object.gt {
        Some(gt) if cfg.num_model_points > 0 => {
            let picked = choose_indices(
                gt.model_points_m.len(),
                cfg.num_model_points,
                &mut model_rng,
            );
            let model: Vec<[f32; 3]> = picked.iter().map(|&i| gt.model_points_m[i]).collect();
            let target = model
                .iter()
                .map(|m| gt.pose.transform(&m.map(f64::from)).map(|v| v as f32))
                .collect();
            (model, target)
        }
        _ => (Vec::new(), Vec::new()),
    };

    let view = cfg
        .depth_view
        .then(|| depth_window(frame, intrinsics, &crop));
    let pixels = compose_crop(frame, &crop, layers);
    let pixels = if (out_h, out_w) == (ch, cw) {
        pixels
    } else {
        resize_bilinear(&pixels, (ch, cw), (out_h, out_w))
    };
    Ok(SampleOutcome::Sample(Box::new(Sample {
        id: object.id,
        obj_id: object.obj_id,
        class_index: object.class_index,
        symmetric: object.symmetric,
        crop,
        crop_hw: (out_h, out_w),
        image: normalise_chw(&pixels),
        choose,
        cloud_m,
        model_points_m,
        target_m,
        pose: object.gt.map(|g| g.pose),
        add_t_m: [0.0; 3],
        num_valid,
        view,
    })))
}

/// The frame's depth around `crop` ([`Sample::view`]): the crop grown by half its longer
/// side each way, within the frame, so that a pose that puts part of the object beside the
/// crop is seen there too.
fn depth_window(frame: &FrameImages, intrinsics: &Intrinsics, crop: &PixelBox) -> DepthView {
    let (w, h) = (frame.width(), frame.height());
    let grow = crop.height().max(crop.width()).div_ceil(2);
    let (c0, r0) = (
        crop.cmin.saturating_sub(grow),
        crop.rmin.saturating_sub(grow),
    );
    let (c1, r1) = ((crop.cmax + grow).min(w), (crop.rmax + grow).min(h));
    let fw = w as usize;
    let depth: Vec<f32> = (r0..r1)
        .flat_map(|r| {
            let row = r as usize * fw;
            frame.depth_m[row + c0 as usize..row + c1 as usize]
                .iter()
                .copied()
        })
        .collect();
    DepthView::new(*intrinsics, (c0, r0), (c1 - c0, r1 - r0), depth)
        .unwrap_or_else(|e| unreachable!("the window's size is its pixel count: {e}"))
}

/// The crop of an RGB image as interleaved `f32` on the 0-255 scale.
fn crop_f32(rgb: &RgbImage, crop: &PixelBox) -> Vec<f32> {
    let w = rgb.width() as usize;
    let raw = rgb.as_raw();
    let mut out = Vec::with_capacity(crop.height() as usize * crop.width() as usize * CHANNELS);
    for r in crop.rmin..crop.rmax {
        let start = (r as usize * w + crop.cmin as usize) * CHANNELS;
        let end = (r as usize * w + crop.cmax as usize) * CHANNELS;
        out.extend(raw[start..end].iter().map(|&v| f32::from(v)));
    }
    out
}

/// Calls `f(k, frame_index)` for every crop pixel `k` (row-major in the crop).
fn for_crop_pixels(crop: &PixelBox, frame_width: u32, mut f: impl FnMut(usize, usize)) {
    let mut k = 0;
    for r in crop.rmin..crop.rmax {
        for c in crop.cmin..crop.cmax {
            f(k, r as usize * frame_width as usize + c as usize);
            k += 1;
        }
    }
}

/// The crop's RGB with the training layers applied, in the reference's order: jitter,
/// background, noise, occluder.
fn compose_crop(frame: &FrameImages, crop: &PixelBox, layers: &Layers<'_>) -> Vec<f32> {
    let mut px = crop_f32(&frame.rgb, crop);
    if let Some(j) = &layers.jitter {
        j.apply(&mut px);
    }
    let fw = frame.width();
    if let Some(bg) = &layers.background {
        match &bg.source {
            BackgroundSource::Frame { rgb, jitter } => {
                let mut other = crop_f32(rgb, crop);
                if let Some(j) = jitter {
                    j.apply(&mut other);
                }
                for_crop_pixels(crop, fw, |k, idx| {
                    if bg.is_background[idx] {
                        px[k * CHANNELS..(k + 1) * CHANNELS]
                            .copy_from_slice(&other[k * CHANNELS..(k + 1) * CHANNELS]);
                    }
                });
            }
            BackgroundSource::Procedural(p) => {
                let cw = crop.width() as usize;
                for_crop_pixels(crop, fw, |k, idx| {
                    if bg.is_background[idx] {
                        let (r, c) = (crop.rmin + (k / cw) as u32, crop.cmin + (k % cw) as u32);
                        px[k * CHANNELS..(k + 1) * CHANNELS].copy_from_slice(&p.colour(
                            r,
                            c,
                            fw,
                            frame.height(),
                        ));
                    }
                });
            }
        }
    }
    if let Some(n) = &layers.noise {
        add_gaussian_noise(
            &mut px,
            n.sigma,
            n.table,
            &mut ChaCha8Rng::seed_from_u64(n.seed),
        );
    }
    if let Some(front) = &layers.front {
        let mut other = crop_f32(front.rgb, crop);
        if let Some(j) = &front.jitter {
            j.apply(&mut other);
        }
        for_crop_pixels(crop, fw, |k, idx| {
            if front.is_front[idx] {
                px[k * CHANNELS..(k + 1) * CHANNELS]
                    .copy_from_slice(&other[k * CHANNELS..(k + 1) * CHANNELS]);
            }
        });
    }
    px
}

/// Bilinear resize of interleaved RGB, pixel centres aligned, edges clamped.
fn resize_bilinear(src: &[f32], (sh, sw): (u32, u32), (oh, ow): (u32, u32)) -> Vec<f32> {
    let coord = |i: u32, out: u32, src: u32| -> (usize, usize, f32) {
        let s = ((i as f32 + 0.5) * src as f32 / out as f32 - 0.5).clamp(0.0, (src - 1) as f32);
        let lo = s.floor() as usize;
        (lo, (lo + 1).min(src as usize - 1), s - lo as f32)
    };
    let cols: Vec<_> = (0..ow).map(|j| coord(j, ow, sw)).collect();
    let mut out = Vec::with_capacity(oh as usize * ow as usize * CHANNELS);
    let at = |r: usize, c: usize, ch: usize| src[(r * sw as usize + c) * CHANNELS + ch];
    for i in 0..oh {
        let (r0, r1, fy) = coord(i, oh, sh);
        for &(c0, c1, fx) in &cols {
            for ch in 0..CHANNELS {
                let top = at(r0, c0, ch) + (at(r0, c1, ch) - at(r0, c0, ch)) * fx;
                let bottom = at(r1, c0, ch) + (at(r1, c1, ch) - at(r1, c0, ch)) * fx;
                out.push(top + (bottom - top) * fy);
            }
        }
    }
    out
}

/// Interleaved `h x w x 3` on the 0-255 scale -> normalised `3 x h x w`.
fn normalise_chw(px: &[f32]) -> Vec<f32> {
    let n = px.len() / CHANNELS;
    let mut out = vec![0.0; px.len()];
    for (k, p) in px.chunks_exact(CHANNELS).enumerate() {
        for ch in 0..CHANNELS {
            out[ch * n + k] = normalise(p[ch], ch);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    const W: u32 = 64;
    const H: u32 = 48;

    fn intr() -> Intrinsics {
        Intrinsics::new(500.0, 400.0, 31.5, 23.5).unwrap()
    }

    fn id() -> SampleId {
        SampleId {
            scene_id: 1,
            im_id: 2,
            gt_index: Some(0),
        }
    }

    /// A frame with colour (col, row, 7) and depth 1 m, and a mask over `rows x cols`.
    fn frame_and_mask(
        rows: std::ops::Range<u32>,
        cols: std::ops::Range<u32>,
    ) -> (FrameImages, Vec<bool>) {
        let rgb = RgbImage::from_fn(W, H, |x, y| Rgb([x as u8, y as u8, 7]));
        let depth = vec![1.0; (W * H) as usize];
        let mut mask = vec![false; (W * H) as usize];
        for r in rows {
            for c in cols.clone() {
                mask[(r * W + c) as usize] = true;
            }
        }
        (FrameImages::new(rgb, depth).unwrap(), mask)
    }

    fn object(mask: &[bool]) -> ObjectInput<'_> {
        ObjectInput {
            id: id(),
            obj_id: 5,
            class_index: 2,
            symmetric: false,
            mask,
            tight_box: None,
            gt: None,
        }
    }

    fn cfg(n: usize) -> SampleConfig {
        SampleConfig::reference(n, 0)
    }

    fn build(frame: &FrameImages, obj: &ObjectInput<'_>, cfg: &SampleConfig) -> SampleOutcome {
        build_sample(
            frame,
            &intr(),
            obj,
            cfg,
            None,
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap()
    }

    #[test]
    fn back_projection_of_a_known_pixel() {
        // One pixel at row 10, column 20, depth 2 m.
        let (mut frame, mask) = frame_and_mask(10..11, 20..21);
        frame.depth_m[10 * W as usize + 20] = 2.0;
        let s = build(&frame, &object(&mask), &cfg(3)).sample().unwrap();
        // x = (20 - 31.5) * 2 / 500 = -0.046, y = (10 - 23.5) * 2 / 400 = -0.0675.
        let want = [-0.046f32, -0.0675, 2.0];
        assert_eq!(s.cloud_m.len(), 3);
        for p in &s.cloud_m {
            for (a, b) in p.iter().zip(want) {
                assert!((a - b).abs() < 1e-6, "{p:?}");
            }
        }
        // Tight box rows 10..11, cols 20..21 -> 40 x 40 centred at (10, 20): rows 0..40
        // (shifted down), cols 0..40; the pixel is at 10 * 40 + 20 in the crop.
        assert_eq!(
            s.crop,
            PixelBox {
                rmin: 0,
                rmax: 40,
                cmin: 0,
                cmax: 40
            }
        );
        assert_eq!(s.choose, vec![420, 420, 420]);
        assert_eq!(s.num_valid, 1);
        assert_eq!((s.crop_hw, s.image.len()), ((40, 40), 3 * 40 * 40));
        // Image value at the chosen pixel: R = column 20, G = row 10, B = 7.
        let n = 1600;
        assert!((s.image[420] - normalise(20.0, 0)).abs() < 1e-4);
        assert!((s.image[n + 420] - normalise(10.0, 1)).abs() < 1e-4);
        assert!((s.image[2 * n + 420] - normalise(7.0, 2)).abs() < 1e-4);
    }

    #[test]
    fn the_depth_view_is_the_crop_grown_by_half_within_the_frame_when_asked() {
        let (mut frame, mask) = frame_and_mask(2..4, 2..4);
        for (i, d) in frame.depth_m.iter_mut().enumerate() {
            *d = 0.5 + i as f32 * 1e-4;
        }
        let s = build(&frame, &object(&mask), &cfg(10)).sample().unwrap();
        assert!(s.view.is_none(), "training samples carry no depth view");
        let asked = SampleConfig {
            depth_view: true,
            ..cfg(10)
        };
        let s = build(&frame, &object(&mask), &asked).sample().unwrap();
        let crop = PixelBox {
            rmin: 0,
            rmax: 40,
            cmin: 0,
            cmax: 40,
        };
        assert_eq!(s.crop, crop);
        // 40 x 40 grown by 20 each way: columns 0..60 of 64, rows 0..48 (the frame's).
        let v = s.view.unwrap();
        assert_eq!((v.origin, v.size, v.intrinsics), ((0, 0), (60, 48), intr()));
        for r in 0..H {
            for c in 0..W {
                let want = (c < 60).then(|| frame.depth_m[(r * W + c) as usize]);
                assert_eq!(v.depth_at(f64::from(c), f64::from(r)), want, "({r}, {c})");
            }
        }
    }

    #[test]
    fn wrap_pad_and_subset_in_the_crop() {
        // 2 x 3 = 6 valid pixels, N = 10: wrap padding in crop order.
        let (frame, mask) = frame_and_mask(20..22, 30..33);
        let s = build(&frame, &object(&mask), &cfg(10)).sample().unwrap();
        let c = s.crop;
        let idx = |r: u32, col: u32| i64::from((r - c.rmin) * c.width() + (col - c.cmin));
        let base = [
            idx(20, 30),
            idx(20, 31),
            idx(20, 32),
            idx(21, 30),
            idx(21, 31),
            idx(21, 32),
        ];
        let want: Vec<i64> = (0..10).map(|i| base[i % 6]).collect();
        assert_eq!(s.choose, want);
        // 6 valid, N = 4: ascending subset of exactly 4 of them.
        let s = build(&frame, &object(&mask), &cfg(4)).sample().unwrap();
        assert_eq!(s.choose.len(), 4);
        assert!(s.choose.windows(2).all(|w| w[0] < w[1]));
        assert!(s.choose.iter().all(|i| base.contains(i)));
        assert_eq!(s.num_valid, 6);
    }

    #[test]
    fn zero_valid_pixels_is_lost_not_a_panic() {
        let (mut frame, mask) = frame_and_mask(5..8, 5..8);
        // Mask exists but no pixel has depth: lost.
        frame.depth_m.iter_mut().for_each(|d| *d = 0.0);
        let out = build(&frame, &object(&mask), &cfg(10));
        assert!(matches!(
            out,
            SampleOutcome::Lost(LostSample {
                reason: LostReason::NoValidPixels,
                obj_id: 5,
                ..
            })
        ));
        // Empty mask: lost.
        let empty = vec![false; (W * H) as usize];
        let out = build(&frame, &object(&empty), &cfg(10));
        assert!(matches!(
            out,
            SampleOutcome::Lost(LostSample {
                reason: LostReason::EmptyMask,
                ..
            })
        ));
        // Too few for the training minimum.
        let (frame, mask) = frame_and_mask(5..8, 5..8);
        let train = SampleConfig {
            min_valid_pixels: 10,
            ..cfg(10)
        };
        let out = build(&frame, &object(&mask), &train);
        assert!(matches!(
            out,
            SampleOutcome::Lost(LostSample {
                reason: LostReason::TooFewValidPixels {
                    found: 9,
                    needed: 10
                },
                ..
            })
        ));
    }

    #[test]
    fn nan_inf_and_non_positive_depth_are_never_chosen() {
        let (mut frame, mask) = frame_and_mask(10..14, 10..14);
        let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 0.0];
        for (k, v) in bad.iter().enumerate() {
            frame.depth_m[(10 * W + 10 + k as u32) as usize] = *v;
        }
        for n in [4, 11, 100] {
            let s = build(&frame, &object(&mask), &cfg(n)).sample().unwrap();
            assert_eq!(s.num_valid, 16 - 4); // row 10, columns 10..14 all bad
            assert!(
                s.cloud_m
                    .iter()
                    .all(|p| p.iter().all(|v| v.is_finite()) && p[2] == 1.0)
            );
        }
    }

    #[test]
    fn crops_at_the_border_and_in_tiny_images() {
        // A 30 x 20 frame, object in the bottom-right 3 x 3 corner: the crop is the whole
        // frame (the snapped 40 x 40 does not fit).
        let rgb = RgbImage::from_pixel(30, 20, Rgb([1, 2, 3]));
        let frame = FrameImages::new(rgb, vec![0.5; 600]).unwrap();
        let mut mask = vec![false; 600];
        for r in 17..20 {
            for c in 27..30 {
                mask[r * 30 + c] = true;
            }
        }
        let obj = object(&mask);
        let s = build(&frame, &obj, &cfg(5)).sample().unwrap();
        assert_eq!(
            s.crop,
            PixelBox {
                rmin: 0,
                rmax: 20,
                cmin: 0,
                cmax: 30
            }
        );
        assert_eq!(s.num_valid, 9);
        assert!(
            s.choose.iter().all(|&i| i / 30 >= 17 && i % 30 >= 27),
            "{:?}",
            s.choose
        );
        // Resized to 8 x 8: only output (7, 7) lands in the corner (source (18, 28)).
        let resized = SampleConfig {
            crop: CropMode::Resize { size: 8 },
            ..cfg(5)
        };
        let s = build(&frame, &obj, &resized).sample().unwrap();
        assert_eq!((s.crop_hw, s.image.len()), ((8, 8), 3 * 64));
        assert_eq!(s.choose, vec![63; 5]);
        assert_eq!(s.num_valid, 1);
    }

    #[test]
    fn resize_uses_source_coordinates_and_depth() {
        // Object 30 x 30 at rows 5..35, columns 10..40 of the 64 x 48 frame: snapped 40 x 40,
        // resized to 20 x 20, so output (i, j) takes its validity, coordinates and depth
        // from source offset (floor((2i + 1) * 40 / 40), ...) = (2i + 1, 2j + 1).
        let (mut frame, mask) = frame_and_mask(5..35, 10..40);
        for (k, d) in frame.depth_m.iter_mut().enumerate() {
            *d = 1.0 + k as f32 * 1e-4;
        }
        let resized = SampleConfig {
            crop: CropMode::Resize { size: 20 },
            ..cfg(2000)
        };
        let s = build(&frame, &object(&mask), &resized).sample().unwrap();
        let c = s.crop;
        assert_eq!((c.height(), c.width()), (40, 40));
        for (&ci, p) in s.choose.iter().zip(&s.cloud_m) {
            let (i, j) = ((ci / 20) as u32, (ci % 20) as u32);
            let (r, col) = (c.rmin + 2 * i + 1, c.cmin + 2 * j + 1);
            assert!((5..35).contains(&r) && (10..40).contains(&col));
            let z = frame.depth_m[(r * W + col) as usize];
            let want = intr().backproject(f64::from(col), f64::from(r), f64::from(z));
            for (a, b) in p.iter().zip(want) {
                assert!((f64::from(*a) - b).abs() < 1e-6);
            }
        }
        // Bilinear colour: output pixel (i, j) at source offset 2j + 0.5 -> R = cmin + 2j + 0.5.
        let j = 7;
        assert!((s.image[j] - normalise(c.cmin as f32 + 2.0 * j as f32 + 0.5, 0)).abs() < 1e-3);
    }

    #[test]
    fn crop_size_override_recentres_and_reindexes() {
        let (frame, mask) = frame_and_mask(20..22, 30..33);
        let obj = object(&mask);
        let own = build(&frame, &obj, &cfg(6)).sample().unwrap();
        let big = build_sample(
            &frame,
            &intr(),
            &obj,
            &cfg(6),
            Some((48, 64)),
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap()
        .sample()
        .unwrap();
        assert_eq!(
            big.crop,
            PixelBox {
                rmin: 0,
                rmax: 48,
                cmin: 0,
                cmax: 64
            }
        );
        assert_eq!(big.cloud_m, own.cloud_m);
        assert_eq!(big.choose[0], 20 * 64 + 30);
        let same = build_sample(
            &frame,
            &intr(),
            &obj,
            &cfg(6),
            Some((40, 40)),
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap()
        .sample()
        .unwrap();
        assert_eq!(same, own);
    }

    #[test]
    fn model_points_and_target_under_the_pose() {
        let (frame, mask) = frame_and_mask(20..22, 30..33);
        let pts: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        let pose = Pose::new(
            cfpose_geom::pose::axis_angle([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2),
            nalgebra::Vector3::new(0.1, 0.2, 0.9),
        );
        let mut obj = object(&mask);
        obj.gt = Some(GtInput {
            pose,
            model_points_m: &pts,
        });
        // M = 4 < 10: ascending subset; target = R m + t: (x, 0, 0) -> (0.1, 0.2 + x, 0.9).
        let s = build(&frame, &obj, &SampleConfig::reference(6, 4))
            .sample()
            .unwrap();
        assert_eq!(s.model_points_m.len(), 4);
        assert!(s.model_points_m.windows(2).all(|w| w[0][0] < w[1][0]));
        for (m, t) in s.model_points_m.iter().zip(&s.target_m) {
            assert!(
                (t[0] - 0.1).abs() < 1e-6
                    && (t[1] - 0.2 - m[0]).abs() < 1e-6
                    && (t[2] - 0.9).abs() < 1e-6
            );
        }
        // M = 12 > 10: wrap.
        let s = build(&frame, &obj, &SampleConfig::reference(6, 12))
            .sample()
            .unwrap();
        assert_eq!(s.model_points_m[10], pts[0]);
        assert_eq!(s.pose, Some(pose));
        let mut t = s.clone();
        t.translate([0.01, 0.0, -0.02]);
        assert!((t.cloud_m[0][0] - s.cloud_m[0][0] - 0.01).abs() < 1e-7);
        assert!((t.target_m[3][2] - s.target_m[3][2] + 0.02).abs() < 1e-7);
    }

    #[test]
    fn inconsistent_inputs_are_errors() {
        let (frame, mask) = frame_and_mask(2..4, 2..4);
        let short = &mask[..10];
        let e = build_sample(
            &frame,
            &intr(),
            &object(short),
            &cfg(5),
            None,
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("mask") && e.contains("64x48"), "{e}");
        let e = build_sample(
            &frame,
            &intr(),
            &object(&mask),
            &cfg(0),
            None,
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("num_points"), "{e}");
        let e = FrameImages::new(RgbImage::new(4, 3), vec![0.0; 11])
            .unwrap_err()
            .to_string();
        assert!(e.contains("11 depth values") && e.contains("4x3"), "{e}");
    }
}
