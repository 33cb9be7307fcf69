//! Object masks of one frame: per-pixel label maps (a segmentation network's output, a label
//! PNG), per-instance masks (connected components of a label map, BOP `mask_visib` files) and
//! boxes, which is what `cfpose predict` and `cfpose_net::Estimator::estimate` take.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{DataError, Result, imageio};

/// Label 0 is background in every label map.
pub const BACKGROUND: u32 = 0;

/// The label PNG of one frame in a label folder, `dir/SSSSSS/IIIIII.png` (scene id and image
/// id, six digits each, as BOP names its folders and images): the layout `cfpose seg
/// --save-labels DIR` writes and `--masks DIR` reads. [`LabelMap::write_png`] creates the
/// scene folder.
pub fn label_png_path(dir: &Path, scene_id: u32, im_id: u32) -> PathBuf {
    dir.join(format!("{scene_id:06}"))
        .join(format!("{im_id:06}.png"))
}

/// How a label map becomes instance masks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InstanceSplit {
    /// One instance per object id, `mask = label == id` (the YCB-Video and DenseFusion
    /// convention: one object per class per frame), so an object cut in two by an occluder
    /// stays one object. The default for label PNGs.
    #[default]
    Class,
    /// One instance per 4-connected component of each id ([`LabelMap::instances`]): for a
    /// segmentation network's output, or a label map with several objects of one class.
    Components,
}

impl std::str::FromStr for InstanceSplit {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "class" | "per-class" => Ok(Self::Class),
            "components" | "connected" => Ok(Self::Components),
            other => Err(format!("{other:?}: expected class or components")),
        }
    }
}

impl std::fmt::Display for InstanceSplit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Class => "class",
            Self::Components => "components",
        })
    }
}

/// The instances of a label map, and why there are none when there are none.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelInstances {
    /// Largest first.
    pub masks: Vec<InstanceMask>,
    /// `Some` exactly when `masks` is empty: what the map holds and why nothing was kept
    /// (naming the file when it came from one).
    pub empty_reason: Option<String>,
}

/// Per-pixel object ids of a frame (row-major; [`BACKGROUND`] = no object).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelMap {
    pub width: u32,
    pub height: u32,
    pub labels: Vec<u32>,
}

impl LabelMap {
    /// Checks that there is one label per pixel.
    pub fn new(width: u32, height: u32, labels: Vec<u32>) -> Result<Self> {
        if labels.len() != width as usize * height as usize {
            return Err(DataError::Config {
                field: "labels".into(),
                reason: format!("{} labels for a {width}x{height} frame", labels.len()),
            });
        }
        Ok(Self {
            width,
            height,
            labels,
        })
    }

    /// Reads an 8-bit label PNG whose pixel values are object ids (YCB-Video `-label.png`,
    /// what `cfpose predict --save-labels` writes).
    pub fn read_png(path: &Path, expected: Option<(u32, u32)>) -> Result<Self> {
        let img = imageio::read_label(path, expected)?;
        let (w, h) = (img.width(), img.height());
        Self::new(w, h, img.into_raw().into_iter().map(u32::from).collect())
    }

