//! DenseFusion's preprocessed LineMOD (`Linemod_preprocessed`, spec §1.3):
//! `root/data/XX/{rgb,depth,mask}/NNNN.png`, `gt.yml`, `train.txt`/`test.txt`,
//! `root/models/obj_XX.ply` (mm) and `root/models/models_info.yml`.
//!
//! As DenseFusion's `datasets/linemod/dataset.py` does: the 13 objects of its table, one data
//! folder per object, the GT entry with `obj_id == 2` in folder 02 (whose `gt.yml` lists every
//! LM-O object) and entry 0 elsewhere, the hard-coded intrinsics and depth in mm. `info.yml`
//! is not read (DenseFusion ignores it too). Scene id = folder number, image id = frame number.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cfpose_geom::pose::ORTHONORMAL_TOLERANCE;
use cfpose_geom::{Intrinsics, Pose, Symmetries, Vec3};
use serde::Deserialize;

use crate::dataset::bop::ModelBox;
use crate::mesh::LengthUnit;
use crate::{DataError, FrameInfo, GtInstance, MM_PER_M, ObjectInfo, Result, imageio, io};

/// The objects DenseFusion evaluates (bowl 3 and cup 7 are left out).
pub const LINEMOD_OBJ_IDS: [u32; 13] = [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15];

/// Names of LineMOD objects 1..=15 (index = id - 1).
pub const LINEMOD_NAMES: [&str; 15] = [
    "ape",
    "benchvise",
    "bowl",
    "camera",
    "can",
    "cat",
    "cup",
    "driller",
    "duck",
    "eggbox",
    "glue",
    "holepuncher",
    "iron",
    "lamp",
    "phone",
];

/// Objects evaluated with ADD-S by DenseFusion: eggbox and glue. Keyed by object id; the
/// reference code lists them by 0-based network index (position in [`LINEMOD_OBJ_IDS`]),
/// `[7, 8]` (`reference_spec.md` §12.1).
pub const LINEMOD_SYMMETRIC_OBJ_IDS: [u32; 2] = [10, 11];

/// Model diameters in millimetres as `models_info.yml` gives them (`reference_spec.md`
/// §13.3), in network order: `LINEMOD_DIAMETERS_MM[k]` is the diameter of object
/// `LINEMOD_OBJ_IDS[k]` (so `LINEMOD_OBJ_IDS.iter().zip(LINEMOD_DIAMETERS_MM)` pairs id and
/// diameter). For tables built without the dataset at hand (a paper preset's model card).
pub const LINEMOD_DIAMETERS_MM: [f64; 13] = [
    102.098_656_63,
    247.506_242_33,
    172.492_248_65,
    201.403_585_97,
    154.545_518_08,
    261.471_781_02,
    108.999_201_02,
    164.627_588_48,
    175.889_334_22,
    145.542_874_71,
    278.078_117_33,
    282.601_293_99,
    212.358_251_48,
];

/// DenseFusion's hard-coded LineMOD camera `(fx, fy, cx, cy)` (`cam_fx` .. `cam_cy`).
pub const DENSEFUSION_LINEMOD_K: (f64, f64, f64, f64) =
    (572.41140, 573.57043, 325.26110, 242.04899);

/// LineMOD depth PNGs hold millimetres (DenseFusion's `cam_scale = 1`).
pub const LINEMOD_DEPTH_SCALE_MM: f64 = 1.0;

/// The folder whose `gt.yml` lists several objects per frame (benchvise, the LM-O sequence).
pub const MULTI_OBJECT_FOLDER: u32 = 2;

/// DenseFusion's "test" mode keeps every 10th line of `test.txt` (the 10th, 20th, ...).
pub const TEST_EVERY: usize = 10;

/// The split keeping every [`TEST_EVERY`]-th line of `test.txt`.
pub const SPLIT_TEST_EVERY10: &str = "test_every10";

/// One entry of `gt.yml` (numbers as written: R row-major, t in mm, box in pixels).
#[derive(Debug, Clone, Deserialize)]
struct GtEntry {
    #[serde(rename = "cam_R_m2c")]
    cam_r_m2c: Vec<f64>,
    cam_t_m2c: Vec<f64>,
    #[serde(default)]
    obj_bb: Option<Vec<f64>>,
    obj_id: u32,
}

