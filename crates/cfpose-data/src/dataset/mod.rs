//! Dataset readers and writers behind the one [`crate::Dataset`] view.
//!
//! [`Dataset::open`] reads a split of a BOP scenewise dataset ([`bop`], spec §1.1), of the
//! original YCB-Video layout ([`ycbv`], §1.2) or of DenseFusion's preprocessed LineMOD
//! ([`linemod`], §1.3), detecting the layout when the caller does not name it. Readers convert
//! to metres at the file boundary, check every rotation (a non-orthonormal GT rotation is an
//! error, never repaired) and name the file, line (when known) and field in every error.
//! Images are not decoded here; [`crate::imageio`] reads them on demand.

pub mod bop;
pub mod linemod;
pub mod ycbv;

use std::collections::BTreeMap;
use std::collections::BTreeSet;
use std::path::Path;
use std::str::FromStr;

use cfpose_geom::Pose;

use crate::{DataError, Dataset, DatasetFormat, FrameInfo, ObjectInfo, Result, Target};

/// Deviation `max |R^T R - I|` past which a GT rotation is more than rounded (rotations
/// written with 6-8 digits deviate by ~1e-6). Rotations between this and
/// [`ORTHONORMAL_TOLERANCE`](cfpose_geom::pose::ORTHONORMAL_TOLERANCE) (LM-O's driller, obj 8, deviates by 1.95e-3 in every frame) are
/// kept as written, never re-orthonormalised, and reported with one warning per file; past
/// the tolerance they are errors.
pub const ROUNDED_ROTATION_DEVIATION: f64 = 1e-3;

pub use bop::{BopWriteOptions, ModelBox, write_bop_split};

impl FromStr for DatasetFormat {
    type Err = String;

    /// Parses `"bop"`, `"ycbv"` (also `ycb`, `ycb-video`) or `"linemod"` (also `lm`),
    /// case-insensitive.
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "bop" => Ok(Self::Bop),
            "ycbv" | "ycb" | "ycb-video" => Ok(Self::Ycbv),
            "linemod" | "lm" => Ok(Self::Linemod),
            other => Err(format!(
                "unknown dataset format {other:?}; expected bop, ycbv or linemod"
            )),
        }
    }
}

impl Dataset {
    /// Opens split `split` of the dataset at `root`.
    ///
    /// * `format`: the layout, or `None` to detect it (see [`detect_format`]).
    /// * `split`: a BOP split folder (`"test"`, `"train_pbr"`), a YCB-Video image set
    ///   (`"test"` = `keyframe.txt`) or frame-list file path, or a LineMOD split (`"train"`,
    ///   `"test"`, `"test_every10"`); see each reader.
    /// * `targets`: a BOP19-style targets file to evaluate instead of the default (BOP: the
    ///   root's `test_targets_bop19.json` for `test*` splits; otherwise every (frame, object)
    ///   with its GT instance count). Targets whose frame is not in the split, or whose object
    ///   is unknown, are errors.
    pub fn open(
        root: &Path,
        format: Option<DatasetFormat>,
        split: &str,
        targets: Option<&Path>,
    ) -> Result<Dataset> {
        let format = match format {
            Some(f) => f,
            None => detect_format(root, split)?,
        };
        let (objects, frames) = match format {
            DatasetFormat::Bop => bop::read_bop(root, split)?,
            DatasetFormat::Ycbv => ycbv::read_ycbv(root, split)?,
            DatasetFormat::Linemod => linemod::read_linemod(root, split)?,
        };
        let targets_file = match targets {
            Some(p) => Some(p.to_path_buf()),
            None if format == DatasetFormat::Bop => bop::default_targets_file(root, split),
            None => None,
        };
        let targets = match targets_file {
            Some(path) => {
                let t = bop::read_targets(&path)?;
                check_targets(&path, &t, split, &objects, &frames)?;
                tracing::debug!(file = %path.display(), count = t.len(), "targets from file");
                t
            }
            None => default_targets(&frames),
        };
        tracing::info!(
            root = %root.display(),
            format = format.as_str(),
            split,
            frames = frames.len(),
            objects = objects.len(),
            targets = targets.len(),
            "dataset opened"
        );
        Ok(Dataset {
            root: root.to_path_buf(),
            format,
            split: split.to_string(),
            objects,
            frames,
            targets,
        })
    }
}

