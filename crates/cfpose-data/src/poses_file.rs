//! `poses.json`, the file `cfpose predict` writes: per frame, the objects found with their
//! poses (model → camera, metres), the objects lost and why, and the time each stage took.
//!
//! The schema lives here, with its reader, so that tools (the Python package, scripts, tests)
//! read the file through one definition; the binary only fills it in. A round trip through
//! [`PosesFile::write`] and [`PosesFile::read`] gives the same value back.
//!
//! ```json
//! { "weights": "runs/demo/run",
//!   "units": "…",
//!   "frames": [ { "name": "000048_000001", "scene_id": 48, "im_id": 1, "rgb": "….png",
//!                 "objects": [ { "obj_id": 2, "name": "…", "R": [[…],[…],[…]],
//!                                "t_m": [x, y, z], "quaternion_wxyz": [w, x, y, z],
//!                                "confidence": 0.8, "refine_iterations": 2,
//!                                "unrefined": { "R": …, "t_m": …, "quaternion_wxyz": … },
//!                                "icp_accepted": true } ],
//!                 "lost": [ { "obj_id": 5, "reason": "…" } ],
//!                 "timings_ms": { "segmentation": null, "sampling": 1.2, "estimator": 20.5,
//!                                 "refiner": 9.1, "icp": 0.4, "total": 31.4 } } ] }
//! ```
//!
//! `icp_accepted` is written only when the depth ICP ran; a file without it, or without
//! `timings_ms.icp` (written before ICP existed), reads as ICP not run.

use std::path::{Path, PathBuf};

use cfpose_geom::Pose;
use serde::{Deserialize, Serialize};

use crate::io::write_atomic;
use crate::{DataError, Result};

/// The file name `cfpose predict` writes into its output folder.
pub const POSES_JSON: &str = "poses.json";

/// The `units` string of a file this version writes.
pub const POSES_UNITS: &str = "R row-major, model -> camera; t_m metres; timings_ms \
                               milliseconds (null: the stage did not run)";

/// How far from orthonormal a rotation read back may be (the file holds 17 significant digits,
/// so a written rotation comes back far closer than this).
const ROTATION_TOLERANCE: f64 = 1e-6;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PosesFile {
    /// The weights folder the poses came from.
    pub weights: PathBuf,
    /// What the numbers mean ([`POSES_UNITS`]).
    pub units: String,
    pub frames: Vec<FrameRecord>,
}

/// One frame's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// A name for the frame (`SSSSSS_IIIIII` in a dataset, the file stem otherwise).
    pub name: String,
    pub scene_id: u32,
    pub im_id: u32,
    /// The colour image it was read from.
    pub rgb: PathBuf,
    pub objects: Vec<ObjectRecord>,
    pub lost: Vec<LostRecord>,
    pub timings_ms: StageTimesMs,
}

/// One object's pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectRecord {
    pub obj_id: u32,
    pub name: String,
    /// The final pose (refined when the refiner ran).
    #[serde(flatten)]
    pub pose: PoseRecord,
    /// The estimator's confidence of the chosen hypothesis.
    pub confidence: f64,
    pub refine_iterations: usize,
    /// The estimator's pose before refinement.
    pub unrefined: PoseRecord,
    /// Whether the depth ICP after the networks took its result (`false`: it ran and kept the
    /// network's pose); absent when ICP did not run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icp_accepted: Option<bool>,
    /// Whether a turn hypothesis replaced the networks' pose (`--turns`); absent when they
    /// were not tried.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turned: Option<bool>,
    /// How well the final pose explains the object's depth and colours: the share of its
    /// masked depth points within 1 cm of the model times one plus the colour correlation (0
    /// to 2; the ranking score of `results.csv`); absent when neither ICP nor turns ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<f64>,
}

/// A pose, model → camera, in three spellings: the rotation row-major, the translation in
/// metres and the rotation again as a unit quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    #[serde(rename = "R")]
    pub r: [[f64; 3]; 3],
    pub t_m: [f64; 3],
    pub quaternion_wxyz: [f64; 4],
}

impl From<&Pose> for PoseRecord {
    fn from(p: &Pose) -> Self {
        let m = p.r_row_major();
        Self {
            r: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
            t_m: p.t_array(),
            quaternion_wxyz: p.quaternion_wxyz(),
        }
    }
}

impl PoseRecord {
    /// The pose, checking that `R` is a rotation (the quaternion is redundant and not read).
    pub fn to_pose(&self) -> std::result::Result<Pose, cfpose_geom::GeomError> {
        let r = self.r.concat();
        let mut rm = [0.0; 9];
        rm.copy_from_slice(&r);
        Pose::from_row_major(&rm, self.t_m, ROTATION_TOLERANCE)
    }
}

/// An object of the frame that got no pose, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LostRecord {
    pub obj_id: u32,
    pub reason: String,
}

/// Wall time of the frame's stages in milliseconds; `None` (JSON `null`) for a stage that did
/// not run (segmentation when masks were given, the refiner with `--refine 0`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StageTimesMs {
    pub segmentation: Option<f64>,
    /// Crops, pixel choice and back-projection.
    pub sampling: Option<f64>,
    pub estimator: Option<f64>,
    pub refiner: Option<f64>,
    /// The depth ICP after the networks.
    #[serde(default)]
    pub icp: Option<f64>,
    pub total: f64,
}

