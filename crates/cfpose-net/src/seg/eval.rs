//! Scoring label maps against the ground truth: a confusion matrix over object ids, per-class
//! IoU, mIoU, pixel accuracy, and the report `cfpose eval-seg` writes.
//!
//! IoU of a class = |GT ∩ predicted| / |GT ∪ predicted| over all pixels of all frames (one
//! matrix for the whole split, as PASCAL VOC and SegNet's evaluation count). **mIoU** is the
//! mean IoU over the *object* classes that have at least one GT pixel in the split: the
//! background is listed but left out of the mean (it would dominate every score of these
//! mostly-empty frames), and a class the network predicts but the split never shows has no IoU
//! to average. An object in the GT that the network has no class for counts with IoU 0.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cfpose_data::masks::{BACKGROUND, LabelMap};
use cfpose_data::sample::FrameImages;
use cfpose_data::{Dataset, FrameInfo};
use serde::{Deserialize, Serialize};

use super::card::BACKGROUND_NAME;
use super::data::gt_label_map;
use super::segmenter::Segmenter;
use crate::{NetError, Result};

/// The report's JSON file.
pub const SEG_REPORT_JSON: &str = "seg_report.json";
/// The report's Markdown table.
pub const SEG_REPORT_MD: &str = "seg_report.md";

/// Pixel counts of (GT id, predicted id) pairs.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Confusion {
    /// The object ids of the rows and columns, in first-seen order (the model's first).
    ids: Vec<u32>,
    index: HashMap<u32, usize>,
    /// `counts[gt][pred]`, square, `ids.len()` on a side.
    counts: Vec<Vec<u64>>,
}

impl Confusion {
    /// An empty matrix whose first rows are `ids` (the model's classes, background first).
    pub fn new(ids: &[u32]) -> Self {
        let mut c = Self::default();
        for &id in ids {
            c.slot(id);
        }
        c
    }

    fn slot(&mut self, id: u32) -> usize {
        if let Some(&i) = self.index.get(&id) {
            return i;
        }
        let i = self.ids.len();
        self.ids.push(id);
        self.index.insert(id, i);
        for row in &mut self.counts {
            row.push(0);
        }
        self.counts.push(vec![0; i + 1]);
        i
    }

    /// Adds one frame. The maps must have the same size.
    pub fn add(&mut self, gt: &LabelMap, pred: &LabelMap) -> Result<()> {
        if (gt.width, gt.height) != (pred.width, pred.height) {
            return Err(NetError::Input {
                what: "label maps".into(),
                reason: format!(
                    "ground truth {}x{}, prediction {}x{}",
                    gt.width, gt.height, pred.width, pred.height
                ),
            });
        }
        let mut last = (u32::MAX, u32::MAX, 0usize, 0usize);
        for (&g, &p) in gt.labels.iter().zip(&pred.labels) {
            if (g, p) != (last.0, last.1) {
                let (gi, pi) = (self.slot(g), self.slot(p));
                last = (g, p, gi, pi);
            }
            self.counts[last.2][last.3] += 1;
        }
        Ok(())
    }

    /// The ids seen (rows and columns), in order.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// (GT pixels, predicted pixels, pixels in both) of `id`.
    pub fn counts(&self, id: u32) -> (u64, u64, u64) {
        let Some(&i) = self.index.get(&id) else {
            return (0, 0, 0);
        };
        let gt = self.counts[i].iter().sum();
        let pred = self.counts.iter().map(|r| r[i]).sum();
        (gt, pred, self.counts[i][i])
    }

    /// IoU of `id`; `None` when it is neither in the GT nor predicted.
    pub fn iou(&self, id: u32) -> Option<f64> {
        let (gt, pred, both) = self.counts(id);
        let union = gt + pred - both;
        (union > 0).then(|| both as f64 / union as f64)
    }

    /// Mean IoU over the object ids (not the background) with GT pixels, and how many
    /// there are; `None` when the GT holds no object.
    pub fn miou(&self) -> (Option<f64>, usize) {
        let ious: Vec<f64> = self
            .ids
            .iter()
            .filter(|&&id| id != BACKGROUND && self.counts(id).0 > 0)
            .filter_map(|&id| self.iou(id))
            .collect();
        let n = ious.len();
        ((n > 0).then(|| ious.iter().sum::<f64>() / n as f64), n)
    }

