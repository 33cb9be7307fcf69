//! Depth-guided clean-up of a segmentation: the network says *what* is where, the depth image
//! says *where the objects end*.
//!
//! A per-pixel segmenter trained for minutes on a CPU gets the object classes roughly right
//! but blurs the boundaries (it runs at a fraction of the frame's resolution) and scatters
//! wrong labels inside objects. The depth camera sees the boundaries sharply: objects stand
//! on a support surface and are separated from each other by depth jumps. So:
//!
//! 1. **Support plane.** RANSAC over the valid depth pixels for the plane that explains most
//!    of them, fitted in inverse depth (`1/z = a u + b v + c` is exact for a plane seen by a
//!    pinhole camera, so no intrinsics are needed), within a tolerance of the sensor's noise
//!    `sigma(z) = a + b z^2`. Pixels on it, or behind it, are background.
//! 2. **Depth segments.** The other valid pixels are split into 4-connected segments wherever
//!    neighbouring depths jump by more than `max(jump_m, jump_sigmas · sigma(z))`, or the
//!    medians of their 3×3 neighbourhoods step by more than `max(step_m, step_sigmas ·
//!    sigma(z))` (where two objects touch: on real frames their surfaces meet a few
//!    millimetres apart, under the jump, and the median keeps the pixel noise from
//!    splitting one surface).
//! 3. **Votes.** Each segment takes its class from the network's labels inside it: a segment
//!    whose pixels the network mostly calls background (a distractor, clutter) stays
//!    background; otherwise every class with at least `min_class_share` of the segment's
//!    object votes keeps its pixels and the segment's other pixels go to its leading class.
//! 4. **Feet.** The strip where an object meets the plane is within the plane's tolerance;
//!    those pixels join the object next to them where the network agrees
//!    (`grow_px` steps).
//! 5. Pixels without depth keep the network's label when that class survived elsewhere in
//!    the frame, else they become background (the pose network never uses them, but mIoU
//!    counts them).
//!
//! With no plane that explains `min_plane_share` of the valid pixels (a close-up, a wall),
//! steps 2-5 run on every valid pixel. Nothing here depends on libtorch.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::masks::{BACKGROUND, LabelMap};
use crate::seed::splitmix64;
use crate::{DataError, Result};

/// Knobs of [`refine_labels`]; the defaults suit a Kinect-class sensor at 0.3-1.5 m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthRefineConfig {
    /// Depth noise `sigma = noise_a_m + noise_b_per_m · z^2`, metres.
    pub noise_a_m: f64,
    pub noise_b_per_m: f64,
    /// A pixel is on the plane within `max(plane_min_m, plane_sigmas · sigma(z))` of it,
    /// along its ray.
    pub plane_sigmas: f64,
    pub plane_min_m: f64,
    /// The plane is the support only if it explains at least this share of the valid pixels.
    pub min_plane_share: f64,
    /// RANSAC hypotheses.
    pub ransac_iters: usize,
    /// Neighbours are one surface while their depths differ by less than
    /// `max(jump_m, jump_sigmas · sigma(z))`.
    pub jump_m: f64,
    pub jump_sigmas: f64,
    /// And the medians of their 3×3 neighbourhoods differ by less than
    /// `max(step_m, step_sigmas · sigma(z))`: the median removes the pixel noise, so this
    /// splits objects that touch, whose surfaces meet with a step of a few millimetres.
    /// `step_m >= jump_m` and `step_sigmas >= jump_sigmas` turn this test off (the segments
    /// before it).
    pub step_m: f64,
    pub step_sigmas: f64,
    /// A segment becomes an object when at least this share of its pixels carry an object
    /// label.
    pub min_object_share: f64,
    /// Classes with at least this share of a segment's object votes keep their own pixels.
    pub min_class_share: f64,
    /// Segments smaller than this many pixels stay background.
    pub min_segment_px: usize,
    /// Steps the objects grow into on-plane pixels the network labels as theirs.
    pub grow_px: usize,
    /// The segment classifier's growth into the feet: a pixel joins its neighbour's object
    /// when their colours differ by less than this (sum over R, G, B of 0-255 levels).
    pub feet_color_tol: f64,
    /// The segment classifier leaves a segment as background when its class's probability
    /// is under this (0: always its most probable class; on the demo's data every threshold
    /// from 0.5 up cost poses, BENCHMARKS.md).
    pub min_class_prob: f64,
    /// The segment classifier keeps only the most probable segment of each class (one
    /// object per class and frame, the YCB-Video and DenseFusion convention). Off by
    /// default: it also drops the second piece of an object cut in two by an occluder, and
    /// on the demo's data it was level with keeping every segment (BENCHMARKS.md).
    pub one_segment_per_class: bool,
    /// RANSAC's seed (the result is deterministic for a seed).
    pub seed: u64,
}

impl Default for DepthRefineConfig {
    fn default() -> Self {
        Self {
            noise_a_m: 0.0015,
            noise_b_per_m: 0.0025,
            plane_sigmas: 3.0,
            plane_min_m: 0.005,
            min_plane_share: 0.2,
            ransac_iters: 300,
            jump_m: 0.015,
            jump_sigmas: 5.0,
            step_m: 0.007,
            step_sigmas: 3.0,
            min_object_share: 0.3,
            min_class_share: 0.2,
            min_segment_px: 20,
            grow_px: 4,
            feet_color_tol: 20.0,
            min_class_prob: 0.0,
            one_segment_per_class: false,
            seed: 0,
        }
    }
}

