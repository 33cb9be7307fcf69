//! The segment classifier's side of segmentation ([`crate::model::SegArch::Segments`]): the
//! frame's depth segments ([`DepthSegments`]) cut out as crops, named by the network, and
//! painted back into a label map; and the training crops, each labelled with the GT object
//! that covers most of its segment.
//!
//! A crop is the segment's bounding square with a margin of [`CROP_MARGIN`] of its longer
//! side on every side, sampled (nearest pixel) to `crop_px`×`crop_px`: normalised RGB (the
//! pose network's normalisation; outside the frame 0, the mean colour), a mask channel,
//! 1 on the segment's pixels, and the depth relative to the segment's median depth `m`,
//! `DEPTH_GAIN · (z − m) / m` clamped to ±[`DEPTH_CLAMP`] (0 without depth): the object's
//! shape and, since it is not divided by the crop's size, its size.

use cfpose_data::FrameInfo;
use cfpose_data::depth_seg::{DepthRefineConfig, DepthSegments};
use cfpose_data::masks::{BACKGROUND, LabelMap};
use cfpose_data::sample::augment::JitterParams;
use cfpose_data::sample::{FrameImages, normalise};
use rand::Rng;
use tch::{Kind, Tensor};

use super::data::{CHANNELS, SegAugment, SegItem, gt_label_map};
use super::segmenter::Segmenter;
use crate::model::segclass::SEGMENT_CHANNELS;
use crate::{NetError, Result};

/// Margin around a segment's box, as a share of its longer side, on every side.
pub const CROP_MARGIN: f64 = 0.15;
/// A training segment takes the GT object that covers at least this share of it; a segment
/// that no object covers that much is background.
pub use cfpose_data::depth_seg::MAJORITY_SHARE;
/// Largest random change of a training crop's scale (±) and shift (± of its half side).
pub const CROP_JITTER: f64 = 0.1;
/// Crops per forward pass at inference.
pub const CROP_BATCH: usize = 64;
/// Scale of the relative-depth channel: 10 × (z − m) / m, so 10 cm of depth at 1 m reads 1.
pub const DEPTH_GAIN: f32 = 10.0;
/// The relative-depth channel is clamped to ± this.
pub const DEPTH_CLAMP: f32 = 3.0;

/// Where a crop samples the frame: its centre and half side in pixels, and whether it is
/// mirrored left-right.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropWindow {
    pub cx: f64,
    pub cy: f64,
    pub half: f64,
    pub flip: bool,
}

impl CropWindow {
    /// The window of segment `s`: its bounding square with [`CROP_MARGIN`].
    pub fn of_segment(segs: &DepthSegments, s: usize) -> Self {
        let [x, y, w, h] = segs.bbox(s);
        let side = f64::from(w.max(h));
        Self {
            cx: f64::from(x) + f64::from(w) / 2.0,
            cy: f64::from(y) + f64::from(h) / 2.0,
            half: side * (0.5 + CROP_MARGIN),
            flip: false,
        }
    }

    /// The window with a random scale and shift (±[`CROP_JITTER`]) and, with probability
    /// `flip_probability`, mirrored.
    pub fn jittered(self, rng: &mut impl Rng, flip_probability: f64) -> Self {
        let mut u = || rng.random_range(-CROP_JITTER..=CROP_JITTER);
        let half = self.half * (1.0 + u());
        let (dx, dy) = (u() * half, u() * half);
        Self {
            cx: self.cx + dx,
            cy: self.cy + dy,
            half,
            flip: rng.random_bool(flip_probability.clamp(0.0, 1.0)),
        }
    }
}