impl StageTimesMs {
    /// From stage times in seconds, where a stage that did not run took no time (0, or the
    /// -0.0 a difference of equal clocks can give).
    pub fn from_seconds(
        segmentation_s: f64,
        sampling_s: f64,
        estimator_s: f64,
        refiner_s: f64,
        icp_s: f64,
        total_s: f64,
    ) -> Self {
        let ran = |s: f64| (s > 0.0).then_some(s * MS_PER_S);
        Self {
            segmentation: ran(segmentation_s),
            sampling: ran(sampling_s),
            estimator: ran(estimator_s),
            refiner: ran(refiner_s),
            icp: ran(icp_s),
            total: total_s.max(0.0) * MS_PER_S,
        }
    }
}

const MS_PER_S: f64 = 1000.0;

impl PosesFile {
    /// Reads and checks a `poses.json`: a field of the wrong type names its path and line, a
    /// rotation that is not one names the frame and object.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        let file: PosesFile = serde_json::from_str(&text).map_err(|e| DataError::Parse {
            path: path.to_path_buf(),
            line: Some(e.line()),
            field: "poses.json".into(),
            reason: e.to_string(),
        })?;
        for (fi, f) in file.frames.iter().enumerate() {
            for (oi, o) in f.objects.iter().enumerate() {
                for (what, p) in [("", &o.pose), ("unrefined.", &o.unrefined)] {
                    p.to_pose().map_err(|source| DataError::Geometry {
                        path: path.to_path_buf(),
                        line: None,
                        field: format!("frames[{fi}].objects[{oi}].{what}R"),
                        source,
                    })?;
                }
            }
        }
        Ok(file)
    }

    /// Writes the file atomically (pretty-printed JSON).
    pub fn write(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self).map_err(|e| DataError::Invalid {
            path: path.to_path_buf(),
            field: "poses.json".into(),
            reason: e.to_string(),
        })?;
        write_atomic(path, json.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn pose(angle: f64, t: [f64; 3]) -> Pose {
        let (s, c) = angle.sin_cos();
        Pose::from_row_major(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0], t, 1e-12).unwrap()
    }

    fn sample() -> PosesFile {
        PosesFile {
            weights: "runs/demo/run".into(),
            units: POSES_UNITS.into(),
            frames: vec![FrameRecord {
                name: "000001_000002".into(),
                scene_id: 1,
                im_id: 2,
                rgb: "data/test/000001/rgb/000002.png".into(),
                objects: vec![ObjectRecord {
                    obj_id: 3,
                    name: "mug".into(),
                    pose: (&pose(0.3, [0.01, -0.02, 0.7])).into(),
                    confidence: 0.25,
                    refine_iterations: 2,
                    unrefined: (&pose(0.31, [0.011, -0.02, 0.71])).into(),
                    icp_accepted: Some(true),
                    turned: Some(false),
                    fit: Some(1.42),
                }],
                lost: vec![LostRecord {
                    obj_id: 5,
                    reason: "the mask has no depth".into(),
                }],
                timings_ms: StageTimesMs::from_seconds(0.0, 0.001, 0.02, -0.0, 0.0004, 0.0214),
            }],
        }
    }

    #[test]
    fn round_trip_pins_the_schema() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(POSES_JSON);
        let file = sample();
        file.write(&path).unwrap();
        assert_eq!(PosesFile::read(&path).unwrap(), file);
        // The keys a reader of the JSON relies on.
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let f = &v["frames"][0];
        let o = &f["objects"][0];
        for key in [
            "obj_id",
            "name",
            "R",
            "t_m",
            "quaternion_wxyz",
            "confidence",
            "refine_iterations",
            "unrefined",
            "icp_accepted",
        ] {
            assert!(o.get(key).is_some(), "object key {key}");
        }
        assert_eq!(o["t_m"][2], 0.7);
        assert_eq!(f["lost"][0]["obj_id"], 5);
        let t = &f["timings_ms"];
        assert!(t["segmentation"].is_null() && t["refiner"].is_null());
        assert!((t["estimator"].as_f64().unwrap() - 20.0).abs() < 1e-9);
        assert!((t["icp"].as_f64().unwrap() - 0.4).abs() < 1e-9);
        assert!((t["total"].as_f64().unwrap() - 21.4).abs() < 1e-9);
        // Without ICP the key is left out, and a file of before ICP still reads.
        let mut plain = sample();
        plain.frames[0].objects[0].icp_accepted = None;
        plain.frames[0].timings_ms.icp = None;
        plain.write(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains("icp_accepted"), "{text}");
        let old = text.replace("\"icp\": null,", "");
        assert!(!old.contains("\"icp\""), "{old}");
        std::fs::write(&path, old).unwrap();
        assert_eq!(PosesFile::read(&path).unwrap(), plain);
    }

    #[test]
    fn bad_files_name_the_file_and_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(POSES_JSON);
        let mut file = sample();
        file.frames[0].objects[0].unrefined.r[0][0] = 2.0;
        file.write(&path).unwrap();
        let e = PosesFile::read(&path).unwrap_err().to_string();
        assert!(
            e.contains("poses.json") && e.contains("frames[0].objects[0].unrefined.R"),
            "{e}"
        );
        std::fs::write(
            &path,
            r#"{"weights": "w", "units": "u", "frames": [{"name": 3}]}"#,
        )
        .unwrap();
        let e = PosesFile::read(&path).unwrap_err().to_string();
        assert!(e.contains("poses.json") && e.contains("line 1"), "{e}");
    }
}