    /// Share of pixels whose predicted id equals the GT's (0 without pixels).
    pub fn pixel_accuracy(&self) -> f64 {
        let total: u64 = self.counts.iter().flatten().sum();
        let right: u64 = (0..self.ids.len()).map(|i| self.counts[i][i]).sum();
        if total == 0 {
            0.0
        } else {
            right as f64 / total as f64
        }
    }
}

/// One class of a [`SegReport`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassIou {
    /// The dataset's object id (0 = background).
    pub obj_id: u32,
    pub name: String,
    /// Whether the network has a class for it.
    pub in_model: bool,
    pub gt_pixels: u64,
    pub predicted_pixels: u64,
    /// Pixels both in the GT and predicted.
    pub intersection: u64,
    /// `None` when neither in the GT nor predicted.
    pub iou: Option<f64>,
}

/// What `cfpose eval-seg` reports. IoUs and accuracies are fractions in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegReport {
    /// Where the weights came from (`seg.toml`'s `source`).
    pub weights: String,
    pub dataset: PathBuf,
    pub split: String,
    pub frames: usize,
    /// Background first, then the model's objects, then GT objects the model lacks.
    pub classes: Vec<ClassIou>,
    /// Mean IoU over the object classes present in the GT (see the module docs).
    pub miou: Option<f64>,
    /// How many classes `miou` averages.
    pub miou_classes: usize,
    pub pixel_accuracy: f64,
    /// Mean milliseconds of [`Segmenter::segment`] per frame (network, argmax and the depth
    /// clean-up; image reading excluded).
    pub ms_per_frame: f64,
    /// Whether the labels were cleaned with the depth ([`Segmenter::depth_refine`]).
    #[serde(default)]
    pub depth_refined: bool,
    /// With a step after the network ([`evaluate_frames_with`]): the mIoU of the network's
    /// own labels, before the step (`miou` is after it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network_miou: Option<f64>,
}

/// The files [`SegReport::write`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SegReportPaths {
    pub json: PathBuf,
    pub markdown: PathBuf,
}

impl SegReport {
    /// The report of a filled confusion matrix; names come from `names` (object id → name),
    /// else `obj_NNNNNN`.
    pub fn from_confusion(
        confusion: &Confusion,
        names: &dyn Fn(u32) -> Option<String>,
        in_model: &dyn Fn(u32) -> bool,
    ) -> Self {
        let classes = confusion
            .ids()
            .iter()
            .map(|&id| {
                let (gt, pred, both) = confusion.counts(id);
                ClassIou {
                    obj_id: id,
                    name: names(id).unwrap_or_else(|| {
                        if id == BACKGROUND {
                            BACKGROUND_NAME.into()
                        } else {
                            format!("obj_{id:06}")
                        }
                    }),
                    in_model: in_model(id),
                    gt_pixels: gt,
                    predicted_pixels: pred,
                    intersection: both,
                    iou: confusion.iou(id),
                }
            })
            .collect();
        let (miou, miou_classes) = confusion.miou();
        Self {
            weights: String::new(),
            dataset: PathBuf::new(),
            split: String::new(),
            frames: 0,
            classes,
            miou,
            miou_classes,
            pixel_accuracy: confusion.pixel_accuracy(),
            ms_per_frame: 0.0,
            depth_refined: false,
            network_miou: None,
        }
    }

    /// The background's IoU.
    pub fn background_iou(&self) -> Option<f64> {
        self.classes
            .iter()
            .find(|c| c.obj_id == BACKGROUND)
            .and_then(|c| c.iou)
    }

    /// A Markdown summary and per-class table (IoU in percent).
    pub fn to_markdown(&self) -> String {
        let pct = |v: Option<f64>| v.map_or_else(|| "–".into(), |x| format!("{:.1}", x * 100.0));
        let mut s = format!(
            "# Segmentation: {} split `{}`\n\nWeights: {}{}\n\n{} frames, {:.1} ms per frame.\n\n\
             **mIoU {} %** (mean over the {} object classes present in the ground truth, \
             background excluded); pixel accuracy {:.1} %.\n\n\
             | obj_id | class | GT pixels | predicted pixels | IoU (%) |\n\
             | ---: | --- | ---: | ---: | ---: |\n",
            self.dataset.display(),
            self.split,
            self.weights,
            if self.depth_refined {
                " (labels cleaned with the depth)"
            } else {
                " (the network's labels, no depth clean-up)"
            },
            self.frames,
            self.ms_per_frame,
            pct(self.miou),
            self.miou_classes,
            self.pixel_accuracy * 100.0
        );
        for c in &self.classes {
            let note = if c.in_model { "" } else { " (not in model)" };
            s += &format!(
                "| {} | {}{note} | {} | {} | {} |\n",
                c.obj_id,
                c.name,
                c.gt_pixels,
                c.predicted_pixels,
                pct(c.iou)
            );
        }
        s
    }