/// The median depth of segment `s` (0 for an empty one).
pub fn median_depth(segs: &DepthSegments, s: usize, depth_m: &[f32]) -> f32 {
    let mut z: Vec<f32> = segs.segments[s]
        .iter()
        .map(|&i| depth_m[i as usize])
        .collect();
    if z.is_empty() {
        return 0.0;
    }
    let mid = z.len() / 2;
    *z.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The crops of segment `s` through each of `wins`: `5 × side × side` values each,
/// channel-major (R, G, B normalised, the mask, the relative depth), one after the other.
/// `rgb` holds the frame's interleaved 8-bit values, `depth_m` its depth in metres.
pub fn crops(
    rgb: &[u8],
    depth_m: &[f32],
    segs: &DepthSegments,
    s: usize,
    wins: &[CropWindow],
    side: u32,
) -> Vec<f32> {
    let src = CropSource {
        width: segs.width,
        height: segs.height,
        depth_m,
        median_m: median_depth(segs, s, depth_m),
    };
    wins.iter()
        .flat_map(|&win| {
            src.crop(
                &|p, c| f32::from(rgb[p * CHANNELS + c]),
                &|p| segs.segment_of[p] as usize == s,
                win,
                side,
                None,
            )
        })
        .collect()
}

/// What a crop is cut from: the frame's size and depth and the segment's median depth.
struct CropSource<'a> {
    width: u32,
    height: u32,
    depth_m: &'a [f32],
    median_m: f32,
}

impl CropSource<'_> {
    /// The crop through `win` (see [`crop`]); `rgb(p, c)` is channel `c` of pixel `p` on
    /// the 0-255 scale, `member(p)` whether `p` is on the segment, and `jitter` is applied
    /// to the crop's colours before they are normalised.
    fn crop(
        &self,
        rgb: &dyn Fn(usize, usize) -> f32,
        member: &dyn Fn(usize) -> bool,
        win: CropWindow,
        side: u32,
        jitter: Option<&JitterParams>,
    ) -> Vec<f32> {
        let (w, h) = (i64::from(self.width), i64::from(self.height));
        let n = side as usize;
        let plane = n * n;
        let m = self.median_m;
        let mut out = vec![0.0f32; SEGMENT_CHANNELS as usize * plane];
        // Interleaved 0-255 colours of the crop (the mean grey outside the frame until they
        // are normalised), jittered as a whole.
        let mut colours = vec![f32::NAN; plane * CHANNELS];
        let step = 2.0 * win.half / f64::from(side);
        for j in 0..n {
            let y = (win.cy - win.half + (j as f64 + 0.5) * step).floor() as i64;
            for i in 0..n {
                let ii = if win.flip { n - 1 - i } else { i };
                let x = (win.cx - win.half + (ii as f64 + 0.5) * step).floor() as i64;
                if !(0..w).contains(&x) || !(0..h).contains(&y) {
                    continue;
                }
                let src = (y * w + x) as usize;
                let dst = j * n + i;
                for c in 0..CHANNELS {
                    colours[dst * CHANNELS + c] = rgb(src, c);
                }
                if member(src) {
                    out[CHANNELS * plane + dst] = 1.0;
                }
                let z = self.depth_m[src];
                if z.is_finite() && z > 0.0 && m > 0.0 {
                    out[(CHANNELS + 1) * plane + dst] =
                        (DEPTH_GAIN * (z - m) / m).clamp(-DEPTH_CLAMP, DEPTH_CLAMP);
                }
            }
        }
        if let Some(j) = jitter {
            // Outside the frame stays at the normalised 0; jitter the rest.
            let inside: Vec<usize> = (0..plane)
                .filter(|&p| !colours[p * CHANNELS].is_nan())
                .collect();
            let mut px: Vec<f32> = inside
                .iter()
                .flat_map(|&p| colours[p * CHANNELS..(p + 1) * CHANNELS].to_vec())
                .collect();
            j.apply(&mut px);
            for (k, &p) in inside.iter().enumerate() {
                colours[p * CHANNELS..(p + 1) * CHANNELS]
                    .copy_from_slice(&px[k * CHANNELS..(k + 1) * CHANNELS]);
            }
        }
        for p in 0..plane {
            for c in 0..CHANNELS {
                let v = colours[p * CHANNELS + c];
                if !v.is_nan() {
                    out[c * plane + p] = normalise(v, c);
                }
            }
        }
        out
    }
}