    /// Writes the map as an 8-bit label PNG (atomically). Ids above 255 are an error.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let mut raw = Vec::with_capacity(self.labels.len());
        for &l in &self.labels {
            raw.push(u8::try_from(l).map_err(|_| {
                DataError::invalid(path, "labels", format!("object id {l} does not fit 8 bits"))
            })?);
        }
        let img = image::GrayImage::from_raw(self.width, self.height, raw).ok_or_else(|| {
            DataError::invalid(path, "labels", "label count does not match the size")
        })?;
        imageio::write_mask(path, &img)
    }

    /// One instance per object id (`mask = label == id`, [`InstanceSplit::Class`]) for the ids
    /// with at least `min_pixels` pixels, largest first.
    pub fn class_instances(&self, min_pixels: usize) -> Vec<InstanceMask> {
        let mut counts: std::collections::BTreeMap<u32, usize> = Default::default();
        for &l in &self.labels {
            if l != BACKGROUND {
                *counts.entry(l).or_default() += 1;
            }
        }
        let mut out: Vec<InstanceMask> = counts
            .into_iter()
            .filter(|&(_, n)| n >= min_pixels.max(1))
            .map(|(id, _)| InstanceMask {
                obj_id: id,
                width: self.width,
                height: self.height,
                mask: self.labels.iter().map(|&l| l == id).collect(),
            })
            .collect();
        out.sort_by_key(|m| std::cmp::Reverse(m.pixel_count()));
        out
    }

    /// The instances under `split` with at least `min_pixels` pixels, and the reason when
    /// there are none; `source` (the file the map came from, if any) is named in it.
    pub fn split_instances(
        &self,
        split: InstanceSplit,
        min_pixels: usize,
        source: Option<&Path>,
    ) -> LabelInstances {
        let masks = match split {
            InstanceSplit::Class => self.class_instances(min_pixels),
            InstanceSplit::Components => self.instances(min_pixels),
        };
        let empty_reason = masks
            .is_empty()
            .then(|| self.no_instance_reason(split, min_pixels, source));
        LabelInstances {
            masks,
            empty_reason,
        }
    }

    /// Why [`Self::split_instances`] keeps nothing: no object pixel at all, every object id
    /// under the minimum, or (components) every component under it although some id is not,
    /// as in a sparse or dithered label image.
    fn no_instance_reason(
        &self,
        split: InstanceSplit,
        min_pixels: usize,
        source: Option<&Path>,
    ) -> String {
        let from = source.map_or_else(|| "label map".to_string(), |p| p.display().to_string());
        let min = min_pixels.max(1);
        let per_class = self.class_instances(1);
        let Some(largest) = per_class.first() else {
            return format!("{from}: no object pixels (every pixel is background, 0)");
        };
        let (id, n) = (largest.obj_id, largest.pixel_count());
        if n < min {
            return format!(
                "{from}: {} object id(s), the largest (object {id}) has {n} pixels, fewer than \
                 the minimum mask size of {min}",
                per_class.len()
            );
        }
        let biggest = self
            .instances(1)
            .first()
            .map_or(0, InstanceMask::pixel_count);
        format!(
            "{from}: every 4-connected component is under the minimum mask size of {min} pixels \
             (the largest has {biggest}) although object {id} has {n} pixels: a sparse or \
             dithered label image; split it by class ({split} was asked)"
        )
    }

    /// Splits the map into one instance per 4-connected component of each object id, keeping
    /// components of at least `min_pixels` pixels, largest first ([`InstanceSplit::Components`];
    /// label PNGs are split by class by default, [`Self::split_instances`]).
    pub fn instances(&self, min_pixels: usize) -> Vec<InstanceMask> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut seen = vec![false; w * h];
        let mut out = Vec::new();
        let mut stack = Vec::new();
        for start in 0..w * h {
            let id = self.labels[start];
            if id == BACKGROUND || seen[start] {
                continue;
            }
            let mut pixels = Vec::new();
            seen[start] = true;
            stack.push(start);
            while let Some(p) = stack.pop() {
                pixels.push(p);
                let (x, y) = (p % w, p / w);
                let mut visit = |q: usize| {
                    if !seen[q] && self.labels[q] == id {
                        seen[q] = true;
                        stack.push(q);
                    }
                };
                if x > 0 {
                    visit(p - 1);
                }
                if x + 1 < w {
                    visit(p + 1);
                }
                if y > 0 {
                    visit(p - w);
                }
                if y + 1 < h {
                    visit(p + w);
                }
            }
            if pixels.len() >= min_pixels.max(1) {
                let mut mask = vec![false; w * h];
                for &p in &pixels {
                    mask[p] = true;
                }
                out.push(InstanceMask {
                    obj_id: id,
                    width: self.width,
                    height: self.height,
                    mask,
                });
            }
        }
        out.sort_by_key(|m| std::cmp::Reverse(m.pixel_count()));
        out
    }

    /// [`Self::instances`], keeping of each object id only the components with at least
    /// `min_fraction` of its largest component's pixels (a segmentation network's stray
    /// fragments of an object are dropped; a second instance of similar size is kept).
    pub fn instances_relative(&self, min_pixels: usize, min_fraction: f64) -> Vec<InstanceMask> {
        let all = self.instances(min_pixels);
        let mut largest: std::collections::BTreeMap<u32, usize> = Default::default();
        for m in &all {
            let e = largest.entry(m.obj_id).or_default();
            *e = (*e).max(m.pixel_count());
        }
        all.into_iter()
            .filter(|m| m.pixel_count() as f64 >= min_fraction * largest[&m.obj_id] as f64)
            .collect()
    }
}