impl DepthRefineConfig {
    fn sigma(&self, z: f64) -> f64 {
        self.noise_a_m + self.noise_b_per_m * z * z
    }

    fn plane_tol(&self, z: f64) -> f64 {
        self.plane_min_m.max(self.plane_sigmas * self.sigma(z))
    }

    fn jump(&self, z: f64) -> f64 {
        self.jump_m.max(self.jump_sigmas * self.sigma(z))
    }

    fn step(&self, z: f64) -> f64 {
        self.step_m.max(self.step_sigmas * self.sigma(z))
    }

    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(DataError::Config {
                field: format!("depth_refine.{field}"),
                reason: reason.into(),
            })
        };
        let non_neg = [
            ("noise_a_m", self.noise_a_m),
            ("noise_b_per_m", self.noise_b_per_m),
            ("plane_sigmas", self.plane_sigmas),
            ("plane_min_m", self.plane_min_m),
            ("jump_m", self.jump_m),
            ("jump_sigmas", self.jump_sigmas),
            ("step_m", self.step_m),
            ("step_sigmas", self.step_sigmas),
            ("feet_color_tol", self.feet_color_tol),
        ];
        for (f, v) in non_neg {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, "must be a finite number >= 0");
            }
        }
        for (f, v) in [
            ("min_plane_share", self.min_plane_share),
            ("min_object_share", self.min_object_share),
            ("min_class_share", self.min_class_share),
            ("min_class_prob", self.min_class_prob),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(f, "must be a share in [0, 1]");
            }
        }
        if self.plane_min_m + self.plane_sigmas == 0.0 {
            return bad(
                "plane_min_m",
                "the plane tolerance is 0 (and plane_sigmas is 0)",
            );
        }
        if self.jump_m + self.jump_sigmas == 0.0 {
            return bad(
                "jump_m",
                "the depth-jump tolerance is 0 (and jump_sigmas is 0)",
            );
        }
        if self.step_m + self.step_sigmas == 0.0 {
            return bad(
                "step_m",
                "the depth-step tolerance is 0 (and step_sigmas is 0)",
            );
        }
        Ok(())
    }
}

/// What [`refine_labels`] found, for logs and reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DepthRefineReport {
    /// The support plane in inverse depth, `1/z = a u' + b v' + c` with `u' = u / width`,
    /// `v' = v / height` (pixels); `None` when no plane explained enough pixels.
    pub plane: Option<[f64; 3]>,
    /// Share of the valid pixels on the plane (0 without one).
    pub plane_share: f64,
    /// Depth segments, and how many of them became objects.
    pub segments: usize,
    pub object_segments: usize,
    /// Pixels whose label the clean-up changed.
    pub changed_px: usize,
}

/// The support plane of `depth_m`: `(a, b, c)` of `1/z = a u' + b v' + c` and its inlier
/// share of the valid pixels, or `None` when the best plane explains less than
/// `cfg.min_plane_share`.
pub fn support_plane(
    width: u32,
    height: u32,
    depth_m: &[f32],
    cfg: &DepthRefineConfig,
) -> Option<([f64; 3], f64)> {
    let (w, h) = (width as usize, height as usize);
    let valid: Vec<usize> = (0..w * h).filter(|&i| is_valid(depth_m[i])).collect();
    if valid.len() < 3 {
        return None;
    }
    // A subsample keeps RANSAC cheap (about 4,000 candidates per hypothesis).
    let stride = (valid.len() / 4000).max(1);
    let pts: Vec<[f64; 3]> = valid
        .iter()
        .step_by(stride)
        .map(|&i| {
            let (u, v) = ((i % w) as f64 / w as f64, (i / w) as f64 / h as f64);
            [u, v, f64::from(depth_m[i])]
        })
        .collect();
    let inliers = |p: &[f64; 3]| -> Vec<bool> {
        pts.iter()
            .map(|q| on_plane(p, q[0], q[1], q[2], cfg))
            .collect()
    };
    let mut state = cfg.seed;
    let mut next = |n: usize| {
        state = splitmix64(state);
        (state % n as u64) as usize
    };
    let mut best: Option<([f64; 3], usize)> = None;
    for _ in 0..cfg.ransac_iters {
        let (i, j, k) = (next(pts.len()), next(pts.len()), next(pts.len()));
        let rows = [pts[i], pts[j], pts[k]];
        let Some(p) = solve3(rows.map(|q| [q[0], q[1], 1.0]), rows.map(|q| 1.0 / q[2])) else {
            continue;
        };
        let n = inliers(&p).iter().filter(|&&b| b).count();
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((p, n));
        }
    }
    let (mut p, _) = best?;
    // Two least-squares refits on the inliers, residuals weighted to depth units
    // (d(1/z) = -dz / z^2).
    for _ in 0..2 {
        let mask = inliers(&p);
        let mut ata = [[0.0f64; 3]; 3];
        let mut atb = [0.0f64; 3];
        for (q, _) in pts.iter().zip(&mask).filter(|(_, m)| **m) {
            let wgt = q[2].powi(4);
            let row = [q[0], q[1], 1.0];
            for r in 0..3 {
                for c in 0..3 {
                    ata[r][c] += wgt * row[r] * row[c];
                }
                atb[r] += wgt * row[r] / q[2];
            }
        }
        if let Some(refit) = solve3(ata, atb) {
            p = refit;
        }
    }
    let share = inliers(&p).iter().filter(|&&b| b).count() as f64 / pts.len() as f64;
    (share >= cfg.min_plane_share).then_some((p, share))
}