/// A training frame prepared once for its crops: colours, depth, which large segment each
/// pixel is on, and each segment's window, median depth and class (the frame's images are
/// read and segmented only the first time; [`SegmentCache`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentFrame {
    pub width: u32,
    pub height: u32,
    rgb: Vec<u8>,
    depth_m: Vec<f32>,
    /// Index into `segments` per pixel, `u16::MAX` for none.
    member: Vec<u16>,
    /// (window, median depth, class index) per kept segment.
    segments: Vec<(CropWindow, f32, i64)>,
}

impl SegmentFrame {
    /// Reads and segments a training frame: each large enough depth segment with the class
    /// of the GT object covering at least [`MAJORITY_SHARE`] of it (background when none
    /// does; segments of objects the network has no class for are left out).
    pub fn load(frame: &FrameInfo, obj_ids: &[u32], cfg: &DepthRefineConfig) -> Result<Self> {
        let images = FrameImages::load(frame)?;
        let gt = gt_label_map(frame)?;
        let (segs, large) = segments_of(&images, cfg)?;
        let mut member = vec![u16::MAX; segs.segment_of.len()];
        let mut segments = Vec::new();
        for s in large {
            let id = segs.majority_class(s, &gt.labels, MAJORITY_SHARE);
            let Some(class) = obj_ids.iter().position(|&o| o == id) else {
                continue; // an object the network has no class for
            };
            let Ok(k) = u16::try_from(segments.len()) else {
                break; // more than 65,535 segments: the rest are not trained on
            };
            for &i in &segs.segments[s] {
                member[i as usize] = k;
            }
            segments.push((
                CropWindow::of_segment(&segs, s),
                median_depth(&segs, s, &images.depth_m),
                class as i64,
            ));
        }
        Ok(Self {
            width: images.width(),
            height: images.height(),
            rgb: images.rgb.into_raw(),
            depth_m: images.depth_m,
            member,
            segments,
        })
    }

    /// Bytes it holds (for the cache's limit).
    pub fn bytes(&self) -> usize {
        self.rgb.len() + 4 * self.depth_m.len() + 2 * self.member.len() + 48 * self.segments.len()
    }

    /// Its crops as a training item: with `augment`, colour jitter (one draw for the frame)
    /// and a jittered, maybe mirrored window per crop. The item's `width` = `height` =
    /// `side`, `image` holds `N × 5 × side × side` values, `target` N classes.
    pub fn item(&self, augment: Option<&SegAugment>, rng: &mut impl Rng, side: u32) -> SegItem {
        let jitter = augment.and_then(|a| a.jitter.as_ref()).map(|j| j.draw(rng));
        let (mut image, mut target) = (Vec::new(), Vec::new());
        for (k, &(win, median_m, class)) in self.segments.iter().enumerate() {
            let win = match augment {
                Some(a) => win.jittered(rng, a.flip_probability),
                None => win,
            };
            let src = CropSource {
                width: self.width,
                height: self.height,
                depth_m: &self.depth_m,
                median_m,
            };
            image.extend(src.crop(
                &|p, c| f32::from(self.rgb[p * CHANNELS + c]),
                &|p| self.member[p] as usize == k,
                win,
                side,
                jitter.as_ref(),
            ));
            target.push(class);
        }
        SegItem {
            width: side,
            height: side,
            image,
            target,
        }
    }
}

/// The training frames of a segment-classifier run, each prepared on first use and kept
/// while the cache holds less than its byte limit (later frames are prepared every time).
#[derive(Debug)]
pub struct SegmentCache {
    frames: Vec<std::sync::OnceLock<Option<std::sync::Arc<SegmentFrame>>>>,
    bytes: std::sync::atomic::AtomicUsize,
    limit: usize,
}

