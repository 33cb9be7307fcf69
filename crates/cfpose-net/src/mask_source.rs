//! Where a frame's object masks come from (`--masks` of `cfpose infer`, `predict` and
//! `bench`), and the instance masks each source gives for a frame.
//!
//! * `gt`: the dataset's own masks (BOP `mask_visib`, else `mask`; YCB-Video label images);
//! * `seg`: the segmentation network;
//! * a label PNG (pixel = object id) for a single frame, or a folder of them laid out as
//!   [`label_path`] says (what `cfpose eval-seg --save-labels` writes);
//! * a boxes JSON (`[{"obj_id": N, "bbox": [x, y, w, h]}]`), segmented inside each box by the
//!   network.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use cfpose_data::masks::{InstanceMask, InstanceSplit, LabelMap, read_boxes};
use cfpose_data::{FrameInfo, RgbdFrame};

use crate::infer::{Estimator, MaskInput};
use crate::{NetError, Result};

/// A mask source.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MaskSource {
    /// The dataset's ground-truth masks.
    Gt,
    /// The segmentation network (the estimator's segmenter).
    Segment,
    /// One label PNG, pixel value = object id.
    LabelPng(PathBuf),
    /// A folder of label PNGs, one per frame ([`label_path`], or `NAME.png` for plain pairs).
    LabelDir(PathBuf),
    /// A boxes JSON, segmented inside each box by the network.
    Boxes(PathBuf),
}

/// The label PNG of frame (`scene_id`, `im_id`) in a label folder: `DIR/SSSSSS/IIIIII.png`.
pub use cfpose_data::masks::label_png_path as label_path;

fn masks_error(reason: String) -> NetError {
    NetError::Input {
        what: "masks".into(),
        reason,
    }
}

impl FromStr for MaskSource {
    type Err = NetError;

    /// `gt`, `seg`, a folder (label PNGs), a `.json` file (boxes) or another file (a label
    /// PNG); a path that does not exist is an error.
    fn from_str(s: &str) -> Result<Self> {
        let p = PathBuf::from(s);
        Ok(match s {
            "gt" => Self::Gt,
            "seg" => Self::Segment,
            _ if p.is_dir() => Self::LabelDir(p),
            _ if !p.is_file() => {
                return Err(masks_error(format!(
                    "{s}: no such file (expected seg, gt, a label PNG, a folder of them, or a \
                     boxes JSON)"
                )));
            }
            _ if s.ends_with(".json") => Self::Boxes(p),
            _ => Self::LabelPng(p),
        })
    }
}

impl fmt::Display for MaskSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Gt => f.write_str("gt"),
            Self::Segment => f.write_str("seg"),
            Self::LabelPng(p) | Self::LabelDir(p) | Self::Boxes(p) => {
                write!(f, "{}", p.display())
            }
        }
    }
}

/// The frame a source gives masks for: its ids, its overlay name (the `NAME.png` a label
/// folder of plain pairs holds) and, for a dataset frame, its annotations.
#[derive(Debug, Clone, Copy)]
pub struct FrameRef<'a> {
    pub scene_id: u32,
    pub im_id: u32,
    pub name: &'a str,
    pub info: Option<&'a FrameInfo>,
}

impl MaskSource {
    /// Whether the source needs the estimator's segmentation network.
    pub fn needs_segmenter(&self) -> bool {
        matches!(self, Self::Segment | Self::Boxes(_))
    }

    /// Checks that the source fits the frames: `gt` and a label folder need a folder of
    /// frames (`frames_from_folder`), a single frame has no GT and one label image.
    pub fn check_frames(&self, frames_from_folder: bool) -> Result<()> {
        match self {
            Self::Gt if !frames_from_folder => Err(masks_error(
                "gt needs --frames with a dataset (a single frame has no GT)".into(),
            )),
            Self::LabelDir(p) if !frames_from_folder => Err(masks_error(format!(
                "{}: a folder of label PNGs needs --frames",
                p.display()
            ))),
            _ => Ok(()),
        }
    }

    /// What [`crate::infer::infer_dataset`] takes: `gt` or a label folder (it runs over the
    /// dataset's GT instances, so the other sources do not apply).
    pub fn dataset_input(&self) -> Result<MaskInput> {
        match self {
            Self::Gt => Ok(MaskInput::Gt),
            Self::LabelDir(dir) => Ok(MaskInput::LabelDir(dir.clone())),
            other => Err(masks_error(format!(
                "{other}: a dataset run takes gt or a folder of label PNGs"
            ))),
        }
    }