/// Detects the layout of `root`: BOP when a `models*/models_info.json` exists or the split
/// folder holds scenes with `scene_gt.json`/`scene_camera.json`; YCB-Video when `data/` holds
/// `*-meta.mat` files (flat or in video folders); LineMOD when `data/XX/gt.yml` exists.
pub fn detect_format(root: &Path, split: &str) -> Result<DatasetFormat> {
    if !root.is_dir() {
        return Err(DataError::UnknownFormat {
            path: root.to_path_buf(),
            reason: "not a directory".into(),
        });
    }
    if bop::looks_like_bop(root, split) {
        return Ok(DatasetFormat::Bop);
    }
    if ycbv::looks_like_ycbv(root) {
        return Ok(DatasetFormat::Ycbv);
    }
    if linemod::looks_like_linemod(root) {
        return Ok(DatasetFormat::Linemod);
    }
    Err(DataError::UnknownFormat {
        path: root.to_path_buf(),
        reason: format!(
            "looked for BOP (models*/models_info.json or {split}/SSSSSS/scene_gt.json), \
             YCB-Video (data/*-meta.mat or data/00SS/*-meta.mat) and LineMOD (data/XX/gt.yml)"
        ),
    })
}

/// Every (frame, object) present in the GT, in frame order then ascending object id, with
/// the number of GT instances of that object in the frame.
pub fn default_targets(frames: &[FrameInfo]) -> Vec<Target> {
    let mut targets = Vec::new();
    for f in frames {
        let mut counts: BTreeMap<u32, u32> = BTreeMap::new();
        for inst in &f.instances {
            *counts.entry(inst.obj_id).or_default() += 1;
        }
        targets.extend(counts.into_iter().map(|(obj_id, inst_count)| Target {
            scene_id: f.scene_id,
            im_id: f.im_id,
            obj_id,
            inst_count,
        }));
    }
    targets
}

/// Checks that every target names a frame of the split and a known object.
fn check_targets(
    path: &Path,
    targets: &[Target],
    split: &str,
    objects: &BTreeMap<u32, ObjectInfo>,
    frames: &[FrameInfo],
) -> Result<()> {
    let present: BTreeSet<(u32, u32)> = frames.iter().map(|f| (f.scene_id, f.im_id)).collect();
    for (i, t) in targets.iter().enumerate() {
        if !present.contains(&(t.scene_id, t.im_id)) {
            return Err(DataError::invalid(
                path,
                format!("[{i}]"),
                format!(
                    "target (scene_id {}, im_id {}, obj_id {}) names a frame that is not in split {split:?}",
                    t.scene_id, t.im_id, t.obj_id
                ),
            ));
        }
        if !objects.contains_key(&t.obj_id) {
            return Err(DataError::UnknownObject {
                path: path.to_path_buf(),
                line: None,
                obj_id: t.obj_id,
            });
        }
    }
    Ok(())
}

/// Warns once per file when GT rotations deviate from orthonormality by more than
/// [`ROUNDED_ROTATION_DEVIATION`] (they passed [`ORTHONORMAL_TOLERANCE`](cfpose_geom::pose::ORTHONORMAL_TOLERANCE)).
pub(crate) fn warn_loose_rotations<'p>(path: &Path, poses: impl IntoIterator<Item = &'p Pose>) {
    let (count, worst) = poses
        .into_iter()
        .map(Pose::orthonormality_error)
        .filter(|&d| d > ROUNDED_ROTATION_DEVIATION)
        .fold((0usize, 0.0_f64), |(n, w), d| (n + 1, w.max(d)));
    if count > 0 {
        tracing::warn!(
            file = %path.display(),
            count,
            max_deviation = worst,
            "GT rotations are not orthonormal to rounding precision; kept as written"
        );
    }
}

/// The numeric value of a file or folder name made only of digits (`"000002"`, `"0048"`).
pub(crate) fn numeric_name(name: &str) -> Option<u32> {
    if name.is_empty() || !name.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    name.parse().ok()
}

/// Sorted sub-folders of `dir` whose names are numbers, with their value.
pub(crate) fn numeric_subdirs(dir: &Path) -> Result<Vec<(u32, std::path::PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))? {
        let entry = entry.map_err(|e| DataError::io(dir, e))?;
        let path = entry.path();
        if !path.is_dir() {
            continue;
        }
        if let Some(n) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(numeric_name)
        {
            out.push((n, path));
        }
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_from_str() {
        assert_eq!("bop".parse::<DatasetFormat>(), Ok(DatasetFormat::Bop));
        assert_eq!("YCBV".parse::<DatasetFormat>(), Ok(DatasetFormat::Ycbv));
        assert_eq!(
            "linemod".parse::<DatasetFormat>(),
            Ok(DatasetFormat::Linemod)
        );
        let e = "coco".parse::<DatasetFormat>().unwrap_err();
        assert!(e.contains("coco"), "{e}");
    }

    #[test]
    fn unknown_layout_says_what_was_looked_for() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("data")).unwrap();
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("models_info.json") && e.contains("meta.mat") && e.contains("gt.yml"),
            "{e}"
        );
    }

    #[test]
    fn numeric_names() {
        assert_eq!(numeric_name("000002"), Some(2));
        assert_eq!(numeric_name("0048"), Some(48));
        assert_eq!(numeric_name("a1"), None);
        assert_eq!(numeric_name(""), None);
    }
}
