//! The original YCB-Video (PoseCNN) layout (spec §1.2): `root/data/00SS/FFFFFF-{color,depth,
//! label}.png`, `-meta.mat`, `-box.txt`, models `root/models/<class>/points.xyz` (metres).
//!
//! Also reads the flat layout of small samples (`root/data/FFFFFF-*`, no video folder), whose
//! frames get scene id 0. Poses, `points.xyz` and `factor_depth` are already metric, so
//! nothing is converted except the depth unit (`depth_scale_mm = 1000 / factor_depth`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cfpose_geom::pose::ORTHONORMAL_TOLERANCE;
use cfpose_geom::{Intrinsics, Pose, Symmetries};
use matfile::{Array, MatFile, NumericData};

use crate::mesh::{LengthUnit, load_points_xyz};
use crate::{DataError, FrameInfo, GtInstance, MM_PER_M, ObjectInfo, Result, Roi, imageio, io};

/// The 21 YCB-Video classes; the 1-based position is the class index used in `-label.png`
/// and `cls_indexes` (PoseCNN's `classes.txt`).
pub const YCBV_CLASSES: [&str; 21] = [
    "002_master_chef_can",
    "003_cracker_box",
    "004_sugar_box",
    "005_tomato_soup_can",
    "006_mustard_bottle",
    "007_tuna_fish_can",
    "008_pudding_box",
    "009_gelatin_box",
    "010_potted_meat_can",
    "011_banana",
    "019_pitcher_base",
    "021_bleach_cleanser",
    "024_bowl",
    "025_mug",
    "035_power_drill",
    "036_wood_block",
    "037_scissors",
    "040_large_marker",
    "051_large_clamp",
    "052_extra_large_clamp",
    "061_foam_brick",
];

/// Objects evaluated with ADD-S: BOP's `symmetric_obj_ids` for ycbv (master chef can, bowl,
/// mug, wood block, large marker, both clamps, foam brick).
pub const YCBV_SYMMETRIC_OBJ_IDS: [u32; 8] = [1, 13, 14, 16, 18, 19, 20, 21];

/// The objects DenseFusion's loss treats as symmetric (ADD-S matching in training), a subset
/// of [`YCBV_SYMMETRIC_OBJ_IDS`]: bowl, wood block, both clamps, foam brick. Keyed by object
/// id (1-based); the reference code lists them by 0-based class index, `[12, 15, 18, 19, 20]`
/// (`reference_spec.md` §12.1), i.e. class index = id - 1.
pub const YCBV_REFERENCE_SYMMETRIC_OBJ_IDS: [u32; 5] = [13, 16, 19, 20, 21];

/// The image set that split `"test"` maps to (2949 keyframes).
pub const TEST_IMAGE_SET: &str = "keyframe";

const META_SUFFIX: &str = "-meta.mat";
const COLOR_SUFFIX: &str = "-color.png";
const DEPTH_SUFFIX: &str = "-depth.png";
const LABEL_SUFFIX: &str = "-label.png";
const BOX_SUFFIX: &str = "-box.txt";
const POINTS_FILE: &str = "points.xyz";
const MESH_FILE: &str = "textured.obj";
/// Scene id of frames in the flat layout (no video folder).
const FLAT_SCENE_ID: u32 = 0;

/// The variables of a `-meta.mat` that cfpose uses.
#[derive(Debug, Clone, PartialEq)]
pub struct MetaMat {
    /// Object -> camera poses, metres, one per object (`poses(:, :, k)`).
    pub poses: Vec<Pose>,
    /// Class index (1-based) of each pose.
    pub cls_indexes: Vec<u32>,
    /// Raw depth units per metre (10000).
    pub factor_depth: f64,
    pub intrinsics: Intrinsics,
    /// Pixel projection of each model origin (`center`, N x 2), when stored.
    pub center: Option<Vec<[f64; 2]>>,
}