/// One entry of `models_info.yml` (mm).
#[derive(Debug, Clone, Deserialize)]
struct InfoEntry {
    diameter: f64,
    min_x: f64,
    min_y: f64,
    min_z: f64,
    size_x: f64,
    size_y: f64,
    size_z: f64,
}

/// An object of `models_info.yml`, converted to metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinemodModelInfo {
    pub diameter_m: f64,
    pub bbox: ModelBox,
}

/// True when `root/data/XX/gt.yml` exists for some folder.
pub(crate) fn looks_like_linemod(root: &Path) -> bool {
    super::numeric_subdirs(&root.join("data"))
        .map(|d| d.iter().any(|(_, p)| p.join("gt.yml").is_file()))
        .unwrap_or(false)
}

fn yaml_error(path: &Path, e: &serde_norway::Error) -> DataError {
    DataError::parse(path, e.location().map(|l| l.line()), "YAML", e.to_string())
}

/// Reads `models_info.yml`: integer id -> diameter and 3D box, mm -> m.
pub fn read_models_info_yml(path: &Path) -> Result<BTreeMap<u32, LinemodModelInfo>> {
    let text = io::read_text(path)?;
    let raw: BTreeMap<u32, InfoEntry> =
        serde_norway::from_str(&text).map_err(|e| yaml_error(path, &e))?;
    let mut out = BTreeMap::new();
    for (id, e) in raw {
        let vals = [
            e.diameter, e.min_x, e.min_y, e.min_z, e.size_x, e.size_y, e.size_z,
        ];
        if vals.iter().any(|v| !v.is_finite()) || e.diameter <= 0.0 {
            return Err(DataError::parse(
                path,
                None,
                format!("{id}"),
                "diameter must be positive and values finite",
            ));
        }
        let m = |v: f64| v / MM_PER_M;
        out.insert(
            id,
            LinemodModelInfo {
                diameter_m: m(e.diameter),
                bbox: ModelBox {
                    min_m: [m(e.min_x), m(e.min_y), m(e.min_z)],
                    size_m: [m(e.size_x), m(e.size_y), m(e.size_z)],
                },
            },
        );
    }
    Ok(out)
}

/// Reads split `"train"` (`train.txt`), `"test"` (every line of `test.txt`, as DenseFusion's
/// "eval" mode) or `"test_every10"` (the 10th, 20th, ... line of `test.txt`, as its "test"
/// mode) for every DenseFusion object that has a data folder.
pub(crate) fn read_linemod(
    root: &Path,
    split: &str,
) -> Result<(BTreeMap<u32, ObjectInfo>, Vec<FrameInfo>)> {
    let (list_name, every) = match split {
        "train" => ("train.txt", 1),
        "test" => ("test.txt", 1),
        SPLIT_TEST_EVERY10 => ("test.txt", TEST_EVERY),
        other => {
            return Err(DataError::invalid(
                root,
                "split",
                format!(
                    "unknown LineMOD split {other:?}; expected train, test or {SPLIT_TEST_EVERY10}"
                ),
            ));
        }
    };
    let info_path = root.join("models").join("models_info.yml");
    let infos = read_models_info_yml(&info_path)?;
    let (fx, fy, cx, cy) = DENSEFUSION_LINEMOD_K;
    let intrinsics = Intrinsics::new(fx, fy, cx, cy).map_err(|source| DataError::Geometry {
        path: root.to_path_buf(),
        line: None,
        field: "intrinsics".into(),
        source,
    })?;

    let mut objects = BTreeMap::new();
    let mut frames = Vec::new();
    for obj_id in LINEMOD_OBJ_IDS {
        let dir = root.join("data").join(format!("{obj_id:02}"));
        if !dir.is_dir() {
            continue;
        }
        let info = infos.get(&obj_id).ok_or_else(|| DataError::UnknownObject {
            path: info_path.clone(),
            line: None,
            obj_id,
        })?;
        let model = root.join("models").join(format!("obj_{obj_id:02}.ply"));
        objects.insert(
            obj_id,
            ObjectInfo {
                obj_id,
                name: LINEMOD_NAMES[obj_id as usize - 1].to_string(),
                diameter_m: info.diameter_m,
                symmetries: Symmetries::default(),
                symmetric: LINEMOD_SYMMETRIC_OBJ_IDS.contains(&obj_id),
                eval_model_path: model.clone(),
                eval_model_unit: LengthUnit::Millimetre,
                mesh_path: Some(model),
            },
        );
        frames.extend(read_folder(&dir, obj_id, list_name, every, intrinsics)?);
    }
    if objects.is_empty() {
        return Err(DataError::invalid(
            root.join("data"),
            "data",
            "no object folder (01..15) found",
        ));
    }
    Ok((objects, frames))
}