    /// Writes `seg_report.json` and `seg_report.md` into `dir` (created), each atomically.
    pub fn write(&self, dir: &Path) -> Result<SegReportPaths> {
        std::fs::create_dir_all(dir).map_err(|source| NetError::CheckpointIo {
            path: dir.to_path_buf(),
            source,
        })?;
        let paths = SegReportPaths {
            json: dir.join(SEG_REPORT_JSON),
            markdown: dir.join(SEG_REPORT_MD),
        };
        let json = serde_json::to_string_pretty(self).map_err(|source| NetError::Json {
            path: paths.json.clone(),
            source,
        })?;
        cfpose_data::io::write_atomic(&paths.json, json.as_bytes())?;
        cfpose_data::io::write_atomic(&paths.markdown, self.to_markdown().as_bytes())?;
        Ok(paths)
    }
}

/// Segments every frame of `dataset` and scores it against the GT labels
/// ([`super::gt_label_map`]).
pub fn evaluate(seg: &Segmenter, dataset: &Dataset) -> Result<SegReport> {
    let all: Vec<usize> = (0..dataset.frames.len()).collect();
    evaluate_frames(seg, dataset, &all, &mut |_, _| Ok(()))
}

/// [`evaluate`] over the frames `frames` (indices into `dataset.frames`), handing each
/// frame's predicted label map to `on_frame` (to save it, or to count progress); an error
/// from `on_frame` stops the evaluation.
pub fn evaluate_frames(
    seg: &Segmenter,
    dataset: &Dataset,
    frames: &[usize],
    on_frame: &mut dyn FnMut(&FrameInfo, &LabelMap) -> Result<()>,
) -> Result<SegReport> {
    evaluate_frames_with(seg, dataset, frames, None, on_frame)
}

/// A step after the network on each frame's label map, given the segment classifier's
/// runner-up map when it has one ([`Segmenter::segment_ranked`]); its time counts as
/// segmentation: e.g. [`crate::Estimator::check_segments`].
pub type LabelPost<'a> =
    dyn Fn(&FrameInfo, &FrameImages, LabelMap, Option<&LabelMap>) -> Result<LabelMap> + 'a;