/// The depth segments of a frame (steps 1-2 of the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthSegments {
    pub width: u32,
    pub height: u32,
    /// The support plane (`1/z = a u' + b v' + c`) and its share of the valid pixels.
    pub plane: Option<([f64; 3], f64)>,
    /// Per pixel: its segment's index, or [`NO_SEGMENT`] (plane, behind it, no depth).
    pub segment_of: Vec<u32>,
    /// Per segment: its pixels (row-major indices), in discovery order.
    pub segments: Vec<Vec<u32>>,
    /// Per pixel: valid depth within the plane's tolerance.
    pub near_plane: Vec<bool>,
}

/// [`DepthSegments::segment_of`] of a pixel in no segment.
pub const NO_SEGMENT: u32 = u32::MAX;

impl DepthSegments {
    /// Segments `depth_m` (one value per pixel of a `width`×`height` frame, metres; 0,
    /// negative or non-finite = none).
    pub fn new(width: u32, height: u32, depth_m: &[f32], cfg: &DepthRefineConfig) -> Result<Self> {
        cfg.validate()?;
        let (w, h) = (width as usize, height as usize);
        if depth_m.len() != w * h {
            return Err(DataError::Config {
                field: "depth".into(),
                reason: format!(
                    "{} depth values for a {width}x{height} frame",
                    depth_m.len()
                ),
            });
        }
        let n = w * h;
        let plane = support_plane(width, height, depth_m, cfg);
        let z = |i: usize| f64::from(depth_m[i]);
        let uv = |i: usize| ((i % w) as f64 / w as f64, (i / w) as f64 / h as f64);
        // Which pixels may be objects: valid, in front of the plane (beyond its tolerance).
        let mut near_plane = vec![false; n];
        let front: Vec<bool> = (0..n)
            .map(|i| {
                if !is_valid(depth_m[i]) {
                    return false;
                }
                let Some((p, _)) = &plane else { return true };
                let (u, v) = uv(i);
                let wp = p[0] * u + p[1] * v + p[2];
                if wp <= 0.0 {
                    return true; // the ray never meets the plane (above its horizon)
                }
                let dz = 1.0 / wp - z(i); // > 0: in front of the plane
                let tol = cfg.plane_tol(z(i));
                near_plane[i] = dz.abs() < tol;
                dz >= tol
            })
            .collect();
        // The sensor's pixel noise is as large as the step between two objects that touch:
        // the step test compares 3×3 medians (none where the step is never under the jump).
        let link = (cfg.step_m < cfg.jump_m || cfg.step_sigmas < cfg.jump_sigmas)
            .then(|| median3(w, h, depth_m, &front, cfg));
        let mut segment_of = vec![NO_SEGMENT; n];
        let mut segments: Vec<Vec<u32>> = Vec::new();
        let mut stack = Vec::new();
        for start in 0..n {
            if !front[start] || segment_of[start] != NO_SEGMENT {
                continue;
            }
            let id = segments.len() as u32;
            let mut members = Vec::new();
            segment_of[start] = id;
            stack.push(start);
            while let Some(i) = stack.pop() {
                members.push(i as u32);
                let zi = z(i);
                let (jump, step) = (cfg.jump(zi), cfg.step(zi));
                for j in neighbours4(i, w, h) {
                    if !front[j] || segment_of[j] != NO_SEGMENT {
                        continue;
                    }
                    let steps = |l: &Vec<f32>| (f64::from(l[j]) - f64::from(l[i])).abs() < step;
                    if (z(j) - zi).abs() < jump && link.as_ref().is_none_or(steps) {
                        segment_of[j] = id;
                        stack.push(j);
                    }
                }
            }
            segments.push(members);
        }
        Ok(Self {
            width,
            height,
            plane,
            segment_of,
            segments,
            near_plane,
        })
    }

    /// Grows the objects of `out` into near-plane pixels (their feet, within the plane's
    /// tolerance) for up to `cfg.grow_px` steps: pixel `j` next to object pixel `i` of class
    /// `l` joins it when its depth is continuous with `i`'s and `accept(i, j, l)`.
    pub fn grow_feet(
        &self,
        out: &mut [u32],
        depth_m: &[f32],
        cfg: &DepthRefineConfig,
        accept: &dyn Fn(usize, usize, u32) -> bool,
    ) {
        let (w, h) = (self.width as usize, self.height as usize);
        let z = |i: usize| f64::from(depth_m[i]);
        let mut frontier: Vec<usize> = (0..w * h).filter(|&i| out[i] != BACKGROUND).collect();
        for _ in 0..cfg.grow_px {
            let mut next = Vec::new();
            for &i in &frontier {
                let l = out[i];
                let zi = z(i);
                for j in neighbours4(i, w, h) {
                    if self.near_plane[j]
                        && out[j] == BACKGROUND
                        && (z(j) - zi).abs() < cfg.jump(zi)
                        && accept(i, j, l)
                    {
                        out[j] = l;
                        next.push(j);
                    }
                }
            }
            if next.is_empty() {
                break;
            }
            frontier = next;
        }
    }