    /// The instance masks of `frame` (image `at`), or `None` for [`MaskSource::Segment`] (the
    /// estimator segments the frame itself). A label image becomes instances as `split` says
    /// (by default one per object id); instances under `min_pixels` pixels are dropped, and a
    /// label image that yields none is a warning naming the file and the reason.
    pub fn instances(
        &self,
        est: &Estimator,
        frame: &RgbdFrame,
        at: FrameRef<'_>,
        split: InstanceSplit,
        min_pixels: usize,
    ) -> Result<Option<Vec<InstanceMask>>> {
        let size = Some((frame.width(), frame.height()));
        let from_label = |p: &Path| -> Result<Vec<InstanceMask>> {
            let found = LabelMap::read_png(p, size)?.split_instances(split, min_pixels, Some(p));
            if let Some(why) = &found.empty_reason {
                tracing::warn!(frame = at.name, "no object instance: {why}");
            }
            Ok(found.masks)
        };
        Ok(match self {
            Self::Segment => None,
            Self::LabelPng(p) => Some(from_label(p)?),
            Self::LabelDir(dir) => Some(from_label(&find_label(dir, at)?)?),
            Self::Boxes(p) => Some(est.segment_boxes(frame, &read_boxes(p)?)?),
            Self::Gt => {
                let Some(info) = at.info else {
                    return Err(masks_error(format!(
                        "gt needs a dataset frame ({} has no annotations)",
                        at.name
                    )));
                };
                Some(gt_masks(info, size)?)
            }
        })
    }
}

/// The label PNG of `at` in `dir`: [`label_path`], else `NAME.png`.
pub fn find_label(dir: &Path, at: FrameRef<'_>) -> Result<PathBuf> {
    let candidates = [
        label_path(dir, at.scene_id, at.im_id),
        dir.join(format!("{}.png", at.name)),
    ];
    match candidates.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => Err(masks_error(format!(
            "no label image for {} in {} (looked for {})",
            at.name,
            dir.display(),
            candidates
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

/// A dataset frame's own masks: BOP `mask_visib` (else `mask`) per instance, or the
/// YCB-Video label image split by GT object.
pub fn gt_masks(info: &FrameInfo, size: Option<(u32, u32)>) -> Result<Vec<InstanceMask>> {
    let mut out = Vec::new();
    let label = info
        .label_path
        .as_deref()
        .map(|p| LabelMap::read_png(p, size))
        .transpose()?;
    for inst in &info.instances {
        if let Some(p) = inst.mask_visib_path.as_ref().or(inst.mask_path.as_ref()) {
            out.push(InstanceMask::read_png(p, inst.obj_id, size)?);
        } else if let Some(l) = &label {
            let mask = l.labels.iter().map(|&v| v == inst.obj_id).collect();
            out.push(InstanceMask::new(inst.obj_id, l.width, l.height, mask)?);
        } else {
            return Err(masks_error(format!(
                "{}: instance {} (object {}) has no mask file and the frame no label image",
                info.rgb_path.display(),
                inst.gt_index,
                inst.obj_id
            )));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse_by_name_and_kind() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("l.png");
        let json = dir.path().join("b.json");
        std::fs::write(&png, b"x").unwrap();
        std::fs::write(&json, b"[]").unwrap();
        let parse = |p: &Path| p.to_str().unwrap().parse::<MaskSource>().unwrap();
        assert_eq!("seg".parse::<MaskSource>().unwrap(), MaskSource::Segment);
        assert_eq!("gt".parse::<MaskSource>().unwrap(), MaskSource::Gt);
        assert_eq!(parse(&png), MaskSource::LabelPng(png.clone()));
        assert_eq!(parse(&json), MaskSource::Boxes(json.clone()));
        assert_eq!(parse(dir.path()), MaskSource::LabelDir(dir.path().into()));
        let e = "nope.png".parse::<MaskSource>().unwrap_err().to_string();
        assert!(e.contains("nope.png"), "{e}");
    }

    #[test]
    fn single_frames_take_no_gt_and_no_label_folder() {
        let dir = tempfile::tempdir().unwrap();
        assert!(MaskSource::Gt.check_frames(false).is_err());
        assert!(MaskSource::Gt.check_frames(true).is_ok());
        let d = MaskSource::LabelDir(dir.path().into());
        assert!(d.check_frames(false).is_err() && d.check_frames(true).is_ok());
        assert!(MaskSource::Segment.check_frames(false).is_ok());
        assert!(MaskSource::Segment.dataset_input().is_err());
        assert_eq!(MaskSource::Gt.dataset_input().unwrap(), MaskInput::Gt);
    }

    #[test]
    fn label_folders_are_scene_then_image() {
        let p = label_path(Path::new("labels"), 3, 12);
        assert_eq!(p, Path::new("labels/000003/000012.png"));
    }
}