/// One object instance's pixels in a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstanceMask {
    pub obj_id: u32,
    pub width: u32,
    pub height: u32,
    /// Row-major, `true` = the object.
    pub mask: Vec<bool>,
}

impl InstanceMask {
    /// Checks that there is one value per pixel.
    pub fn new(obj_id: u32, width: u32, height: u32, mask: Vec<bool>) -> Result<Self> {
        if mask.len() != width as usize * height as usize {
            return Err(DataError::Config {
                field: "mask".into(),
                reason: format!("{} mask values for a {width}x{height} frame", mask.len()),
            });
        }
        Ok(Self {
            obj_id,
            width,
            height,
            mask,
        })
    }

    /// Reads a binary mask PNG (BOP `mask_visib`: 255 = object) for `obj_id`.
    pub fn read_png(path: &Path, obj_id: u32, expected: Option<(u32, u32)>) -> Result<Self> {
        let img = imageio::read_mask(path, expected)?;
        let (w, h) = (img.width(), img.height());
        Self::new(
            obj_id,
            w,
            h,
            img.into_raw().into_iter().map(|v| v != 0).collect(),
        )
    }

    pub fn pixel_count(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }
}

/// A detection box `[x, y, w, h]` (pixels, BOP convention) of an object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectBox {
    pub obj_id: u32,
    pub bbox: [i32; 4],
}

impl ObjectBox {
    /// Whether pixel (x, y) lies inside the box.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        let [bx, by, bw, bh] = self.bbox;
        let (x, y) = (i64::from(x), i64::from(y));
        x >= i64::from(bx)
            && y >= i64::from(by)
            && x < i64::from(bx) + i64::from(bw)
            && y < i64::from(by) + i64::from(bh)
    }
}

/// Reads a boxes file: a JSON list of `{"obj_id": N, "bbox": [x, y, w, h]}`. Boxes with a
/// non-positive width or height are errors naming the entry.
pub fn read_boxes(path: &Path) -> Result<Vec<ObjectBox>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    let boxes: Vec<ObjectBox> = serde_json::from_str(&text).map_err(|e| {
        DataError::invalid(
            path,
            "boxes",
            format!("not a list of {{obj_id, bbox}}: {e}"),
        )
    })?;
    for (i, b) in boxes.iter().enumerate() {
        if b.bbox[2] <= 0 || b.bbox[3] <= 0 {
            return Err(DataError::invalid(
                path,
                format!("[{i}].bbox"),
                format!("{:?} has a non-positive width or height", b.bbox),
            ));
        }
    }
    Ok(boxes)
}

/// Clears the pixels of `mask` whose depth lies more than `reach_m` from the median depth of
/// its pixels with valid depth (finite and positive); returns how many were cleared.
///
/// With `reach_m` the object's diameter this drops no pixel of the object as long as at
/// least half the mask's valid pixels are on it (no two points of the object are farther
/// apart than its diameter): what it drops is depth the mask does not belong to. A real
/// dataset's labels are its models rendered at their GT poses, and at their edges and
/// through their holes the camera sees the background behind them; YCB-Video's pitcher base
/// has 418 such pixels up to 2.5 m behind a median of 0.77 m. Synthetic masks and depth come
/// from one render and have none, so the networks never learn to ignore them.
pub fn drop_far_depth(mask: &mut [bool], depth_m: &[f32], reach_m: f64) -> usize {
    let valid = |d: f32| d.is_finite() && d > 0.0;
    let mut depths: Vec<f32> = mask
        .iter()
        .zip(depth_m)
        .filter(|&(&on, &d)| on && valid(d))
        .map(|(_, &d)| d)
        .collect();
    if depths.is_empty() || !(reach_m.is_finite() && reach_m > 0.0) {
        return 0;
    }
    let mid = depths.len() / 2;
    let (_, &mut median, _) = depths.select_nth_unstable_by(mid, f32::total_cmp);
    let mut cleared = 0;
    for (on, &d) in mask.iter_mut().zip(depth_m) {
        if *on && valid(d) && (f64::from(d) - f64::from(median)).abs() > reach_m {
            *on = false;
            cleared += 1;
        }
    }
    cleared
}