    /// How many of segment `s`'s pixels carry each label of `labels` (one per pixel).
    pub fn votes(&self, s: usize, labels: &[u32]) -> BTreeMap<u32, usize> {
        let mut votes = BTreeMap::new();
        for &i in &self.segments[s] {
            *votes.entry(labels[i as usize]).or_default() += 1;
        }
        votes
    }

    /// The label of `labels` on most of segment `s`'s pixels (the smaller id on a tie) when it
    /// covers at least `share` of them, else [`BACKGROUND`].
    pub fn majority_class(&self, s: usize, labels: &[u32], share: f64) -> u32 {
        let (id, n) = leading(&self.votes(s, labels)).unwrap_or((BACKGROUND, 0));
        if n as f64 >= share * self.segments[s].len() as f64 {
            id
        } else {
            BACKGROUND
        }
    }

    /// The bounding box `[x, y, w, h]` of segment `s`.
    pub fn bbox(&self, s: usize) -> [u32; 4] {
        let w = self.width;
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for &i in &self.segments[s] {
            let (x, y) = (i % w, i / w);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        [x0, y0, x1 + 1 - x0, y1 + 1 - y0]
    }

    /// Segments of at least `min_px` pixels (indices).
    pub fn large(&self, min_px: usize) -> Vec<usize> {
        (0..self.segments.len())
            .filter(|&s| self.segments[s].len() >= min_px)
            .collect()
    }

    /// The label map with segment `s` painted `classes[s]` ([`BACKGROUND`] leaves it), and
    /// each pixel without depth given the class that at least two of its four neighbours
    /// share (two passes: the dropped depth along object edges).
    pub fn paint(&self, classes: &[u32], depth_m: &[f32]) -> Result<LabelMap> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = vec![BACKGROUND; w * h];
        for (s, members) in self.segments.iter().enumerate() {
            let c = classes.get(s).copied().unwrap_or(BACKGROUND);
            for &i in members {
                out[i as usize] = c;
            }
        }
        for _ in 0..2 {
            let before = out.clone();
            for i in 0..w * h {
                if is_valid(depth_m[i]) || before[i] != BACKGROUND {
                    continue;
                }
                let mut seen: [(u32, u8); 4] = [(BACKGROUND, 0); 4];
                for j in neighbours4(i, w, h) {
                    let l = before[j];
                    if l == BACKGROUND {
                        continue;
                    }
                    if let Some(e) = seen.iter_mut().find(|e| e.1 > 0 && e.0 == l) {
                        e.1 += 1;
                    } else if let Some(e) = seen.iter_mut().find(|e| e.1 == 0) {
                        *e = (l, 1);
                    }
                }
                if let Some(&(l, _)) = seen.iter().find(|e| e.1 >= 2) {
                    out[i] = l;
                }
            }
        }
        LabelMap::new(self.width, self.height, out)
    }
}

impl DepthSegments {
    /// [`Self::paint`], then the objects grown into their feet ([`Self::grow_feet`]) where
    /// neighbouring colours differ by less than `cfg.feet_color_tol` (the sum over R, G, B of
    /// 0-255 levels): the label map the segment classifier's classes make. `rgb` holds the
    /// frame's interleaved 8-bit colours.
    pub fn paint_with_feet(
        &self,
        classes: &[u32],
        rgb: &[u8],
        depth_m: &[f32],
        cfg: &DepthRefineConfig,
    ) -> Result<LabelMap> {
        let n = self.width as usize * self.height as usize;
        if rgb.len() != 3 * n {
            return Err(DataError::Config {
                field: "rgb".into(),
                reason: format!("{} values for {n} pixels (3 per pixel)", rgb.len()),
            });
        }
        let mut labels = self.paint(classes, depth_m)?.labels;
        let tol = cfg.feet_color_tol;
        self.grow_feet(&mut labels, depth_m, cfg, &|i, j, _| {
            (0..3)
                .map(|c| (f64::from(rgb[3 * i + c]) - f64::from(rgb[3 * j + c])).abs())
                .sum::<f64>()
                < tol
        });
        LabelMap::new(self.width, self.height, labels)
    }
}

/// A depth segment takes the class of the GT object covering at least this share of it in
/// [`segment_oracle`] (and in the segment classifier's training crops); otherwise it is
/// background.
pub const MAJORITY_SHARE: f64 = 0.5;