/// Bytes of prepared frames a [`SegmentCache`] keeps at least (about 1,500 frames of
/// 320×240, 380 of 640×480); [`segment_cache_limit`] allows more where memory is free.
pub const SEGMENT_CACHE_BYTES: usize = 1 << 30;

/// The byte limit of a training run's [`SegmentCache`] on this machine: a third of the
/// memory available now (`MemAvailable` in `/proc/meminfo`), at least
/// [`SEGMENT_CACHE_BYTES`]; that floor where the system does not say. A frame that does not
/// fit is read and segmented again every epoch, which at 640×480 costs more than the
/// network's step (the YCB-Video recipe's 4,000 frames need about 11 GB).
pub fn segment_cache_limit() -> usize {
    cache_limit_for(std::fs::read_to_string("/proc/meminfo").ok().as_deref())
}

/// [`segment_cache_limit`] for a `/proc/meminfo` text (`None`: none to read).
fn cache_limit_for(meminfo: Option<&str>) -> usize {
    meminfo
        .and_then(mem_available_bytes)
        .map_or(SEGMENT_CACHE_BYTES, |b| (b / 3).max(SEGMENT_CACHE_BYTES))
}

/// `MemAvailable` of a `/proc/meminfo` text, in bytes.
fn mem_available_bytes(meminfo: &str) -> Option<usize> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut parts = line["MemAvailable:".len()..].split_whitespace();
    let value: usize = parts.next()?.parse().ok()?;
    match parts.next() {
        Some("kB") => value.checked_mul(1024),
        _ => None,
    }
}

impl SegmentCache {
    pub fn new(frames: usize, limit: usize) -> Self {
        Self {
            frames: (0..frames).map(|_| std::sync::OnceLock::new()).collect(),
            bytes: std::sync::atomic::AtomicUsize::new(0),
            limit,
        }
    }

    /// Frame `i` of `ds` prepared ([`SegmentFrame::load`]), from the cache when it is there.
    pub fn get(
        &self,
        ds: &cfpose_data::Dataset,
        i: usize,
        obj_ids: &[u32],
        cfg: &DepthRefineConfig,
    ) -> Result<std::sync::Arc<SegmentFrame>> {
        use std::sync::atomic::Ordering;
        let (slot, frame) = match (self.frames.get(i), ds.frames.get(i)) {
            (Some(slot), Some(frame)) => (slot, frame),
            _ => {
                return Err(NetError::Input {
                    what: "frames".into(),
                    reason: format!("index {i} of a split with {} frames", ds.frames.len()),
                });
            }
        };
        let tried = slot.get();
        if let Some(Some(f)) = tried {
            return Ok(f.clone());
        }
        let f = std::sync::Arc::new(SegmentFrame::load(frame, obj_ids, cfg)?);
        if tried.is_none() {
            // First time: keep it if it fits (a frame that did not is not tried again).
            let n = f.bytes();
            let fits = self
                .bytes
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |b| {
                    (b + n <= self.limit).then_some(b + n)
                })
                .is_ok();
            let _ = slot.set(fits.then(|| f.clone()));
        }
        Ok(f)
    }
}

/// The segments of `frame` large enough to name, and their depth segmentation.
pub fn segments_of(
    frame: &FrameImages,
    cfg: &DepthRefineConfig,
) -> Result<(DepthSegments, Vec<usize>)> {
    let segs = DepthSegments::new(frame.width(), frame.height(), &frame.depth_m, cfg)?;
    let large = segs.large(cfg.min_segment_px);
    Ok((segs, large))
}