/// Frame names (`"0004"`) of a split list, keeping the 1-based lines that are multiples of
/// `every`, blank lines included in the count as DenseFusion's reader counts them.
fn split_lines(path: &Path, every: usize) -> Result<Vec<(usize, String)>> {
    let text = io::read_text(path)?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(i, _)| (i + 1).is_multiple_of(every))
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .filter(|(_, l)| !l.is_empty())
        .collect())
}

fn read_folder(
    dir: &Path,
    obj_id: u32,
    list_name: &str,
    every: usize,
    intrinsics: Intrinsics,
) -> Result<Vec<FrameInfo>> {
    let list_path = dir.join(list_name);
    let names = split_lines(&list_path, every)?;
    let gt_path = dir.join("gt.yml");
    let text = io::read_text(&gt_path)?;
    let gt: BTreeMap<u32, Vec<GtEntry>> =
        serde_norway::from_str(&text).map_err(|e| yaml_error(&gt_path, &e))?;

    let mut frames = Vec::with_capacity(names.len());
    for (line, name) in names {
        let im_id = super::numeric_name(&name).ok_or_else(|| {
            DataError::parse(
                &list_path,
                Some(line),
                "frame",
                format!("not a frame number: {name:?}"),
            )
        })?;
        let entries = gt.get(&im_id).ok_or_else(|| {
            DataError::invalid(
                &gt_path,
                format!("{im_id}"),
                format!("frame {name} of {list_name} has no GT"),
            )
        })?;
        let index = if obj_id == MULTI_OBJECT_FOLDER {
            entries
                .iter()
                .position(|e| e.obj_id == obj_id)
                .ok_or_else(|| {
                    DataError::invalid(
                        &gt_path,
                        format!("{im_id}"),
                        format!("no entry with obj_id {obj_id}"),
                    )
                })?
        } else {
            if entries.is_empty() {
                return Err(DataError::invalid(
                    &gt_path,
                    format!("{im_id}"),
                    "empty GT list",
                ));
            }
            if entries[0].obj_id != obj_id {
                tracing::warn!(file = %gt_path.display(), im_id, found = entries[0].obj_id, obj_id, "gt.yml entry 0 names another object; using it as DenseFusion does");
            }
            0
        };
        let e = &entries[index];
        let ctx = format!("{im_id}[{index}]");
        let r: [f64; 9] = fixed(&e.cam_r_m2c, &gt_path, &format!("{ctx}.cam_R_m2c"))?;
        let t: [f64; 3] = fixed(&e.cam_t_m2c, &gt_path, &format!("{ctx}.cam_t_m2c"))?;
        let t_m: Vec3 = t.map(|v| v / MM_PER_M);
        let pose = Pose::from_row_major(&r, t_m, ORTHONORMAL_TOLERANCE).map_err(|source| {
            DataError::Geometry {
                path: gt_path.clone(),
                line: None,
                field: format!("{ctx}.cam_R_m2c"),
                source,
            }
        })?;
        let bbox_obj = match &e.obj_bb {
            Some(b) => {
                let b: [f64; 4] = fixed(b, &gt_path, &format!("{ctx}.obj_bb"))?;
                Some(b.map(|v| v.round() as i32))
            }
            None => None,
        };
        let rgb_path = dir.join("rgb").join(format!("{name}.png"));
        let (width, height) = imageio::png_size(&rgb_path)?;
        let existing = |p: PathBuf| p.is_file().then_some(p);
        let mask = existing(dir.join("mask").join(format!("{name}.png")));
        frames.push(FrameInfo {
            scene_id: obj_id,
            im_id,
            intrinsics,
            depth_scale_mm: LINEMOD_DEPTH_SCALE_MM,
            width,
            height,
            rgb_path,
            depth_path: existing(dir.join("depth").join(format!("{name}.png"))),
            label_path: None,
            instances: vec![GtInstance {
                obj_id,
                gt_index: 0,
                pose,
                bbox_obj,
                bbox_visib: None,
                visib_fract: None,
                // The one GT mask serves as both: the object is the unoccluded focus of its
                // own sequence, and DenseFusion uses this mask for point selection.
                mask_path: mask.clone(),
                mask_visib_path: mask,
                px_counts: None,
            }],
            rois: Vec::new(),
        });
    }
    super::warn_loose_rotations(
        &gt_path,
        frames
            .iter()
            .flat_map(|f| f.instances.iter().map(|i| &i.pose)),
    );
    Ok(frames)
}