/// The label map a perfect segment classifier would give for the GT labels `gt`: every depth
/// segment of at least `cfg.min_segment_px` pixels painted with the GT class covering at
/// least [`MAJORITY_SHARE`] of it, then grown into its feet by colour
/// ([`DepthSegments::paint_with_feet`]). What depth segmentation keeps of each object: thin
/// parts lying within the support plane's tolerance and pixels without depth are lost, a
/// segment two objects share goes to one of them.
pub fn segment_oracle(
    gt: &LabelMap,
    rgb: &[u8],
    depth_m: &[f32],
    cfg: &DepthRefineConfig,
) -> Result<LabelMap> {
    let segs = DepthSegments::new(gt.width, gt.height, depth_m, cfg)?;
    let mut classes = vec![BACKGROUND; segs.segments.len()];
    for s in segs.large(cfg.min_segment_px) {
        classes[s] = segs.majority_class(s, &gt.labels, MAJORITY_SHARE);
    }
    segs.paint_with_feet(&classes, rgb, depth_m, cfg)
}

/// The label with the most votes and its count (the smaller id on a tie).
fn leading(votes: &BTreeMap<u32, usize>) -> Option<(u32, usize)> {
    votes
        .iter()
        .max_by_key(|&(id, &n)| (n, std::cmp::Reverse(*id)))
        .map(|(&id, &n)| (id, n))
}

/// The median depth of each object pixel's 3×3 neighbourhood, over the neighbours that may
/// be objects and lie within the jump of it (so a corner pixel does not take the depth of
/// the surface behind it).
fn median3(
    w: usize,
    h: usize,
    depth_m: &[f32],
    front: &[bool],
    cfg: &DepthRefineConfig,
) -> Vec<f32> {
    let mut out = depth_m.to_vec();
    let mut v = Vec::with_capacity(9);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !front[i] {
                continue;
            }
            let zi = depth_m[i];
            let jump = cfg.jump(f64::from(zi));
            v.clear();
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let k = yy * w + xx;
                    if front[k] && f64::from((depth_m[k] - zi).abs()) < jump {
                        v.push(depth_m[k]);
                    }
                }
            }
            // Empty only with a zero jump tolerance (no noise model), where the pixel keeps
            // its own depth.
            v.sort_unstable_by(f32::total_cmp);
            if let Some(&m) = v.get(v.len() / 2) {
                out[i] = m;
            }
        }
    }
    out
}

/// The 4-neighbours of pixel `i` in a `w`×`h` frame.
fn neighbours4(i: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (i % w, i / w);
    [
        (x > 0).then(|| i - 1),
        (x + 1 < w).then(|| i + 1),
        (y > 0).then(|| i - w),
        (y + 1 < h).then(|| i + w),
    ]
    .into_iter()
    .flatten()
}

/// Cleans `labels` (the network's label map) with the depth of the same frame; see the module
/// docs. `depth_m` holds one value per pixel in metres (0, negative or non-finite = none).
pub fn refine_labels(
    labels: &LabelMap,
    depth_m: &[f32],
    cfg: &DepthRefineConfig,
) -> Result<(LabelMap, DepthRefineReport)> {
    let (w, h) = (labels.width as usize, labels.height as usize);
    let segs = DepthSegments::new(labels.width, labels.height, depth_m, cfg)?;
    let n = w * h;

    // Votes.
    let mut out = vec![BACKGROUND; n];
    let mut object_segments = 0;
    for s in segs.large(cfg.min_segment_px) {
        let members = &segs.segments[s];
        let mut votes = segs.votes(s, &labels.labels);
        votes.remove(&BACKGROUND);
        let object_votes: usize = votes.values().sum();
        if (object_votes as f64) < cfg.min_object_share * members.len() as f64 || object_votes == 0
        {
            continue;
        }
        object_segments += 1;
        let lead = leading(&votes).map_or(BACKGROUND, |(id, _)| id);
        let keep = |l: u32| {
            votes
                .get(&l)
                .is_some_and(|&c| c as f64 >= cfg.min_class_share * object_votes as f64)
        };
        for &i in members {
            let l = labels.labels[i as usize];
            out[i as usize] = if keep(l) { l } else { lead };
        }
    }

    // Feet: grow objects into near-plane pixels that the network labels the same.
    segs.grow_feet(&mut out, depth_m, cfg, &|_, j, l| labels.labels[j] == l);

    // Pixels without depth keep a surviving class.
    let survived: std::collections::BTreeSet<u32> =
        out.iter().copied().filter(|&l| l != BACKGROUND).collect();
    for i in 0..n {
        if !is_valid(depth_m[i]) && survived.contains(&labels.labels[i]) {
            out[i] = labels.labels[i];
        }
    }
    let changed_px = out
        .iter()
        .zip(&labels.labels)
        .filter(|(a, b)| a != b)
        .count();
    let report = DepthRefineReport {
        plane: segs.plane.map(|(p, _)| p),
        plane_share: segs.plane.map_or(0.0, |(_, s)| s),
        segments: segs.segments.len(),
        object_segments,
        changed_px,
    };
    Ok((LabelMap::new(labels.width, labels.height, out)?, report))
}

fn is_valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

fn on_plane(p: &[f64; 3], u: f64, v: f64, z: f64, cfg: &DepthRefineConfig) -> bool {
    let wp = p[0] * u + p[1] * v + p[2];
    wp > 0.0 && (1.0 / wp - z).abs() < cfg.plane_tol(z)
}