/// The label map of `frame` from the segment classifier `seg`: each large enough depth
/// segment named by the network (the mean of its softmax over the crop and its mirror
/// image), a segment whose class has a probability under `cfg.min_class_prob` left as
/// background and, with `cfg.one_segment_per_class`, only the most probable segment of each
/// class kept (one object per class and frame, the YCB-Video convention); then pixels
/// without depth filled from their neighbours and the objects grown into their feet by
/// colour ([`DepthSegments::grow_feet`]).
pub fn segment_frame(
    seg: &Segmenter,
    frame: &FrameImages,
    cfg: &DepthRefineConfig,
) -> Result<LabelMap> {
    Ok(segment_frame_ranked(seg, frame, cfg)?.0)
}

/// [`segment_frame`] and the runner-up map: on the pixels of each depth segment that the
/// label map names, the object the classifier ranks second for that segment
/// ([`BACKGROUND`] where background is second, and everywhere else). It is what
/// [`crate::Estimator::keep_best_fitting`] tries on a segment whose object another segment
/// fits better.
pub fn segment_frame_ranked(
    seg: &Segmenter,
    frame: &FrameImages,
    cfg: &DepthRefineConfig,
) -> Result<(LabelMap, LabelMap)> {
    let (segs, large) = segments_of(frame, cfg)?;
    let ids = seg.card.obj_ids();
    let probs = segment_probs(seg, frame, &segs, &large)?;
    let mut classes = vec![BACKGROUND; segs.segments.len()];
    let mut runner_up = vec![BACKGROUND; segs.width as usize * segs.height as usize];
    for (s, c) in name_segments(&probs, cfg) {
        classes[s] = ids[c];
        let Some((_, row)) = probs.iter().find(|(t, _)| *t == s) else {
            continue;
        };
        let second = (0..row.len())
            .filter(|&d| d != c)
            .max_by(|&a, &b| row[a].total_cmp(&row[b]).then(b.cmp(&a)));
        if let Some(d) = second.filter(|&d| d != 0) {
            for &i in &segs.segments[s] {
                runner_up[i as usize] = ids[d];
            }
        }
    }
    let labels = segs.paint_with_feet(&classes, frame.rgb.as_raw(), &frame.depth_m, cfg)?;
    let runner_up = LabelMap::new(segs.width, segs.height, runner_up)?;
    Ok((labels, runner_up))
}

/// The class probabilities of the segments `which` of `segs` (a depth segmentation of
/// `frame`): per segment the mean of the network's softmax over its crop and its mirror
/// image, one probability per class of `seg`'s table.
pub fn segment_probs(
    seg: &Segmenter,
    frame: &FrameImages,
    segs: &DepthSegments,
    which: &[usize],
) -> Result<Vec<(usize, Vec<f32>)>> {
    let side = seg.card.config.crop_px;
    let ids = seg.card.obj_ids();
    let mut probs: Vec<(usize, Vec<f32>)> = Vec::with_capacity(which.len());
    for chunk in which.chunks(CROP_BATCH) {
        // Per segment its crop and its mirror image: [n, 2, 5, S, S].
        let data: Vec<f32> = chunk
            .iter()
            .flat_map(|&s| {
                let win = CropWindow::of_segment(segs, s);
                let mirrored = CropWindow { flip: true, ..win };
                crops(
                    frame.rgb.as_raw(),
                    &frame.depth_m,
                    segs,
                    s,
                    &[win, mirrored],
                    side,
                )
            })
            .collect();
        let n = chunk.len() as i64;
        let x = Tensor::from_slice(&data).view([
            2 * n,
            SEGMENT_CHANNELS,
            i64::from(side),
            i64::from(side),
        ]);
        let p = seg
            .logits(&x)?
            .softmax(-1, Kind::Float)
            .view([n, 2, -1])
            .mean_dim(1, false, Kind::Float) // [n, C]
            .to_device(tch::Device::Cpu);
        let classes = p.size()[1];
        if classes != ids.len() as i64 {
            return Err(NetError::Input {
                what: "segmentation".into(),
                reason: format!(
                    "the network gave {classes} classes, its table has {}",
                    ids.len()
                ),
            });
        }
        let p: Vec<f32> = Vec::try_from(p.reshape([-1]))?;
        probs.extend(
            chunk
                .iter()
                .zip(p.chunks(ids.len()))
                .map(|(&s, row)| (s, row.to_vec())),
        );
    }
    Ok(probs)
}