/// True when `root/data` holds `*-meta.mat` files, directly or in video folders.
pub(crate) fn looks_like_ycbv(root: &Path) -> bool {
    let data = root.join("data");
    let has_meta = |dir: &Path| {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().ends_with(META_SUFFIX))
    };
    if has_meta(&data) {
        return true;
    }
    super::numeric_subdirs(&data)
        .map(|d| d.iter().take(3).any(|(_, p)| has_meta(p)))
        .unwrap_or(false)
}

/// Reads `split`: a frame-list file path, an `image_sets/<split>.txt` (`"test"` =
/// `keyframe.txt`), or, when neither exists, every `*-meta.mat` under `root/data`.
pub(crate) fn read_ycbv(
    root: &Path,
    split: &str,
) -> Result<(BTreeMap<u32, ObjectInfo>, Vec<FrameInfo>)> {
    let classes = read_classes(root)?;
    let objects = read_objects(root, &classes)?;
    let prefixes = frame_prefixes(root, split)?;
    let mut frames = Vec::with_capacity(prefixes.len());
    for (scene_id, im_id, prefix) in prefixes {
        frames.push(read_frame(&prefix, scene_id, im_id, &classes, &objects)?);
    }
    Ok((objects, frames))
}

/// Class names from `root/image_sets/classes.txt` or `root/classes.txt`, else [`YCBV_CLASSES`].
pub fn read_classes(root: &Path) -> Result<Vec<String>> {
    for p in [
        root.join("image_sets").join("classes.txt"),
        root.join("classes.txt"),
    ] {
        if p.is_file() {
            let names: Vec<String> = io::read_text(&p)?
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(String::from)
                .collect();
            if names.is_empty() {
                return Err(DataError::parse(&p, None, "classes", "no class names"));
            }
            return Ok(names);
        }
    }
    Ok(YCBV_CLASSES.iter().map(|s| s.to_string()).collect())
}

/// One object per class with a `models/<class>/points.xyz`; the diameter is computed from
/// those points. Classes without a model folder are left out (an error only if GT uses them).
fn read_objects(root: &Path, classes: &[String]) -> Result<BTreeMap<u32, ObjectInfo>> {
    let mut objects = BTreeMap::new();
    for (i, name) in classes.iter().enumerate() {
        let obj_id = (i + 1) as u32;
        let dir = root.join("models").join(name);
        let points_path = dir.join(POINTS_FILE);
        if !points_path.is_file() {
            tracing::debug!(class = %name, "no points.xyz; object left out");
            continue;
        }
        let points = load_points_xyz(&points_path)?;
        let mesh = dir.join(MESH_FILE);
        objects.insert(
            obj_id,
            ObjectInfo {
                obj_id,
                name: name.clone(),
                diameter_m: cfpose_geom::model::diameter(&points),
                symmetries: Symmetries::default(),
                symmetric: YCBV_SYMMETRIC_OBJ_IDS.contains(&obj_id),
                eval_model_path: points_path,
                eval_model_unit: LengthUnit::Metre,
                mesh_path: mesh.is_file().then_some(mesh),
            },
        );
    }
    Ok(objects)
}