/// Grows object `obj_id` of `labels` into the background pixels where the object's model,
/// at its estimated pose, shows the depth measured there: a walk from the object's pixels
/// through 4-neighbours that are [`BACKGROUND`], have a valid measured depth (finite and
/// positive) and lie within `tol_m` of `model_depth_m` (the model's depth image at the pose,
/// +inf where it does not reach, e.g. from `cfpose_geom::camera::splat_depth`). Returns how
/// many pixels were added.
///
/// This gives a segment back what depth segmentation cut off it: the steep side of a box,
/// whose depth jumps from pixel to pixel, or the tip of a handle lying in the table's
/// plane. A pixel of the table beside the object is farther than the model's surface above
/// it and stays background; pixels of other objects are never taken.
pub fn grow_into_model(
    labels: &mut LabelMap,
    obj_id: u32,
    depth_m: &[f32],
    model_depth_m: &[f32],
    tol_m: f64,
) -> usize {
    let (w, h) = (labels.width as usize, labels.height as usize);
    if obj_id == BACKGROUND || depth_m.len() != w * h || model_depth_m.len() != w * h {
        return 0;
    }
    let fits = |i: usize| {
        let (d, m) = (depth_m[i], model_depth_m[i]);
        d.is_finite() && d > 0.0 && m.is_finite() && (f64::from(d) - f64::from(m)).abs() <= tol_m
    };
    let mut queue: std::collections::VecDeque<usize> = labels
        .labels
        .iter()
        .enumerate()
        .filter(|&(_, &l)| l == obj_id)
        .map(|(i, _)| i)
        .collect();
    let mut added = 0;
    while let Some(i) = queue.pop_front() {
        let (x, y) = (i % w, i / w);
        let neighbours = [
            (x > 0).then(|| i - 1),
            (x + 1 < w).then(|| i + 1),
            (y > 0).then(|| i - w),
            (y + 1 < h).then(|| i + w),
        ];
        for j in neighbours.into_iter().flatten() {
            if labels.labels[j] == BACKGROUND && fits(j) {
                labels.labels[j] = obj_id;
                added += 1;
                queue.push_back(j);
            }
        }
    }
    added
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(rows: &[&str]) -> LabelMap {
        let h = rows.len() as u32;
        let w = rows[0].len() as u32;
        let labels = rows
            .iter()
            .flat_map(|r| {
                r.bytes()
                    .map(|b| if b == b'.' { 0 } else { u32::from(b - b'0') })
            })
            .collect();
        LabelMap::new(w, h, labels).unwrap()
    }

    #[test]
    fn components_split_by_id_and_connectivity_and_drop_small_ones() {
        let m = map(&[
            "11..22", //
            "11..22", //
            "....2.", //
            "3....1", //
        ]);
        let inst = m.instances(1);
        // Two separate 1-blobs, one 2-blob (5 px), one 3 pixel.
        let mut summary: Vec<(u32, usize)> =
            inst.iter().map(|i| (i.obj_id, i.pixel_count())).collect();
        assert_eq!(summary[0], (2, 5), "largest first");
        summary.sort();
        assert_eq!(summary, vec![(1, 1), (1, 4), (2, 5), (3, 1)]);
        // Diagonal neighbours are not connected (4-connectivity).
        let d = map(&["1.", ".1"]);
        assert_eq!(d.instances(1).len(), 2);
        // The minimum size drops the single pixels.
        let big: Vec<(u32, usize)> = m
            .instances(2)
            .iter()
            .map(|i| (i.obj_id, i.pixel_count()))
            .collect();
        assert_eq!(big, vec![(2, 5), (1, 4)]);
        // Relative to the largest component of the same id: the 1-pixel fragment of object 1
        // goes, object 3's only component stays.
        let rel: Vec<(u32, usize)> = m
            .instances_relative(1, 0.5)
            .iter()
            .map(|i| (i.obj_id, i.pixel_count()))
            .collect();
        assert_eq!(rel, vec![(2, 5), (1, 4), (3, 1)]);
        // The pixels are the component's.
        let two = &inst[0];
        assert!(two.mask[4] && two.mask[5] && two.mask[10] && !two.mask[0]);
    }

    #[test]
    fn label_folder_layout() {
        assert_eq!(
            label_png_path(Path::new("out/labels"), 48, 1),
            Path::new("out/labels/000048/000001.png")
        );
        assert_eq!(
            label_png_path(Path::new("d"), 1_234_567, 0),
            Path::new("d/1234567/000000.png")
        );
    }

    #[test]
    fn a_label_map_gives_one_instance_per_class_by_default() {
        // Object 1 is cut in two by an occluder (object 2): one instance of 6 pixels.
        let m = map(&[
            "1122.1", //
            "1122.1", //
            "....3.", //
        ]);
        assert_eq!(InstanceSplit::default(), InstanceSplit::Class);
        let got = m.split_instances(InstanceSplit::default(), 1, None);
        assert_eq!(got.empty_reason, None);
        let summary: Vec<(u32, usize)> = got
            .masks
            .iter()
            .map(|i| (i.obj_id, i.pixel_count()))
            .collect();
        assert_eq!(summary, vec![(1, 6), (2, 4), (3, 1)]);
        assert!(got.masks[0].mask[0] && got.masks[0].mask[5] && !got.masks[0].mask[2]);
        // On the flag, connected components: object 1 is two instances.
        let comps = m.split_instances(InstanceSplit::Components, 1, None).masks;
        let mut summary: Vec<(u32, usize)> =
            comps.iter().map(|i| (i.obj_id, i.pixel_count())).collect();
        summary.sort();
        assert_eq!(summary, vec![(1, 2), (1, 4), (2, 4), (3, 1)]);
        // The minimum size applies to the class's pixels, not to a fragment's.
        let big = m.split_instances(InstanceSplit::Class, 5, None).masks;
        assert_eq!(big.len(), 1);
        assert_eq!((big[0].obj_id, big[0].pixel_count()), (1, 6));
        assert_eq!("components".parse(), Ok(InstanceSplit::Components));
        assert_eq!("Class".parse(), Ok(InstanceSplit::Class));
        assert!("blobs".parse::<InstanceSplit>().is_err());
        assert_eq!(InstanceSplit::Components.to_string(), "components");
    }

    #[test]
    fn a_map_without_instances_says_why_and_names_the_file() {
        let file = Path::new("frames/000001_label.png");
        // All background.
        let empty = map(&["....", "...."]);
        let r = empty.split_instances(InstanceSplit::Class, 1, Some(file));
        assert!(r.masks.is_empty());
        let why = r.empty_reason.unwrap();
        assert!(
            why.contains("000001_label.png") && why.contains("no object pixels"),
            "{why}"
        );
        // Every object under the minimum.
        let few = map(&["1...", "..2."]);
        let why = few
            .split_instances(InstanceSplit::Class, 3, Some(file))
            .empty_reason
            .unwrap();
        assert!(
            why.contains("000001_label.png")
                && why.contains("fewer than the minimum mask size of 3"),
            "{why}"
        );
        // A dithered map: 8 pixels of object 1, no two 4-connected.
        let dithered = map(&["1.1.1.1.", ".1.1.1.1"]);
        assert_eq!(
            dithered
                .split_instances(InstanceSplit::Class, 4, Some(file))
                .masks
                .len(),
            1
        );
        let r = dithered.split_instances(InstanceSplit::Components, 4, Some(file));
        assert!(r.masks.is_empty());
        let why = r.empty_reason.unwrap();
        assert!(
            why.contains("000001_label.png")
                && why.contains("dithered")
                && why.contains("object 1 has 8 pixels")
                && why.contains("largest has 1"),
            "{why}"
        );
        // Without a file the reason still says what it is about.
        assert!(
            empty
                .split_instances(InstanceSplit::Class, 1, None)
                .empty_reason
                .unwrap()
                .starts_with("label map")
        );
    }

    #[test]
    fn sizes_are_checked_and_labels_round_trip_through_png() {
        assert!(LabelMap::new(2, 2, vec![0; 3]).is_err());
        assert!(InstanceMask::new(1, 2, 2, vec![true; 5]).is_err());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.png");
        let m = map(&["12", "0."]);
        m.write_png(&p).unwrap();
        assert_eq!(LabelMap::read_png(&p, Some((2, 2))).unwrap(), m);
        let wide = LabelMap::new(1, 1, vec![300]).unwrap();
        let e = wide.write_png(&dir.path().join("w.png")).unwrap_err();
        assert!(e.to_string().contains("300"), "{e}");
    }

    #[test]
    fn boxes_parse_and_bad_ones_name_the_entry() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.json");
        std::fs::write(&p, r#"[{"obj_id": 3, "bbox": [10, 20, 5, 6]}]"#).unwrap();
        let b = read_boxes(&p).unwrap();
        assert_eq!(
            b,
            vec![ObjectBox {
                obj_id: 3,
                bbox: [10, 20, 5, 6]
            }]
        );
        assert!(b[0].contains(10, 20) && b[0].contains(14, 25) && !b[0].contains(15, 20));
        std::fs::write(
            &p,
            r#"[{"obj_id": 3, "bbox": [1, 2, 3, 4]}, {"obj_id": 1, "bbox": [0, 0, 0, 4]}]"#,
        )
        .unwrap();
        let e = read_boxes(&p).unwrap_err().to_string();
        assert!(e.contains("[1].bbox") && e.contains("b.json"), "{e}");
        std::fs::write(&p, "{").unwrap();
        assert!(read_boxes(&p).unwrap_err().to_string().contains("b.json"));
    }

    #[test]
    fn far_depth_inside_a_mask_is_dropped_and_the_object_kept() {
        // An object 0.25 m across at 0.75-0.85 m, with background seen through it at 1.3 m
        // and 2.5 m, a pixel without depth and one outside the mask.
        let mut depth: Vec<f32> = (0..100).map(|i| 0.75 + 0.001 * i as f32).collect();
        depth.extend([1.3, 2.5, 0.0, 0.8]);
        let mut mask = vec![true; depth.len()];
        *mask.last_mut().unwrap() = false;
        depth[99] = 1.0; // 0.2 m behind the median: still within the diameter.
        let cleared = drop_far_depth(&mut mask, &depth, 0.25);
        assert_eq!(cleared, 2);
        assert!(
            mask[..100].iter().all(|&m| m),
            "an object pixel was dropped"
        );
        assert_eq!(&mask[100..], &[false, false, true, false]);
        // A tighter reach cuts into the object; none, or no valid depth, changes nothing.
        let mut tight = vec![true; 100];
        assert!(drop_far_depth(&mut tight, &depth[..100], 0.02) > 0);
        let mut same = vec![true; 4];
        assert_eq!(
            drop_far_depth(&mut same, &[0.0, f32::NAN, 0.0, -1.0], 0.25),
            0
        );
        assert_eq!(
            drop_far_depth(&mut same, &[0.7, 0.8, 5.0, 0.75], f64::NAN),
            0
        );
        assert_eq!(same, vec![true; 4]);
    }

    #[test]
    fn growth_follows_the_model_depth_from_the_mask_and_leaves_other_objects_and_gaps() {
        // Object 1 holds column 1; the model reaches columns 1-4 at 1.0 m. Measured: columns
        // 2-3 at 1.004 m (the cut-off side), column 4 at 1.3 m (the table behind), column 5
        // at 1.0 m but beyond the model, and in row 1 column 3 is object 2's.
        let mut l = map(&[".1....", ".1.2..", ".1...."]);
        let depth: Vec<f32> = (0..18)
            .map(|i| match i % 6 {
                4 => 1.3,
                2 | 3 => 1.004,
                _ => 1.0,
            })
            .collect();
        let model: Vec<f32> = (0..18)
            .map(|i| {
                if (1..=4).contains(&(i % 6)) {
                    1.0
                } else {
                    f32::INFINITY
                }
            })
            .collect();
        let added = grow_into_model(&mut l, 1, &depth, &model, 0.01);
        assert_eq!(added, 5);
        assert_eq!(l, map(&[".111..", ".112..", ".111.."]));
        // A tighter tolerance takes nothing; a missing depth is never taken.
        let mut l = map(&[".1....", ".1.2..", ".1...."]);
        assert_eq!(grow_into_model(&mut l, 1, &depth, &model, 0.001), 0);
        let mut holes = depth.clone();
        for i in [2, 8, 14] {
            holes[i] = 0.0;
        }
        let mut l = map(&[".1....", ".1.2..", ".1...."]);
        assert_eq!(grow_into_model(&mut l, 1, &holes, &model, 0.01), 0);
    }
}