/// Solves the 3×3 system `a x = b` by Gaussian elimination with partial pivoting; `None`
/// when it is (numerically) singular.
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    let scale = a
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(f64::MIN_POSITIVE);
    for col in 0..3 {
        let piv = (col..3).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))?;
        if a[piv][col].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot_row = a[col];
        for r in col + 1..3 {
            let f = a[r][col] / pivot_row[col];
            for (v, p) in a[r].iter_mut().zip(&pivot_row).skip(col) {
                *v -= f * p;
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for r in (0..3).rev() {
        let s: f64 = (r + 1..3).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 64×48 frame: a tilted table plane, a box (object 3) standing on it in front, a
    /// second box (object 7) overlapping it farther back, and a distractor (no label).
    fn scene() -> (Vec<f32>, Vec<u32>) {
        let (w, h) = (64usize, 48usize);
        let plane = |x: usize, y: usize| {
            let (u, v) = (x as f64 / w as f64, y as f64 / h as f64);
            1.0 / (1.0 + 0.2 * u + 0.6 * v) // 0.56-1.0 m, nearer at the bottom
        };
        let mut depth = vec![0f32; w * h];
        let mut truth = vec![BACKGROUND; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut z = plane(x, y);
                if (30..50).contains(&x) && (10..30).contains(&y) {
                    z -= 0.08; // object 7
                    truth[i] = 7;
                }
                if (20..36).contains(&x) && (18..40).contains(&y) {
                    z = plane(x, y) - 0.25; // object 3, in front of 7
                    truth[i] = 3;
                }
                if (4..12).contains(&x) && (30..40).contains(&y) {
                    z -= 0.05; // distractor: the network calls it background
                }
                depth[i] = z as f32;
            }
        }
        (depth, truth)
    }

    #[test]
    fn finds_the_plane_and_restores_boundaries_and_classes() {
        let (w, h) = (64u32, 48u32);
        let (depth, truth) = scene();
        let (p, share) = support_plane(w, h, &depth, &DepthRefineConfig::default()).unwrap();
        assert!(
            (p[0] - 0.2).abs() < 1e-4 && (p[1] - 0.6).abs() < 1e-4 && (p[2] - 1.0).abs() < 1e-4,
            "{p:?}"
        );
        assert!(share > 0.6 && share < 0.9, "{share}");

        // The network: blurred boundaries (every object dilated by 2 px), a patch of the
        // wrong class inside object 3, a few stray labels on the table and the distractor.
        let mut net = vec![BACKGROUND; truth.len()];
        let at = |x: i64, y: i64| -> Option<usize> {
            ((0..64).contains(&x) && (0..48).contains(&y)).then(|| (y * 64 + x) as usize)
        };
        for y in 0..48i64 {
            for x in 0..64i64 {
                let mut best = BACKGROUND;
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        if let Some(j) = at(x + dx, y + dy)
                            && truth[j] != BACKGROUND
                        {
                            best = best.max(truth[j]);
                        }
                    }
                }
                net[at(x, y).unwrap()] = best;
            }
        }
        for y in 30..33 {
            for x in 24..27 {
                net[y * 64 + x] = 7; // wrong class inside object 3 (9 of 352 px)
            }
        }
        net[5 * 64 + 5] = 3; // stray on the table
        net[35 * 64 + 6] = 7; // one pixel on the distractor
        let labels = LabelMap::new(w, h, net.clone()).unwrap();
        let (out, report) = refine_labels(&labels, &depth, &DepthRefineConfig::default()).unwrap();
        assert!(report.plane.is_some());
        assert_eq!(report.object_segments, 2, "{report:?}");
        let wrong = out
            .labels
            .iter()
            .zip(&truth)
            .filter(|(a, b)| a != b)
            .count();
        let wrong_before = net.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert_eq!(wrong, 0, "before: {wrong_before} wrong pixels");
        assert!(wrong_before > 200);
        assert_eq!(report.changed_px, wrong_before);
    }

    #[test]
    fn objects_that_touch_a_few_millimetres_apart_are_two_segments_despite_the_noise() {
        // A table at 1 m; on it a slanted face (4 mm deeper per pixel, as a side seen at a
        // grazing angle) and, touching its right edge, a second object 12 mm behind the
        // first's last pixel: under the jump (15 mm at 0.6 m), over the step (3 sigma,
        // 7.2 mm). Every pixel carries the sensor's noise at 0.6 m (2.4 mm), drawn
        // deterministically.
        let (w, h) = (60usize, 30usize);
        let cfg = DepthRefineConfig::default();
        let sigma = cfg.sigma(0.6) as f32;
        let mut state = 7u64;
        let mut noise = || {
            // Sum of 4 uniforms: close enough to a Gaussian for the test, unit variance.
            let mut t = 0.0f32;
            for _ in 0..4 {
                state = splitmix64(state);
                t += (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            }
            t * 3.0f32.sqrt()
        };
        let mut depth = vec![0f32; w * h];
        let mut truth = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let (z, t) = if (5..25).contains(&y) && (10..30).contains(&x) {
                    (0.52 + 0.004 * (x - 10) as f32, 1)
                } else if (5..25).contains(&y) && (30..50).contains(&x) {
                    (0.52 + 0.004 * 19.0 + 0.012, 2)
                } else {
                    (1.0, 0)
                };
                depth[i] = z + sigma * noise();
                truth[i] = t;
            }
        }
        let segs = DepthSegments::new(w as u32, h as u32, &depth, &cfg).unwrap();
        let big = segs.large(cfg.min_segment_px);

        let of = |t: u8| -> Vec<u32> {
            (0..w * h)
                .filter(|&i| truth[i] == t && segs.segment_of[i] != NO_SEGMENT)
                .map(|i| segs.segment_of[i])
                .collect()
        };
        // Each object is (nearly) one segment of its own: the slanted face does not break
        // into strips, and the two do not merge.
        for t in [1u8, 2] {
            let ids = of(t);
            let mut counts = BTreeMap::<u32, usize>::new();
            for id in &ids {
                *counts.entry(*id).or_default() += 1;
            }
            let (&main, &n) = counts.iter().max_by_key(|(_, n)| **n).unwrap();
            assert!(big.contains(&(main as usize)));
            assert!(
                n >= 380,
                "object {t}: {n} of 400 px in its main segment, {counts:?}"
            );
            let other = if t == 1 { 2 } else { 1 };
            assert!(
                !of(other).contains(&main),
                "objects 1 and 2 share a segment"
            );
        }
        // Without the median step test (the step as large as the jump: off), they merge.
        let merged = DepthSegments::new(
            w as u32,
            h as u32,
            &depth,
            &DepthRefineConfig {
                step_m: cfg.jump_m,
                step_sigmas: cfg.jump_sigmas,
                ..cfg.clone()
            },
        )
        .unwrap();
        let (a, b) = (
            truth.iter().position(|&t| t == 1),
            truth.iter().position(|&t| t == 2),
        );
        assert_eq!(
            merged.segment_of[a.unwrap() + 5 * w + 5],
            merged.segment_of[b.unwrap() + 5 * w + 5]
        );
    }

    #[test]
    fn keeps_two_classes_that_share_a_segment_and_drops_distractors() {
        // Two objects side by side at the same depth (one segment): both keep their pixels.
        let (w, h) = (40usize, 20usize);
        let mut depth = vec![1.0f32; w * h];
        let mut net = vec![BACKGROUND; w * h];
        for y in 5..15 {
            for x in 5..35 {
                depth[y * w + x] = 0.8;
                net[y * w + x] = if x < 20 { 2 } else { 5 };
            }
        }
        // A segment the network calls background but for 10 %: it stays background.
        for y in 16..20 {
            for x in 0..10 {
                depth[y * w + x] = 0.7;
            }
        }
        net[17 * w + 1] = 5;
        net[17 * w + 2] = 5;
        net[18 * w + 3] = 5;
        net[18 * w + 4] = 5;
        let labels = LabelMap::new(w as u32, h as u32, net.clone()).unwrap();
        let (out, report) = refine_labels(&labels, &depth, &DepthRefineConfig::default()).unwrap();
        assert_eq!(report.object_segments, 1);
        for y in 5..15 {
            for x in 5..35 {
                assert_eq!(out.labels[y * w + x], net[y * w + x]);
            }
        }
        assert!(out.labels[16 * w..].iter().all(|&l| l == BACKGROUND));
        // A minority class under min_class_share inside a segment goes to the leading one.
        let mut minor = net.clone();
        minor[6 * w + 6] = 9;
        minor[7 * w + 6] = 9;
        let (out, _) = refine_labels(
            &LabelMap::new(w as u32, h as u32, minor).unwrap(),
            &depth,
            &DepthRefineConfig::default(),
        )
        .unwrap();
        assert_eq!(out.labels[6 * w + 6], 5, "2 has 148 votes, 5 has 150");
    }

    #[test]
    fn pixels_without_depth_keep_surviving_classes_only() {
        let (w, h) = (30usize, 30usize);
        let mut depth = vec![1.0f32; w * h];
        let mut net = vec![BACKGROUND; w * h];
        for y in 10..20 {
            for x in 10..20 {
                depth[y * w + x] = 0.7;
                net[y * w + x] = 4;
            }
        }
        depth[10 * w + 10] = 0.0; // a hole inside object 4
        depth[2 * w + 2] = f32::NAN; // a hole on the table labelled as object 8
        net[2 * w + 2] = 8;
        let (out, _) = refine_labels(
            &LabelMap::new(w as u32, h as u32, net).unwrap(),
            &depth,
            &DepthRefineConfig::default(),
        )
        .unwrap();
        assert_eq!(out.labels[10 * w + 10], 4);
        assert_eq!(out.labels[2 * w + 2], BACKGROUND);
    }

    #[test]
    fn painting_fills_depth_holes_and_feet_grow_only_where_accepted() {
        // 12×8, plane at 1 m; a 4×4 object at 0.9 m in columns 4-7, rows 2-5, with a hole
        // (no depth) at its edge, (7, 3); its foot row 6 lies on the plane.
        let (w, h) = (12usize, 8usize);
        let mut depth = vec![1.0f32; w * h];
        for y in 2..6 {
            for x in 4..8 {
                depth[y * w + x] = 0.9;
            }
        }
        depth[3 * w + 7] = 0.0;
        let cfg = DepthRefineConfig {
            min_segment_px: 1,
            ..Default::default()
        };
        let segs = DepthSegments::new(w as u32, h as u32, &depth, &cfg).unwrap();
        let large = segs.large(1);
        assert_eq!(large.len(), 1);
        assert_eq!(segs.segments[large[0]].len(), 15);
        assert_eq!(segs.bbox(large[0]), [4, 2, 4, 4]);
        let mut classes = vec![BACKGROUND; segs.segments.len()];
        classes[large[0]] = 6;
        let painted = segs.paint(&classes, &depth).unwrap();
        assert_eq!(
            painted.labels[3 * w + 7],
            6,
            "the hole has three object neighbours"
        );
        assert_eq!(painted.labels.iter().filter(|&&l| l == 6).count(), 16);
        // The feet: the plane pixels under the object join it where `accept` says so, and
        // not the depth jump from 0.9 m to 1 m... which is 10 cm: no pixel joins.
        let mut grown = painted.labels.clone();
        segs.grow_feet(&mut grown, &depth, &cfg, &|_, _, _| true);
        assert_eq!(grown, painted.labels);
        // An object 1.5 cm in front of the plane (rows 2-5) with a foot continuous in depth
        // (row 6 at 0.997 m, inside the plane's tolerance): the foot joins where accepted.
        let mut d2 = vec![1.0f32; w * h];
        for x in 4..8 {
            for y in 2..6 {
                d2[y * w + x] = 0.985;
            }
            d2[6 * w + x] = 0.997;
        }
        let segs2 = DepthSegments::new(w as u32, h as u32, &d2, &cfg).unwrap();
        let s2 = segs2.large(1)[0];
        let mut classes2 = vec![BACKGROUND; segs2.segments.len()];
        classes2[s2] = 6;
        let base = segs2.paint(&classes2, &d2).unwrap().labels;
        let mut yes = base.clone();
        segs2.grow_feet(&mut yes, &d2, &cfg, &|_, j, _| j / w == 6);
        assert!(
            (4..8).all(|x| yes[6 * w + x] == 6),
            "{:?}",
            &yes[6 * w..7 * w]
        );
        assert_eq!(yes[7 * w + 5], BACKGROUND, "only row 6 was accepted");
        let mut no = base.clone();
        segs2.grow_feet(&mut no, &d2, &cfg, &|_, _, _| false);
        assert_eq!(no, base);
    }

    #[test]
    fn bad_input_names_the_field() {
        let labels = LabelMap::new(4, 4, vec![0; 16]).unwrap();
        let e = refine_labels(&labels, &[1.0; 15], &DepthRefineConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("depth") && e.contains("15"), "{e}");
        let cfg = DepthRefineConfig {
            min_class_share: 1.5,
            ..Default::default()
        };
        let e = refine_labels(&labels, &[1.0; 16], &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("depth_refine.min_class_share"), "{e}");
        // No valid depth at all: no plane, nothing becomes an object.
        let (out, r) = refine_labels(
            &LabelMap::new(4, 4, vec![3; 16]).unwrap(),
            &[0.0; 16],
            &DepthRefineConfig::default(),
        )
        .unwrap();
        assert!(r.plane.is_none());
        assert!(out.labels.iter().all(|&l| l == BACKGROUND));
    }

    /// The oracle keeps each object's raised pixels with its GT class, loses a thin part
    /// lying on the table (within the plane's tolerance), leaves the unlabelled distractor
    /// as background, and refuses colours of the wrong length.
    #[test]
    fn the_segment_oracle_keeps_what_the_depth_separates() {
        let (w, h) = (64u32, 48u32);
        let (mut depth, mut truth) = scene();
        // A thin part of object 3 lying on the table, 2 mm above it, right of its box.
        let thin: Vec<usize> = (40..58)
            .flat_map(|x| (42..44).map(move |y| y * 64 + x))
            .collect();
        for &i in &thin {
            depth[i] -= 0.002;
            truth[i] = 3;
        }
        // Colours: the table mid grey, the objects and the thin part far from it and from
        // each other, so the feet grow nowhere.
        let mut rgb = vec![128u8; 3 * truth.len()];
        for (i, &t) in truth.iter().enumerate() {
            let c: [u8; 3] = match t {
                3 => [250, 10, 10],
                7 => [10, 250, 10],
                _ => [128, 128, 128],
            };
            rgb[3 * i..3 * i + 3].copy_from_slice(&c);
        }
        for &i in &thin {
            rgb[3 * i..3 * i + 3].copy_from_slice(&[10, 10, 250]);
        }
        let gt = LabelMap::new(w, h, truth.clone()).unwrap();
        let cfg = DepthRefineConfig::default();
        let out = segment_oracle(&gt, &rgb, &depth, &cfg).unwrap();
        let (mut right, mut raised) = (0, 0);
        for (i, (&t, &o)) in truth.iter().zip(&out.labels).enumerate() {
            if thin.contains(&i) {
                assert_eq!(o, BACKGROUND, "pixel {i} of the thin part");
            } else if t != BACKGROUND {
                raised += 1;
                right += usize::from(o == t);
            } else {
                assert_eq!(o, BACKGROUND, "pixel {i}: table or distractor");
            }
        }
        assert!(right as f64 >= 0.95 * raised as f64, "{right} of {raised}");
        let e = segment_oracle(&gt, &rgb[3..], &depth, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rgb"), "{e}");
    }
}