/// A list of exactly `N` finite numbers.
fn fixed<const N: usize>(v: &[f64], path: &Path, field: &str) -> Result<[f64; N]> {
    let arr: [f64; N] = v.try_into().map_err(|_| {
        DataError::parse(
            path,
            None,
            field,
            format!("expected {N} numbers, got {}", v.len()),
        )
    })?;
    if arr.iter().any(|x| !x.is_finite()) {
        return Err(DataError::parse(path, None, field, "non-finite value"));
    }
    Ok(arr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Dataset, DatasetFormat};
    use image::{Rgb, RgbImage};

    #[test]
    fn tables_in_network_order() {
        let symmetric: Vec<_> = LINEMOD_SYMMETRIC_OBJ_IDS
            .iter()
            .map(|&id| LINEMOD_NAMES[id as usize - 1])
            .collect();
        assert_eq!(symmetric, ["eggbox", "glue"]);
        // The reference's network indices [7, 8].
        assert_eq!(LINEMOD_OBJ_IDS[7], 10);
        assert_eq!(LINEMOD_OBJ_IDS[8], 11);
        assert!(
            LINEMOD_DIAMETERS_MM
                .iter()
                .all(|&d| d > 0.0 && d.is_finite())
        );
        // Ape (1) and benchvise (2), as models_info.yml writes them.
        assert_eq!(LINEMOD_DIAMETERS_MM[..2], [102.09865663, 247.50624233]);
    }
    use std::fs;

    const R_I: &str = "[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]";

    /// Folders 01 (frames 0..=11) and 02 (frames 0, 1; three objects per frame).
    fn tiny(root: &Path) {
        let models = root.join("models");
        fs::create_dir_all(&models).unwrap();
        fs::write(
            models.join("models_info.yml"),
            "1: {diameter: 102.09865663, min_x: -37.9343, min_y: -38.7996, min_z: -45.8845, size_x: 75.8686, size_y: 77.5992, size_z: 91.769}\n\
             2: {diameter: 247.50624233, min_x: -107.835, min_y: -60.9279, min_z: -109.705, size_x: 215.67, size_y: 121.8557, size_z: 219.41}\n\
             3: {diameter: 167.35486092, min_x: -83.2162, min_y: -82.6591, min_z: -37.2364, size_x: 166.4324, size_y: 165.3182, size_z: 74.4728}\n",
        )
        .unwrap();
        for (obj, n) in [(1u32, 12u32), (2, 2)] {
            let dir = root.join(format!("data/{obj:02}"));
            for sub in ["rgb", "depth", "mask"] {
                fs::create_dir_all(dir.join(sub)).unwrap();
            }
            let mut gt = String::new();
            let mut list = String::new();
            for i in 0..n {
                let name = format!("{i:04}");
                imageio::write_rgb(&dir.join(format!("rgb/{name}.png")), &RgbImage::new(8, 6))
                    .unwrap();
                let mask = RgbImage::from_fn(8, 6, |x, _| {
                    if x < 2 {
                        Rgb([255, 255, 255])
                    } else {
                        Rgb([0, 0, 0])
                    }
                });
                imageio::write_rgb(&dir.join(format!("mask/{name}.png")), &mask).unwrap();
                list.push_str(&format!("{name}\n"));
                gt.push_str(&format!("{i}:\n"));
                let ids: &[u32] = if obj == 2 { &[1, 2, 5] } else { &[1] };
                for &id in ids {
                    gt.push_str(&format!(
                        "- cam_R_m2c: {R_I}\n  cam_t_m2c: [{}.0, -10.0, 1000.0]\n  obj_bb: [1, 2, 3, 4]\n  obj_id: {id}\n",
                        id * 10 + i
                    ));
                }
            }
            fs::write(dir.join("gt.yml"), gt).unwrap();
            fs::write(dir.join("test.txt"), &list).unwrap();
            fs::write(dir.join("train.txt"), "0000\n").unwrap();
        }
    }

    #[test]
    fn reads_tiny_linemod() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let ds = Dataset::open(d.path(), None, "test", None).unwrap();
        assert_eq!(ds.format, DatasetFormat::Linemod);
        assert_eq!(ds.objects.keys().copied().collect::<Vec<_>>(), vec![1, 2]);
        assert_eq!(ds.objects[&2].name, "benchvise");
        assert!((ds.objects[&1].diameter_m - 0.10209865663).abs() < 1e-15);
        assert_eq!(
            ds.objects[&1].eval_model_path,
            d.path().join("models/obj_01.ply")
        );
        assert!(!ds.objects[&1].symmetric);
        assert_eq!(ds.frames.len(), 14);
        let f = ds
            .frames
            .iter()
            .find(|f| f.scene_id == 2 && f.im_id == 1)
            .unwrap();
        assert_eq!(f.instances.len(), 1);
        assert_eq!(f.instances[0].obj_id, 2);
        assert!(
            (f.instances[0].pose.t.x - 0.021).abs() < 1e-12,
            "entry with obj_id 2 selected"
        );
        assert_eq!(f.intrinsics.fx, DENSEFUSION_LINEMOD_K.0);
        assert_eq!((f.width, f.height, f.depth_scale_mm), (8, 6, 1.0));
        assert_eq!(f.instances[0].bbox_obj, Some([1, 2, 3, 4]));
        let mask =
            imageio::read_mask(f.instances[0].mask_path.as_ref().unwrap(), Some((8, 6))).unwrap();
        assert_eq!(mask.pixels().filter(|p| p[0] == 255).count(), 12);
        assert!(f.depth_path.is_none());
        assert_eq!(ds.targets.len(), 14);

        let every = Dataset::open(d.path(), None, SPLIT_TEST_EVERY10, None).unwrap();
        let ids: Vec<_> = every.frames.iter().map(|f| (f.scene_id, f.im_id)).collect();
        assert_eq!(ids, vec![(1, 9)], "the 10th line only");
        assert_eq!(
            Dataset::open(d.path(), None, "train", None)
                .unwrap()
                .frames
                .len(),
            2
        );
        let e = Dataset::open(d.path(), None, "val", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("test_every10"), "{e}");
    }

    fn replace(path: &Path, from: &str, to: &str) {
        let s = fs::read_to_string(path).unwrap();
        assert!(s.contains(from));
        fs::write(path, s.replacen(from, to, 1)).unwrap();
    }

    #[test]
    fn bad_gt_yml_names_file_and_field() {
        let cases: &[(&str, &str, &[&str])] = &[
            (
                "[1.0, 0.0, 0.0, 0.0,",
                "[1.0, 0.0, 0.0,",
                &["01/gt.yml", "0[0].cam_R_m2c", "expected 9 numbers, got 8"],
            ),
            (
                "[1.0, 0.0,",
                "[2.0, 0.0,",
                &["01/gt.yml", "0[0].cam_R_m2c", "not orthonormal"],
            ),
            (
                "  cam_t_m2c: [10.0, -10.0, 1000.0]\n",
                "",
                &["01/gt.yml", "missing field `cam_t_m2c`"],
            ),
            ("0:\n", "0:\n  - [\n", &["01/gt.yml line", "YAML"]),
        ];
        for (from, to, wants) in cases {
            let d = tempfile::tempdir().unwrap();
            tiny(d.path());
            let gt = d.path().join("data/01/gt.yml");
            replace(&gt, from, to);
            let e = Dataset::open(d.path(), None, "test", None)
                .unwrap_err()
                .to_string();
            for w in *wants {
                assert!(e.contains(w), "{w:?} not in {e:?}");
            }
        }
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        replace(
            &d.path().join("models/models_info.yml"),
            "1: {diameter",
            "1: {diametre",
        );
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("models_info.yml") && e.contains("diameter"),
            "{e}"
        );
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        replace(&d.path().join("models/models_info.yml"), "2: {", "4: {");
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("models_info.yml: unknown object id 2"), "{e}");
    }

    #[test]
    fn models_info_yml_in_metres() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let m = read_models_info_yml(&d.path().join("models/models_info.yml")).unwrap();
        assert_eq!(m.len(), 3);
        assert!((m[&3].bbox.size_m[2] - 0.0744728).abs() < 1e-15);
    }
}