/// `(scene_id, im_id, path prefix)` of every frame of the split, in list order.
fn frame_prefixes(root: &Path, split: &str) -> Result<Vec<(u32, u32, PathBuf)>> {
    let set = if split == "test" {
        TEST_IMAGE_SET
    } else {
        split
    };
    let list_file = [
        PathBuf::from(split),
        root.join("image_sets").join(format!("{set}.txt")),
    ]
    .into_iter()
    .find(|p| p.is_file());
    if let Some(list) = list_file {
        let mut out = Vec::new();
        for (i, line) in io::read_text(&list)?.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let prefix = root.join(line);
            let (scene_id, im_id) = ids_of(&prefix).ok_or_else(|| {
                DataError::parse(
                    &list,
                    Some(i + 1),
                    "frame",
                    format!("{line:?} does not end in a frame number"),
                )
            })?;
            out.push((scene_id, im_id, prefix));
        }
        return Ok(out);
    }
    tracing::info!(root = %root.display(), split, "no frame list; using every *-meta.mat under data/");
    let data = root.join("data");
    let mut dirs = vec![data.clone()];
    dirs.extend(super::numeric_subdirs(&data)?.into_iter().map(|(_, p)| p));
    let mut out = Vec::new();
    for dir in dirs {
        for entry in std::fs::read_dir(&dir).map_err(|e| DataError::io(&dir, e))? {
            let entry = entry.map_err(|e| DataError::io(&dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(stem) = name.strip_suffix(META_SUFFIX) {
                let prefix = dir.join(stem);
                if let Some((s, im)) = ids_of(&prefix) {
                    out.push((s, im, prefix));
                }
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Scene and image id of a prefix `.../00SS/FFFFFF` (scene 0 when the parent is not a number).
fn ids_of(prefix: &Path) -> Option<(u32, u32)> {
    let im_id = super::numeric_name(prefix.file_name()?.to_str()?)?;
    let scene_id = prefix
        .parent()
        .and_then(|p| p.file_name())
        .and_then(|n| n.to_str())
        .and_then(super::numeric_name)
        .unwrap_or(FLAT_SCENE_ID);
    Some((scene_id, im_id))
}

fn with_suffix(prefix: &Path, suffix: &str) -> PathBuf {
    let mut s = prefix.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

fn read_frame(
    prefix: &Path,
    scene_id: u32,
    im_id: u32,
    classes: &[String],
    objects: &BTreeMap<u32, ObjectInfo>,
) -> Result<FrameInfo> {
    let meta_path = with_suffix(prefix, META_SUFFIX);
    let meta = read_meta_mat(&meta_path)?;
    let mut instances = Vec::with_capacity(meta.poses.len());
    for (k, (&cls, pose)) in meta.cls_indexes.iter().zip(&meta.poses).enumerate() {
        if cls == 0 || cls as usize > classes.len() {
            return Err(DataError::UnknownObject {
                path: meta_path,
                line: None,
                obj_id: cls,
            });
        }
        if !objects.contains_key(&cls) {
            let name = &classes[cls as usize - 1];
            return Err(DataError::invalid(
                &meta_path,
                format!("cls_indexes[{k}]"),
                format!(
                    "class {cls} ({name}) has no model (models/{name}/{POINTS_FILE} not found)"
                ),
            ));
        }
        instances.push(GtInstance::new(cls, k, *pose));
    }
    let rgb_path = with_suffix(prefix, COLOR_SUFFIX);
    let (width, height) = imageio::png_size(&rgb_path)?;
    let box_path = with_suffix(prefix, BOX_SUFFIX);
    let rois = if box_path.is_file() {
        read_box_txt(&box_path, classes)?
    } else {
        Vec::new()
    };
    let existing = |p: PathBuf| p.is_file().then_some(p);
    Ok(FrameInfo {
        scene_id,
        im_id,
        intrinsics: meta.intrinsics,
        depth_scale_mm: MM_PER_M / meta.factor_depth,
        width,
        height,
        rgb_path,
        depth_path: existing(with_suffix(prefix, DEPTH_SUFFIX)),
        label_path: existing(with_suffix(prefix, LABEL_SUFFIX)),
        instances,
        rois,
    })
}

/// Reads a PoseCNN `-box.txt`: `class_name x1 y1 x2 y2` per line, in file order.
pub fn read_box_txt(path: &Path, classes: &[String]) -> Result<Vec<Roi>> {
    let mut rois = Vec::new();
    for (i, line) in io::read_text(path)?.lines().enumerate() {
        let line_no = Some(i + 1);
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 5 {
            return Err(DataError::parse(
                path,
                line_no,
                "box",
                format!(
                    "expected `class_name x1 y1 x2 y2`, got {} fields",
                    fields.len()
                ),
            ));
        }
        let obj_id = classes
            .iter()
            .position(|c| c == fields[0])
            .map(|p| (p + 1) as u32)
            .ok_or_else(|| {
                DataError::parse(
                    path,
                    line_no,
                    "class_name",
                    format!("unknown class name {:?}", fields[0]),
                )
            })?;
        let mut b = [0.0; 4];
        for (k, name) in ["x1", "y1", "x2", "y2"].iter().enumerate() {
            b[k] = fields[k + 1]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    DataError::parse(
                        path,
                        line_no,
                        *name,
                        format!("not a number: {:?}", fields[k + 1]),
                    )
                })?;
        }
        rois.push(Roi {
            obj_id,
            box_xyxy: b,
        });
    }
    Ok(rois)
}

/// A variable of the .mat file as real f64 values (column-major) and its size.
fn variable<'m>(mat: &'m MatFile, path: &Path, name: &str) -> Result<(&'m Array, Vec<f64>)> {
    let arr = mat
        .find_by_name(name)
        .ok_or_else(|| DataError::parse(path, None, name, "variable not found"))?;
    let complex = || DataError::parse(path, None, name, "complex values are not supported");
    macro_rules! real {
        ($real:expr, $imag:expr) => {{
            if $imag.is_some() {
                return Err(complex());
            }
            $real.iter().map(|&v| v as f64).collect::<Vec<f64>>()
        }};
    }
    let values = match arr.data() {
        NumericData::Int8 { real, imag } => real!(real, imag),
        NumericData::UInt8 { real, imag } => real!(real, imag),
        NumericData::Int16 { real, imag } => real!(real, imag),
        NumericData::UInt16 { real, imag } => real!(real, imag),
        NumericData::Int32 { real, imag } => real!(real, imag),
        NumericData::UInt32 { real, imag } => real!(real, imag),
        NumericData::Int64 { real, imag } => real!(real, imag),
        NumericData::UInt64 { real, imag } => real!(real, imag),
        NumericData::Single { real, imag } => real!(real, imag),
        NumericData::Double { real, imag } => real!(real, imag),
    };
    if values.iter().any(|v| !v.is_finite()) {
        return Err(DataError::parse(path, None, name, "non-finite value"));
    }
    Ok((arr, values))
}

fn shape_str(size: &[usize]) -> String {
    size.iter()
        .map(|d| d.to_string())
        .collect::<Vec<_>>()
        .join("x")
}

/// Reads the `poses`, `cls_indexes`, `factor_depth`, `intrinsic_matrix` and (optional)
/// `center` variables of a YCB-Video `-meta.mat`. Shapes are checked against MATLAB's:
/// `poses` 3x4xN (3x4 when N = 1, as MATLAB drops the trailing singleton), `cls_indexes` N
/// entries, `factor_depth` 1x1, `intrinsic_matrix` 3x3, `center` Nx2.
pub fn read_meta_mat(path: &Path) -> Result<MetaMat> {
    let bytes = io::read_bytes(path)?;
    let mat = MatFile::parse(bytes.as_slice())
        .map_err(|e| DataError::parse(path, None, "MAT-file", format!("cannot parse: {e}")))?;

    let (arr, poses_v) = variable(&mat, path, "poses")?;
    let n = match arr.size().as_slice() {
        [3, 4] => 1,
        [3, 4, n] => *n,
        other => {
            return Err(DataError::parse(
                path,
                None,
                "poses",
                format!("expected 3x4xN, got {}", shape_str(other)),
            ));
        }
    };
    let mut poses = Vec::with_capacity(n);
    for k in 0..n {
        // Element (r, c, k) of the column-major 3x4xN array is at r + 3c + 12k.
        let at = |r: usize, c: usize| poses_v[r + 3 * c + 12 * k];
        let r = [
            at(0, 0),
            at(0, 1),
            at(0, 2),
            at(1, 0),
            at(1, 1),
            at(1, 2),
            at(2, 0),
            at(2, 1),
            at(2, 2),
        ];
        let t = [at(0, 3), at(1, 3), at(2, 3)];
        let pose = Pose::from_row_major(&r, t, ORTHONORMAL_TOLERANCE).map_err(|source| {
            DataError::Geometry {
                path: path.to_path_buf(),
                line: None,
                field: format!("poses[:, :, {k}]"),
                source,
            }
        })?;
        poses.push(pose);
    }

    let (arr, cls) = variable(&mat, path, "cls_indexes")?;
    let size = arr.size();
    if size.len() != 2 || size.iter().filter(|&&d| d != 1).count() > 1 || cls.len() != n {
        return Err(DataError::parse(
            path,
            None,
            "cls_indexes",
            format!(
                "expected {n}x1 (one class per pose), got {}",
                shape_str(size)
            ),
        ));
    }
    let mut cls_indexes = Vec::with_capacity(n);
    for (k, &c) in cls.iter().enumerate() {
        if c < 0.0 || c.fract() != 0.0 || c > f64::from(u32::MAX) {
            return Err(DataError::parse(
                path,
                None,
                format!("cls_indexes[{k}]"),
                format!("not a class index: {c}"),
            ));
        }
        cls_indexes.push(c as u32);
    }

    let (arr, fd) = variable(&mat, path, "factor_depth")?;
    if fd.len() != 1 {
        return Err(DataError::parse(
            path,
            None,
            "factor_depth",
            format!("expected 1x1, got {}", shape_str(arr.size())),
        ));
    }
    let factor_depth = fd[0];
    if factor_depth <= 0.0 {
        return Err(DataError::parse(
            path,
            None,
            "factor_depth",
            format!("must be positive, got {factor_depth}"),
        ));
    }

    let (arr, k) = variable(&mat, path, "intrinsic_matrix")?;
    if arr.size().as_slice() != [3, 3] {
        return Err(DataError::parse(
            path,
            None,
            "intrinsic_matrix",
            format!("expected 3x3, got {}", shape_str(arr.size())),
        ));
    }
    // Column-major (r, c) at r + 3c, to row-major r * 3 + c.
    let k_rm = [k[0], k[3], k[6], k[1], k[4], k[7], k[2], k[5], k[8]];
    let intrinsics = Intrinsics::from_k_row_major(&k_rm).map_err(|source| DataError::Geometry {
        path: path.to_path_buf(),
        line: None,
        field: "intrinsic_matrix".into(),
        source,
    })?;

    let center = match mat.find_by_name("center") {
        None => None,
        Some(_) => {
            let (arr, c) = variable(&mat, path, "center")?;
            if arr.size().as_slice() != [n, 2] {
                return Err(DataError::parse(
                    path,
                    None,
                    "center",
                    format!("expected {n}x2, got {}", shape_str(arr.size())),
                ));
            }
            Some((0..n).map(|k| [c[k], c[k + n]]).collect())
        }
    };
    super::warn_loose_rotations(path, &poses);
    Ok(MetaMat {
        poses,
        cls_indexes,
        factor_depth,
        intrinsics,
        center,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::{Dataset, DatasetFormat};
    use image::{GrayImage, Luma, RgbImage};

    #[test]
    fn reference_symmetric_objects_are_bop_symmetric_ones() {
        for id in YCBV_REFERENCE_SYMMETRIC_OBJ_IDS {
            assert!(YCBV_SYMMETRIC_OBJ_IDS.contains(&id), "{id}");
        }
        let names: Vec<_> = YCBV_REFERENCE_SYMMETRIC_OBJ_IDS
            .iter()
            .map(|&id| YCBV_CLASSES[id as usize - 1])
            .collect();
        assert_eq!(
            names,
            [
                "024_bowl",
                "036_wood_block",
                "051_large_clamp",
                "052_extra_large_clamp",
                "061_foam_brick"
            ]
        );
    }
    use std::fs;

    /// Writes an uncompressed MATLAB 5.0 MAT-file of double arrays (column-major data).
    pub(crate) fn write_mat(path: &Path, vars: &[(&str, Vec<usize>, Vec<f64>)]) {
        const MI_INT8: u32 = 1;
        const MI_INT32: u32 = 5;
        const MI_UINT32: u32 = 6;
        const MI_DOUBLE: u32 = 9;
        const MI_MATRIX: u32 = 14;
        const MX_DOUBLE_CLASS: u32 = 6;
        fn element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
            out.extend(ty.to_le_bytes());
            out.extend((data.len() as u32).to_le_bytes());
            out.extend(data);
            while !out.len().is_multiple_of(8) {
                out.push(0);
            }
        }
        let mut file = vec![b' '; 116];
        file[..10].copy_from_slice(b"MATLAB 5.0");
        file.extend([0u8; 8]);
        file.extend(0x0100u16.to_le_bytes());
        file.extend(b"IM");
        for (name, dims, data) in vars {
            assert_eq!(dims.iter().product::<usize>(), data.len());
            let mut m = Vec::new();
            let flags: Vec<u8> = [MX_DOUBLE_CLASS, 0]
                .iter()
                .flat_map(|v: &u32| v.to_le_bytes())
                .collect();
            element(&mut m, MI_UINT32, &flags);
            let d: Vec<u8> = dims
                .iter()
                .flat_map(|&v| (v as i32).to_le_bytes())
                .collect();
            element(&mut m, MI_INT32, &d);
            element(&mut m, MI_INT8, name.as_bytes());
            let v: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
            element(&mut m, MI_DOUBLE, &v);
            element(&mut file, MI_MATRIX, &m);
        }
        fs::write(path, file).unwrap();
    }

    /// Column-major 3x4xN data of poses given as row-major R and t.
    fn poses_data(poses: &[([f64; 9], [f64; 3])]) -> Vec<f64> {
        let mut out = Vec::new();
        for (r, t) in poses {
            for c in 0..4 {
                for row in 0..3 {
                    out.push(if c < 3 { r[row * 3 + c] } else { t[row] });
                }
            }
        }
        out
    }

    const I3: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    /// 90 degrees about z.
    const RZ: [f64; 9] = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    /// fx 500, fy 510, cx 8, cy 6, column-major.
    const K_CM: [f64; 9] = [500.0, 0.0, 0.0, 0.0, 510.0, 0.0, 8.0, 6.0, 1.0];

    fn meta_vars(
        poses: &[([f64; 9], [f64; 3])],
        cls: &[f64],
    ) -> Vec<(&'static str, Vec<usize>, Vec<f64>)> {
        vec![
            ("poses", vec![3, 4, poses.len()], poses_data(poses)),
            ("cls_indexes", vec![cls.len(), 1], cls.to_vec()),
            ("factor_depth", vec![1, 1], vec![10000.0]),
            ("intrinsic_matrix", vec![3, 3], K_CM.to_vec()),
        ]
    }

    /// Video 0048 with frames 1 and 2; models for classes 1, 2 and 14.
    fn tiny(root: &Path) {
        for (cls, pts) in [
            (1, "0 0 0\n0.1 0 0\n"),
            (2, "0 0 0\n0 0.2 0\n"),
            (14, "0 0 0\n0 0 0.3\n"),
        ] {
            let dir = root.join("models").join(YCBV_CLASSES[cls - 1]);
            fs::create_dir_all(&dir).unwrap();
            fs::write(dir.join(POINTS_FILE), pts).unwrap();
        }
        let video = root.join("data/0048");
        fs::create_dir_all(&video).unwrap();
        for (im, poses, cls) in [
            (1, vec![(RZ, [0.1, 0.0, 1.0])], vec![1.0]),
            (
                2,
                vec![(I3, [0.0, 0.0, 0.8]), (RZ, [0.0, 0.1, 0.9])],
                vec![14.0, 2.0],
            ),
        ] {
            let p = video.join(format!("{im:06}"));
            write_mat(&with_suffix(&p, META_SUFFIX), &meta_vars(&poses, &cls));
            imageio::write_rgb(&with_suffix(&p, COLOR_SUFFIX), &RgbImage::new(16, 12)).unwrap();
            imageio::write_mask(&with_suffix(&p, LABEL_SUFFIX), &GrayImage::new(16, 12)).unwrap();
            imageio::write_depth16(
                &with_suffix(&p, DEPTH_SUFFIX),
                &imageio::DepthImage::from_pixel(16, 12, Luma([5000])),
            )
            .unwrap();
        }
        fs::write(
            video.join("000002-box.txt"),
            "025_mug 1 2 3.5 4\n003_cracker_box 0 0 10 10\n",
        )
        .unwrap();
    }

    #[test]
    fn reads_tiny_video() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let ds = Dataset::open(d.path(), None, "test", None).unwrap();
        assert_eq!(ds.format, DatasetFormat::Ycbv);
        assert_eq!(
            ds.objects.keys().copied().collect::<Vec<_>>(),
            vec![1, 2, 14]
        );
        assert!((ds.objects[&2].diameter_m - 0.2).abs() < 1e-12);
        assert!(ds.objects[&1].symmetric && !ds.objects[&2].symmetric && ds.objects[&14].symmetric);
        assert_eq!(ds.objects[&14].eval_model_unit, LengthUnit::Metre);
        assert_eq!(ds.frames.len(), 2);
        let f = &ds.frames[1];
        assert_eq!((f.scene_id, f.im_id, f.width, f.height), (48, 2, 16, 12));
        assert!((f.depth_scale_mm - 0.1).abs() < 1e-15);
        assert_eq!(
            (
                f.intrinsics.fx,
                f.intrinsics.fy,
                f.intrinsics.cx,
                f.intrinsics.cy
            ),
            (500.0, 510.0, 8.0, 6.0)
        );
        assert_eq!(f.instances[1].obj_id, 2);
        assert_eq!(
            f.instances[1].pose.r_row_major(),
            RZ,
            "column-major poses read correctly"
        );
        assert_eq!(f.instances[1].pose.t_array(), [0.0, 0.1, 0.9]);
        assert_eq!(
            f.rois,
            vec![
                Roi {
                    obj_id: 14,
                    box_xyxy: [1.0, 2.0, 3.5, 4.0]
                },
                Roi {
                    obj_id: 2,
                    box_xyxy: [0.0, 0.0, 10.0, 10.0]
                }
            ]
        );
        assert!(f.depth_path.is_some() && f.label_path.is_some());
        let depth =
            imageio::read_depth_raw(f.depth_path.as_ref().unwrap(), Some((16, 12))).unwrap();
        assert!((imageio::depth_to_metres(&depth, f.depth_scale_mm)[0] - 0.5).abs() < 1e-6);
        let t: Vec<_> = ds
            .targets
            .iter()
            .map(|t| (t.im_id, t.obj_id, t.inst_count))
            .collect();
        assert_eq!(t, vec![(1, 1, 1), (2, 2, 1), (2, 14, 1)]);
    }

    #[test]
    fn frame_lists_select_and_order_frames() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let list = d.path().join("my_list.txt");
        fs::write(&list, "data/0048/000002\n").unwrap();
        let ds = Dataset::open(
            d.path(),
            Some(DatasetFormat::Ycbv),
            list.to_str().unwrap(),
            None,
        )
        .unwrap();
        assert_eq!(
            ds.frames.iter().map(|f| f.im_id).collect::<Vec<_>>(),
            vec![2]
        );
        fs::create_dir_all(d.path().join("image_sets")).unwrap();
        fs::write(
            d.path().join("image_sets/keyframe.txt"),
            "data/0048/000002\ndata/0048/000001\n",
        )
        .unwrap();
        let ds = Dataset::open(d.path(), None, "test", None).unwrap();
        assert_eq!(
            ds.frames.iter().map(|f| f.im_id).collect::<Vec<_>>(),
            vec![2, 1]
        );
        fs::write(
            d.path().join("image_sets/keyframe.txt"),
            "data/0048/000009\n",
        )
        .unwrap();
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("000009-meta.mat"), "{e}");
    }

    #[test]
    fn bad_meta_mat_names_file_and_variable() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("000001-meta.mat");
        let mut vars = meta_vars(&[(I3, [0.0, 0.0, 1.0])], &[1.0]);
        vars[0] = ("poses", vec![3, 3, 1], vec![0.0; 9]);
        write_mat(&p, &vars);
        let e = read_meta_mat(&p).unwrap_err().to_string();
        assert!(
            e.contains("000001-meta.mat: poses: expected 3x4xN, got 3x3x1"),
            "{e}"
        );

        let mut vars = meta_vars(&[(I3, [0.0, 0.0, 1.0])], &[1.0]);
        vars[3] = ("intrinsic_matrix", vec![3, 2], vec![1.0; 6]);
        write_mat(&p, &vars);
        let e = read_meta_mat(&p).unwrap_err().to_string();
        assert!(e.contains("intrinsic_matrix: expected 3x3, got 3x2"), "{e}");

        write_mat(&p, &meta_vars(&[(I3, [0.0, 0.0, 1.0])], &[1.0, 2.0]));
        let e = read_meta_mat(&p).unwrap_err().to_string();
        assert!(e.contains("cls_indexes: expected 1x1"), "{e}");

        let mut bad = I3;
        bad[0] = 1.2;
        write_mat(
            &p,
            &meta_vars(&[(I3, [0.0, 0.0, 1.0]), (bad, [0.0; 3])], &[1.0, 2.0]),
        );
        let e = read_meta_mat(&p).unwrap_err().to_string();
        assert!(
            e.contains("poses[:, :, 1]") && e.contains("not orthonormal"),
            "{e}"
        );

        write_mat(&p, &meta_vars(&[(I3, [0.0, 0.0, 1.0])], &[1.0])[..2]);
        let e = read_meta_mat(&p).unwrap_err().to_string();
        assert!(e.contains("factor_depth: variable not found"), "{e}");

        fs::write(&p, b"garbage").unwrap();
        assert!(
            read_meta_mat(&p)
                .unwrap_err()
                .to_string()
                .contains("000001-meta.mat")
        );
    }

    #[test]
    fn single_pose_without_trailing_dimension_is_accepted() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("m.mat");
        let mut vars = meta_vars(&[(RZ, [0.0, 0.0, 1.0])], &[3.0]);
        vars[0].1 = vec![3, 4];
        write_mat(&p, &vars);
        let m = read_meta_mat(&p).unwrap();
        assert_eq!(m.cls_indexes, vec![3]);
        assert_eq!(m.poses[0].r_row_major(), RZ);
    }

    #[test]
    fn gt_class_without_model_and_bad_box_txt_are_errors() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        fs::remove_dir_all(d.path().join("models").join(YCBV_CLASSES[13])).unwrap();
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000002-meta.mat: cls_indexes[0]") && e.contains("025_mug"),
            "{e}"
        );

        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        fs::write(
            d.path().join("data/0048/000002-box.txt"),
            "025_mug 1 2 3 4\n999_thing 0 0 1 1\n",
        )
        .unwrap();
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000002-box.txt line 2: class_name: unknown class name \"999_thing\""),
            "{e}"
        );
        fs::write(
            d.path().join("data/0048/000002-box.txt"),
            "025_mug 1 2 x 4\n",
        )
        .unwrap();
        let e = Dataset::open(d.path(), None, "test", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1: x2: not a number"), "{e}");
    }

    #[test]
    fn class_file_overrides_the_standard_names() {
        let d = tempfile::tempdir().unwrap();
        fs::write(d.path().join("classes.txt"), "a\nb\n").unwrap();
        assert_eq!(read_classes(d.path()).unwrap(), vec!["a", "b"]);
        let e = tempfile::tempdir().unwrap();
        assert_eq!(read_classes(e.path()).unwrap().len(), YCBV_CLASSES.len());
    }
}