/// The class (an index into the classifier's table, 0 = background) that each segment gets
/// from its class probabilities `probs` (segment, one probability per class): its most
/// probable class, unless that is background, under `cfg.min_class_prob` or, with
/// `cfg.one_segment_per_class`, taken by a more probable segment. Segments left as
/// background are not returned; the others come most probable first.
pub fn name_segments(probs: &[(usize, Vec<f32>)], cfg: &DepthRefineConfig) -> Vec<(usize, usize)> {
    let classes = probs.iter().map(|(_, row)| row.len()).max().unwrap_or(0);
    // (segment, class, probability), most probable first, so that one segment per class
    // keeps the best one.
    let mut named: Vec<(usize, usize, f64)> = probs
        .iter()
        .filter_map(|(s, row)| {
            (0..row.len())
                .max_by(|&a, &b| row[a].total_cmp(&row[b]).then(b.cmp(&a)))
                .map(|c| (*s, c, f64::from(row[c])))
        })
        .collect();
    named.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(&b.0)));
    let mut taken = vec![false; classes];
    let mut out = Vec::new();
    for (s, c, p) in named {
        if c == 0 || p < cfg.min_class_prob || (cfg.one_segment_per_class && taken[c]) {
            continue;
        }
        taken[c] = true;
        out.push((s, c));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A 20×10 frame: a flat background at 1 m with a 4×2 segment at 0.795-0.8 m in columns
    /// 2-5, rows 4-5, whose left half is red.
    fn frame() -> (Vec<u8>, Vec<f32>, DepthSegments) {
        let (w, h) = (20usize, 10usize);
        let mut depth = vec![1.0f32; w * h];
        let mut rgb = vec![0u8; w * h * 3];
        for y in 4..6 {
            for x in 2..6 {
                depth[y * w + x] = if x < 4 { 0.795 } else { 0.8 };
                if x < 4 {
                    rgb[(y * w + x) * 3] = 255;
                }
            }
        }
        let cfg = DepthRefineConfig {
            min_segment_px: 1,
            ..Default::default()
        };
        let segs = DepthSegments::new(w as u32, h as u32, &depth, &cfg).unwrap();
        (rgb, depth, segs)
    }

    #[test]
    fn windows_frame_the_segment_with_the_margin() {
        let (_, _, segs) = frame();
        assert_eq!(segs.large(1).len(), 1);
        let s = segs.large(1)[0];
        assert_eq!(segs.bbox(s), [2, 4, 4, 2]);
        let win = CropWindow::of_segment(&segs, s);
        assert_eq!((win.cx, win.cy), (4.0, 5.0));
        assert!((win.half - 4.0 * (0.5 + CROP_MARGIN)).abs() < 1e-12);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let j = win.jittered(&mut rng, 0.5);
            assert!((j.half / win.half - 1.0).abs() <= CROP_JITTER + 1e-12);
            assert!((j.cx - win.cx).abs() <= CROP_JITTER * j.half + 1e-12);
        }
    }

    #[test]
    fn crops_carry_colour_mask_and_relative_depth_and_flip() {
        let (rgb, depth, segs) = frame();
        let s = segs.large(1)[0];
        // A window exactly over the segment's 4×4 square (rows 3-6), one crop pixel per frame
        // pixel.
        let win = CropWindow {
            cx: 4.0,
            cy: 5.0,
            half: 2.0,
            flip: false,
        };
        let mirrored = CropWindow { flip: true, ..win };
        let both = crops(&rgb, &depth, &segs, s, &[win, mirrored], 4);
        let plane = 16;
        assert_eq!(both.len(), 2 * 5 * plane);
        let (c, f) = both.split_at(5 * plane);
        let at = |ch: usize, x: usize, y: usize| c[ch * plane + y * 4 + x];
        // Rows 1-2 of the crop are frame rows 4-5: the segment.
        for x in 0..4 {
            assert_eq!(at(3, x, 0), 0.0);
            assert_eq!(at(3, x, 1), 1.0);
            assert_eq!(at(3, x, 2), 1.0);
            assert_eq!(at(3, x, 3), 0.0);
        }
        assert!(
            (at(0, 0, 1) - normalise(255.0, 0)).abs() < 1e-6,
            "red on the left"
        );
        assert!((at(0, 3, 1) - normalise(0.0, 0)).abs() < 1e-6);
        // The median of 0.795 ×4 and 0.8 ×4 is one of them (5 mm apart, under the 9 mm step
        // at 0.8 m: one surface).
        let m = median_depth(&segs, s, &depth);
        assert!(m == 0.795 || m == 0.8);
        assert!((at(4, 0, 1) - DEPTH_GAIN * (0.795 - m) / m).abs() < 1e-5);
        assert!((at(4, 3, 1) - DEPTH_GAIN * (0.8 - m) / m).abs() < 1e-5);
        // The background at 1 m is clamped.
        assert_eq!(at(4, 0, 0), DEPTH_CLAMP.min(DEPTH_GAIN * (1.0 - m) / m));
        // Mirrored: red on the right.
        assert!(
            (f[4 + 3] - normalise(255.0, 0)).abs() < 1e-6,
            "row 1, column 3"
        );
        assert!((f[4] - normalise(0.0, 0)).abs() < 1e-6);
        // A window partly outside the frame reads 0 there.
        let corner = CropWindow {
            cx: 0.0,
            cy: 0.0,
            half: 2.0,
            flip: false,
        };
        let out = crops(&rgb, &depth, &segs, s, &[corner], 4);
        assert!((0..5).all(|ch| out[ch * plane] == 0.0));
    }

    #[test]
    fn the_cache_takes_a_third_of_the_available_memory_and_never_less_than_the_floor() {
        let text = "MemTotal:       24681216 kB\nMemFree:        19000000 kB\nMemAvailable:   21963264 kB\n";
        assert_eq!(mem_available_bytes(text), Some(21_963_264 * 1024));
        for bad in [
            "MemTotal:       24681216 kB\n",
            "MemAvailable:   lots kB\n",
            "MemAvailable:   100 MB\n",
        ] {
            assert_eq!(mem_available_bytes(bad), None, "{bad}");
        }
        assert_eq!(cache_limit_for(Some(text)), 21_963_264 * 1024 / 3);
        // Little free, or nothing said: the floor.
        assert_eq!(
            cache_limit_for(Some("MemAvailable:   1000 kB\n")),
            SEGMENT_CACHE_BYTES
        );
        assert_eq!(cache_limit_for(None), SEGMENT_CACHE_BYTES);
        assert!(segment_cache_limit() >= SEGMENT_CACHE_BYTES);
    }

    #[test]
    fn one_segment_per_class_keeps_the_most_probable_and_the_threshold_leaves_background() {
        let probs = vec![
            (0, vec![0.3, 0.7]),
            (1, vec![0.1, 0.9]),
            (2, vec![0.45, 0.55]),
            (3, vec![0.6, 0.4]),
        ];
        let all = DepthRefineConfig::default();
        assert_eq!(name_segments(&probs, &all), vec![(1, 1), (0, 1), (2, 1)]);
        let one = DepthRefineConfig {
            one_segment_per_class: true,
            ..Default::default()
        };
        assert_eq!(name_segments(&probs, &one), vec![(1, 1)]);
        let sure = DepthRefineConfig {
            min_class_prob: 0.6,
            ..Default::default()
        };
        assert_eq!(name_segments(&probs, &sure), vec![(1, 1), (0, 1)]);
    }
}