/// [`evaluate_frames`] with `post` applied to each predicted map before it is scored and
/// handed on; the network's own maps are scored too ([`SegReport::network_miou`]).
pub fn evaluate_frames_with(
    seg: &Segmenter,
    dataset: &Dataset,
    frames: &[usize],
    post: Option<&LabelPost<'_>>,
    on_frame: &mut dyn FnMut(&FrameInfo, &LabelMap) -> Result<()>,
) -> Result<SegReport> {
    let mut confusion = Confusion::new(&seg.card.obj_ids());
    let mut network = post.map(|_| Confusion::new(&seg.card.obj_ids()));
    let mut seconds = 0.0;
    for &i in frames {
        let frame = dataset.frames.get(i).ok_or_else(|| NetError::Input {
            what: "frames".into(),
            reason: format!("index {i} of a split with {} frames", dataset.frames.len()),
        })?;
        let images = FrameImages::load(frame)?;
        let gt = gt_label_map(frame)?;
        let t0 = Instant::now();
        let (mut pred, runner_up) = match post {
            Some(_) => seg.segment_ranked(&images)?,
            None => (seg.segment(&images)?, None),
        };
        if let (Some(post), Some(network)) = (post, network.as_mut()) {
            network.add(&gt, &pred)?;
            pred = post(frame, &images, pred, runner_up.as_ref())?;
        }
        seconds += t0.elapsed().as_secs_f64();
        confusion.add(&gt, &pred)?;
        on_frame(frame, &pred)?;
    }
    let names = |id: u32| {
        seg.card
            .class_index(id)
            .map(|c| seg.card.classes[c].name.clone())
            .or_else(|| dataset.objects.get(&id).map(|o| o.name.clone()))
    };
    let in_model = |id: u32| seg.card.class_index(id).is_some();
    let mut report = SegReport::from_confusion(&confusion, &names, &in_model);
    report.weights = seg.card.source.clone();
    report.dataset = dataset.root.clone();
    report.split = dataset.split.clone();
    report.frames = frames.len();
    report.ms_per_frame = 1e3 * seconds / frames.len().max(1) as f64;
    report.network_miou = network.and_then(|c| c.miou().0);
    report.depth_refined = seg.depth_refine.is_some();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(rows: &[&str]) -> LabelMap {
        let labels = rows
            .iter()
            .flat_map(|r| {
                r.bytes()
                    .map(|b| if b == b'.' { 0 } else { u32::from(b - b'0') })
            })
            .collect();
        LabelMap::new(rows[0].len() as u32, rows.len() as u32, labels).unwrap()
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn iou_miou_and_accuracy_of_hand_made_maps() {
        let gt = map(&["11..", "11..", "..22", "...."]);
        let pred = map(&["1...", "11..", ".222", "...."]);
        let mut c = Confusion::new(&[0, 1, 2]);
        c.add(&gt, &pred).unwrap();
        // Object 1: 4 GT, 3 predicted, 3 shared → 3/4. Object 2: 2 GT, 3 predicted,
        // 2 shared → 2/3. Background: 10 GT, 10 predicted, 9 shared → 9/11.
        assert_eq!(c.counts(1), (4, 3, 3));
        assert!(close(c.iou(1), 0.75));
        assert!(close(c.iou(2), 2.0 / 3.0));
        assert!(close(c.iou(0), 9.0 / 11.0));
        let (m, n) = c.miou();
        assert_eq!(n, 2);
        assert!(close(m, (0.75 + 2.0 / 3.0) / 2.0), "{m:?}");
        assert!((c.pixel_accuracy() - 14.0 / 16.0).abs() < 1e-12);

        // A second frame: object 3 (not in the model) in the GT, object 2 predicted where
        // the GT has none. Object 3 enters the mean with IoU 0; object 1 has no GT pixel
        // there and keeps its counts.
        let gt2 = map(&["33", ".."]);
        let pred2 = map(&["..", ".2"]);
        c.add(&gt2, &pred2).unwrap();
        assert_eq!(c.ids(), [0, 1, 2, 3]);
        assert!(close(c.iou(3), 0.0));
        assert!(close(c.iou(2), 2.0 / 4.0));
        let (m, n) = c.miou();
        assert_eq!(n, 3);
        assert!(close(m, (0.75 + 0.5 + 0.0) / 3.0), "{m:?}");
        assert!((c.pixel_accuracy() - (14.0 + 1.0) / 20.0).abs() < 1e-12);
        assert!(c.add(&gt, &gt2).is_err(), "sizes differ");

        // Predicted but never in the GT: an IoU of 0, outside the mean.
        let mut c = Confusion::new(&[0, 1, 2]);
        c.add(&map(&["1."]), &map(&["12"])).unwrap();
        assert!(close(c.iou(2), 0.0));
        assert_eq!(c.miou(), (Some(1.0), 1));
        assert_eq!(c.iou(7), None);
        // All background: no object to average.
        let mut c = Confusion::new(&[0, 1]);
        c.add(&map(&[".."]), &map(&[".."])).unwrap();
        assert_eq!(c.miou(), (None, 0));
        assert!((c.pixel_accuracy() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reports_round_trip_and_name_their_classes() {
        let mut c = Confusion::new(&[0, 1]);
        c.add(&map(&["1.3"]), &map(&["11."])).unwrap();
        let names = |id: u32| (id == 1).then(|| "mug".to_string());
        let r = SegReport::from_confusion(&c, &names, &|id| id < 2);
        let row = |id: u32| r.classes.iter().find(|k| k.obj_id == id).unwrap();
        assert_eq!(row(0).name, "background");
        assert_eq!(row(1).name, "mug");
        assert_eq!(row(3).name, "obj_000003");
        assert!(!row(3).in_model);
        assert!(close(r.miou, 0.25), "object 1: 1/2, object 3: 0");
        assert!(close(r.background_iou(), 0.0));
        let dir = tempfile::tempdir().unwrap();
        let p = r.write(dir.path()).unwrap();
        let back: SegReport =
            serde_json::from_str(&std::fs::read_to_string(&p.json).unwrap()).unwrap();
        assert_eq!(back, r);
        let md = std::fs::read_to_string(&p.markdown).unwrap();
        assert!(md.contains("mIoU 25.0 %") && md.contains("| 3 | obj_000003 (not in model)"));
    }
}
