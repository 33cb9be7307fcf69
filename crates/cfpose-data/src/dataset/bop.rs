//! BOP scenewise datasets (spec §1.1, bop_toolkit `docs/bop_datasets_format.md`): reader and
//! writer.
//!
//! Reading: objects from `models_eval/models_info.json` (else `models/models_info.json`),
//! scenes `root/<split>/SSSSSS/` with `scene_camera.json`, `scene_gt.json` and, when present,
//! `scene_gt_info.json`. Millimetres in the files (translations, diameters, symmetry offsets)
//! become metres here. Writing produces the same JSON layout bop_toolkit's `save_json` writes:
//! one top-level key per image id (unpadded decimal, numeric order), one line per image,
//! entry keys sorted, `", "` and `": "` separators. Every file is written atomically.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use cfpose_geom::pose::ORTHONORMAL_TOLERANCE;
use cfpose_geom::{ContinuousSymmetry, Intrinsics, Pose, Symmetries, Vec3};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer};
use serde_json::{Map, Value, json};

use crate::mesh::LengthUnit;
use crate::types::PxCounts;
use crate::{DataError, FrameInfo, GtInstance, MM_PER_M, ObjectInfo, Result, Target, imageio, io};

/// Folder of the full models.
pub const MODELS_DIR: &str = "models";
/// Folder of the resampled evaluation models.
pub const MODELS_EVAL_DIR: &str = "models_eval";
/// Models-info file name inside a models folder.
pub const MODELS_INFO: &str = "models_info.json";
/// The BOP19 test-target file at the dataset root.
pub const TEST_TARGETS_BOP19: &str = "test_targets_bop19.json";
/// Nominal camera file at the dataset root (width, height).
pub const CAMERA_JSON: &str = "camera.json";
/// Per-scene files.
pub const SCENE_CAMERA: &str = "scene_camera.json";
/// Per-scene GT poses.
pub const SCENE_GT: &str = "scene_gt.json";
/// Per-scene GT boxes and pixel counts.
pub const SCENE_GT_INFO: &str = "scene_gt_info.json";
/// BOP's "nothing visible" box.
pub const EMPTY_BBOX: [i32; 4] = [-1, -1, -1, -1];
/// Decimal places kept when metres are written back as millimetres: removes the float noise
/// of the m -> mm product (`0.102099 * 1000 = 102.09899999999999`) far below any precision
/// the files carry (1e-9 mm).
const MM_DECIMALS: i32 = 9;

// ---------------------------------------------------------------------------------------------
// The JSON files as serde structs; errors name the file and the field path
// (`scene_gt.json: 12[0].cam_R_m2c: invalid length 8, ...`)

/// Reads and deserialises a JSON file. A syntax error names its line; a content error names
/// the field path, as `serde_path_to_error` spells it (`3[0].cam_t_m2c`, `.` = top level).
fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = io::read_text(path)?;
    let mut de = serde_json::Deserializer::from_str(&text);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let inner = e.inner();
        if inner.is_syntax() || inner.is_eof() {
            DataError::parse(path, Some(inner.line()), "JSON", inner.to_string())
        } else {
            let field = e.path().to_string();
            let field = if field == "." {
                "top level".into()
            } else {
                field
            };
            DataError::parse(path, None, field, inner.to_string())
        }
    })?;
    de.end()
        .map_err(|e| DataError::parse(path, Some(e.line()), "JSON", e.to_string()))?;
    Ok(value)
}

/// A finite JSON number.
#[derive(Debug, Clone, Copy)]
struct Finite(f64);

impl<'de> Deserialize<'de> for Finite {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let v = f64::deserialize(d)?;
        if v.is_finite() {
            Ok(Self(v))
        } else {
            Err(serde::de::Error::custom(format!(
                "expected a finite number, got {v}"
            )))
        }
    }
}

/// A JSON list of exactly `N` items; `what` names them in the error (`expected 3 numbers,
/// got 2`).
fn exactly<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(
    d: D,
    what: &str,
) -> std::result::Result<[T; N], D::Error> {
    let list = Vec::<T>::deserialize(d)?;
    let len = list.len();
    list.try_into()
        .map_err(|_| serde::de::Error::custom(format!("expected {N} {what}, got {len}")))
}

/// A list of exactly `N` finite numbers (a rotation, a translation, a camera matrix).
#[derive(Debug, Clone, Copy)]
struct Numbers<const N: usize>([f64; N]);

impl<'de, const N: usize> Deserialize<'de> for Numbers<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        exactly::<D, Finite, N>(d, "numbers").map(|l| Self(l.map(|x| x.0)))
    }
}

/// A list of exactly `N` 32-bit integers (a pixel box).
#[derive(Debug, Clone, Copy)]
struct Ints<const N: usize>([i32; N]);

impl<'de, const N: usize> Deserialize<'de> for Ints<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        exactly(d, "integers").map(Self)
    }
}

/// An optional field that, when present, must hold a value (`null` is an error, as a missing
/// number would be anywhere else).
fn present<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> std::result::Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// One object of `models_info.json` (mm); the box fields are read by [`ModelBoxJson`].
#[derive(Debug, Deserialize)]
struct ModelInfoJson {
    diameter: Finite,
    /// Row-major 4x4 transforms, translation in mm.
    #[serde(default)]
    symmetries_discrete: Vec<Numbers<16>>,
    #[serde(default)]
    symmetries_continuous: Vec<ContinuousSymmetryJson>,
}

#[derive(Debug, Deserialize)]
struct ContinuousSymmetryJson {
    axis: Numbers<3>,
    /// Millimetres.
    offset: Numbers<3>,
}

/// The 3D box of one object of `models_info.json` (mm).
#[derive(Debug, Deserialize)]
struct ModelBoxJson {
    min_x: Finite,
    min_y: Finite,
    min_z: Finite,
    size_x: Finite,
    size_y: Finite,
    size_z: Finite,
}

/// The root's `camera.json` (only the image size is read).
#[derive(Debug, Deserialize)]
struct CameraJson {
    width: u32,
    height: u32,
}

/// One image of `scene_camera.json`.
#[derive(Debug, Deserialize)]
struct SceneCameraJson {
    #[serde(rename = "cam_K")]
    cam_k: Numbers<9>,
    #[serde(default, deserialize_with = "present")]
    depth_scale: Option<Finite>,
}

/// One instance of `scene_gt.json` (R row-major, t in mm).
#[derive(Debug, Deserialize)]
struct SceneGtJson {
    #[serde(rename = "cam_R_m2c")]
    cam_r_m2c: Numbers<9>,
    cam_t_m2c: Numbers<3>,
    obj_id: u32,
}

/// One instance of `scene_gt_info.json`; each field is optional.
#[derive(Debug, Deserialize)]
struct SceneGtInfoJson {
    #[serde(default, deserialize_with = "present")]
    bbox_obj: Option<Ints<4>>,
    #[serde(default, deserialize_with = "present")]
    bbox_visib: Option<Ints<4>>,
    #[serde(default, deserialize_with = "present")]
    visib_fract: Option<Finite>,
    #[serde(default, deserialize_with = "present")]
    px_count_all: Option<u64>,
    #[serde(default, deserialize_with = "present")]
    px_count_valid: Option<u64>,
    #[serde(default, deserialize_with = "present")]
    px_count_visib: Option<u64>,
}

/// One entry of a BOP19 targets file.
#[derive(Debug, Deserialize)]
struct TargetJson {
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    inst_count: u32,
}

/// Parses a top-level key that must be an image or object id.
fn id_key(key: &str, path: &Path) -> Result<u32> {
    super::numeric_name(key)
        .ok_or_else(|| DataError::parse(path, None, format!("{key:?}"), "key is not a decimal id"))
}

/// A file keyed by image or object id, in numeric order, each value with its key as written
/// (the head of its field paths). Two keys naming one id (`"3"`, `"03"`) are an error.
fn by_id<T>(
    entries: BTreeMap<String, T>,
    path: &Path,
    what: &str,
) -> Result<BTreeMap<u32, (String, T)>> {
    let mut out = BTreeMap::new();
    for (key, val) in entries {
        let id = id_key(&key, path)?;
        if out.contains_key(&id) {
            return Err(DataError::parse(
                path,
                None,
                key,
                format!("duplicate {what} id"),
            ));
        }
        out.insert(id, (key, val));
    }
    Ok(out)
}

fn geometry(path: &Path, field: String) -> impl FnOnce(cfpose_geom::GeomError) -> DataError {
    let path = path.to_path_buf();
    move |source| DataError::Geometry {
        path,
        line: None,
        field,
        source,
    }
}

fn mm_to_m(v: [f64; 3]) -> Vec3 {
    v.map(|x| x / MM_PER_M)
}

/// Metres to millimetres for writing, rounded to [`MM_DECIMALS`] places.
fn m_to_mm(v: f64) -> f64 {
    let scale = 10f64.powi(MM_DECIMALS);
    (v * MM_PER_M * scale).round() / scale
}

// ---------------------------------------------------------------------------------------------
// Detection

/// True when `root` has a `models*/models_info.json`, or a `root/<split>/SSSSSS/` scene with
/// `scene_gt.json` or `scene_camera.json`.
pub(crate) fn looks_like_bop(root: &Path, split: &str) -> bool {
    let has_models_info = std::fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .any(|e| {
            let name = e.file_name();
            name.to_string_lossy().starts_with(MODELS_DIR) && e.path().join(MODELS_INFO).is_file()
        });
    if has_models_info {
        return true;
    }
    let split_dir = root.join(split);
    super::numeric_subdirs(&split_dir)
        .map(|scenes| {
            scenes
                .iter()
                .any(|(_, d)| d.join(SCENE_GT).is_file() || d.join(SCENE_CAMERA).is_file())
        })
        .unwrap_or(false)
}

/// The targets file BOP uses by default: `root/test_targets_bop19.json` for splits named
/// `test*`, when it exists.
pub(crate) fn default_targets_file(root: &Path, split: &str) -> Option<PathBuf> {
    let p = root.join(TEST_TARGETS_BOP19);
    (split.starts_with("test") && p.is_file()).then_some(p)
}

// ---------------------------------------------------------------------------------------------
// Reader

/// The 3D bounding box of a model (`min_x/y/z`, `size_x/y/z` of `models_info.json`), metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelBox {
    pub min_m: Vec3,
    pub size_m: Vec3,
}

impl ModelBox {
    /// The axis-aligned box of `points` (model frame, metres); `None` for no points.
    pub fn from_points(points: &[Vec3]) -> Option<ModelBox> {
        let first = *points.first()?;
        let (mut lo, mut hi) = (first, first);
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Some(ModelBox {
            min_m: lo,
            size_m: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
        })
    }
}

/// Reads a split: `(objects, frames)`. Targets are chosen by [`crate::Dataset::open`].
pub(crate) fn read_bop(
    root: &Path,
    split: &str,
) -> Result<(BTreeMap<u32, ObjectInfo>, Vec<FrameInfo>)> {
    let objects = read_objects(root)?;
    let size = read_camera_size(root)?;
    let split_dir = root.join(split);
    if !split_dir.is_dir() {
        return Err(DataError::invalid(
            &split_dir,
            "split",
            format!("split folder {split:?} does not exist"),
        ));
    }
    let mut frames = Vec::new();
    for (scene_id, scene_dir) in super::numeric_subdirs(&split_dir)? {
        frames.extend(read_scene(&scene_dir, scene_id, &objects, size)?);
    }
    Ok((objects, frames))
}

/// Reads the objects of `root`: `models_eval/models_info.json` when present (eval models in
/// `models_eval/`), else `models/models_info.json`. Meshes are `models/obj_XXXXXX.ply`.
pub fn read_objects(root: &Path) -> Result<BTreeMap<u32, ObjectInfo>> {
    let eval_info = root.join(MODELS_EVAL_DIR).join(MODELS_INFO);
    let (info_path, eval_dir) = if eval_info.is_file() {
        (eval_info, root.join(MODELS_EVAL_DIR))
    } else {
        (
            root.join(MODELS_DIR).join(MODELS_INFO),
            root.join(MODELS_DIR),
        )
    };
    let entries: BTreeMap<String, ModelInfoJson> = load_json(&info_path)?;
    let mut objects = BTreeMap::new();
    for (obj_id, (key, entry)) in by_id(entries, &info_path, "object")? {
        let symmetries = read_symmetries(&entry, &info_path, &key)?;
        let file = format!("obj_{obj_id:06}.ply");
        objects.insert(
            obj_id,
            ObjectInfo {
                obj_id,
                name: format!("obj_{obj_id:06}"),
                diameter_m: entry.diameter.0 / MM_PER_M,
                symmetric: symmetries.is_symmetric(),
                symmetries,
                eval_model_path: eval_dir.join(&file),
                eval_model_unit: LengthUnit::Millimetre,
                mesh_path: Some(root.join(MODELS_DIR).join(&file)),
            },
        );
    }
    Ok(objects)
}

/// The symmetries (mm -> m) of every object of a `models_info.json`, keyed by object id: what
/// a folder of meshes with its `models_info.json` (a BOP `models/`) says about its objects.
pub fn read_models_info_symmetries(path: &Path) -> Result<BTreeMap<u32, Symmetries>> {
    let entries: BTreeMap<String, ModelInfoJson> = load_json(path)?;
    by_id(entries, path, "object")?
        .into_iter()
        .map(|(obj_id, (key, entry))| Ok((obj_id, read_symmetries(&entry, path, &key)?)))
        .collect()
}

/// The symmetries of one `models_info.json` entry, mm -> m; `key` heads the field paths.
fn read_symmetries(entry: &ModelInfoJson, path: &Path, key: &str) -> Result<Symmetries> {
    let mut syms = Symmetries::default();
    for (i, s) in entry.symmetries_discrete.iter().enumerate() {
        let a = s.0;
        let r = [a[0], a[1], a[2], a[4], a[5], a[6], a[8], a[9], a[10]];
        let t = mm_to_m([a[3], a[7], a[11]]);
        let field = format!("{key}.symmetries_discrete[{i}]");
        syms.discrete.push(
            Pose::from_row_major(&r, t, ORTHONORMAL_TOLERANCE).map_err(geometry(path, field))?,
        );
    }
    for s in &entry.symmetries_continuous {
        syms.continuous.push(ContinuousSymmetry {
            axis: s.axis.0,
            offset_m: mm_to_m(s.offset.0),
        });
    }
    Ok(syms)
}

/// Reads the 3D boxes (`min_*`, `size_*`, mm -> m) of a `models_info.json`, e.g. to write
/// them back with [`write_models_info`].
pub fn read_model_boxes(path: &Path) -> Result<BTreeMap<u32, ModelBox>> {
    let entries: BTreeMap<String, ModelBoxJson> = load_json(path)?;
    Ok(by_id(entries, path, "object")?
        .into_iter()
        .map(|(obj_id, (_, b))| {
            let m = |v: Finite| v.0 / MM_PER_M;
            let model_box = ModelBox {
                min_m: [m(b.min_x), m(b.min_y), m(b.min_z)],
                size_m: [m(b.size_x), m(b.size_y), m(b.size_z)],
            };
            (obj_id, model_box)
        })
        .collect())
}

/// `(width, height)` from the root's `camera.json`, when the file exists.
fn read_camera_size(root: &Path) -> Result<Option<(u32, u32)>> {
    let path = root.join(CAMERA_JSON);
    if !path.is_file() {
        return Ok(None);
    }
    let cam: CameraJson = load_json(&path)?;
    Ok(Some((cam.width, cam.height)))
}

/// The first existing file among `candidates`, else the first candidate.
fn first_existing(candidates: Vec<PathBuf>) -> PathBuf {
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .unwrap_or_else(|| candidates[0].clone())
}

fn existing(p: PathBuf) -> Option<PathBuf> {
    p.is_file().then_some(p)
}

/// A per-image scene file, when it exists (`None` for a missing file).
fn load_scene_file<T: DeserializeOwned>(path: &Path) -> Result<Option<BTreeMap<u32, (String, T)>>> {
    if !path.is_file() {
        return Ok(None);
    }
    let entries: BTreeMap<String, T> = load_json(path)?;
    by_id(entries, path, "image").map(Some)
}

/// Reads one scene folder.
fn read_scene(
    dir: &Path,
    scene_id: u32,
    objects: &BTreeMap<u32, ObjectInfo>,
    size: Option<(u32, u32)>,
) -> Result<Vec<FrameInfo>> {
    let cam_path = dir.join(SCENE_CAMERA);
    let gt_path = dir.join(SCENE_GT);
    let info_path = dir.join(SCENE_GT_INFO);
    let cams: BTreeMap<String, SceneCameraJson> = load_json(&cam_path)?;
    let cams = by_id(cams, &cam_path, "image")?;
    let gts = load_scene_file::<Vec<SceneGtJson>>(&gt_path)?;
    if gts.is_none() {
        tracing::debug!(scene = %dir.display(), "no scene_gt.json: frames without GT");
    }
    let gts = gts.unwrap_or_default();
    let infos = load_scene_file::<Vec<SceneGtInfoJson>>(&info_path)?.unwrap_or_default();
    if let Some((im_id, (key, _))) = gts.iter().find(|(id, _)| !cams.contains_key(id)) {
        return Err(DataError::invalid(
            &gt_path,
            key.as_str(),
            format!("image {im_id} has GT but no entry in {SCENE_CAMERA}"),
        ));
    }

    let mut frames = Vec::with_capacity(cams.len());
    for (&im_id, (key, cam)) in &cams {
        let k_field = format!("{key}.cam_K");
        let intrinsics =
            Intrinsics::from_k_row_major(&cam.cam_k.0).map_err(geometry(&cam_path, k_field))?;
        let depth_scale_mm = cam.depth_scale.map_or(1.0, |v| v.0);
        let rgb_path = first_existing(vec![
            dir.join("rgb").join(format!("{im_id:06}.png")),
            dir.join("rgb").join(format!("{im_id:06}.jpg")),
            dir.join("gray").join(format!("{im_id:06}.png")),
        ]);
        let (width, height) = match size {
            Some(s) => s,
            None => imageio::png_size(&rgb_path)?,
        };
        let depth_path = existing(dir.join("depth").join(format!("{im_id:06}.png")));

        let mut instances = Vec::new();
        if let Some((_, list)) = gts.get(&im_id) {
            let info_list = match infos.get(&im_id) {
                Some((_, l)) => {
                    if l.len() != list.len() {
                        return Err(DataError::invalid(
                            &info_path,
                            key.as_str(),
                            format!("{} entries, but {SCENE_GT} has {}", l.len(), list.len()),
                        ));
                    }
                    Some(l)
                }
                None => None,
            };
            for (gt_index, entry) in list.iter().enumerate() {
                let ictx = format!("{key}[{gt_index}]");
                let mut inst = read_gt_entry(entry, &gt_path, &ictx, gt_index, objects)?;
                if let Some(l) = info_list {
                    apply_gt_info(&l[gt_index], &mut inst);
                }
                let mask_name = format!("{im_id:06}_{gt_index:06}.png");
                inst.mask_path = existing(dir.join("mask").join(&mask_name));
                inst.mask_visib_path = existing(dir.join("mask_visib").join(&mask_name));
                instances.push(inst);
            }
        }
        frames.push(FrameInfo {
            scene_id,
            im_id,
            intrinsics,
            depth_scale_mm,
            width,
            height,
            rgb_path,
            depth_path,
            label_path: None,
            instances,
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

/// The instance of a `scene_gt` entry (mm -> m); `ctx` (`3[0]`) heads its field paths.
fn read_gt_entry(
    entry: &SceneGtJson,
    path: &Path,
    ctx: &str,
    gt_index: usize,
    objects: &BTreeMap<u32, ObjectInfo>,
) -> Result<GtInstance> {
    let obj_id = entry.obj_id;
    if !objects.contains_key(&obj_id) {
        return Err(DataError::UnknownObject {
            path: path.to_path_buf(),
            line: None,
            obj_id,
        });
    }
    let r = entry.cam_r_m2c.0;
    let t = mm_to_m(entry.cam_t_m2c.0);
    let pose = Pose::from_row_major(&r, t, ORTHONORMAL_TOLERANCE)
        .map_err(geometry(path, format!("{ctx}.cam_R_m2c")))?;
    Ok(GtInstance::new(obj_id, gt_index, pose))
}

/// Fills boxes, visible fraction and pixel counts from a `scene_gt_info` entry; each field is
/// optional (the pixel counts only as a complete triple).
fn apply_gt_info(entry: &SceneGtInfoJson, inst: &mut GtInstance) {
    if let Some(b) = entry.bbox_obj {
        inst.bbox_obj = Some(b.0);
    }
    if let Some(b) = entry.bbox_visib {
        inst.bbox_visib = Some(b.0);
    }
    if let Some(v) = entry.visib_fract {
        inst.visib_fract = Some(v.0);
    }
    if let (Some(all), Some(valid), Some(visib)) = (
        entry.px_count_all,
        entry.px_count_valid,
        entry.px_count_visib,
    ) {
        inst.px_counts = Some(PxCounts { all, valid, visib });
    }
}

/// Reads a BOP19 targets file: a list of `{im_id, obj_id, inst_count, scene_id}`.
pub fn read_targets(path: &Path) -> Result<Vec<Target>> {
    let entries: Vec<TargetJson> = load_json(path)?;
    Ok(entries
        .into_iter()
        .map(|t| Target {
            scene_id: t.scene_id,
            im_id: t.im_id,
            obj_id: t.obj_id,
            inst_count: t.inst_count,
        })
        .collect())
}

// ---------------------------------------------------------------------------------------------
// Writer

/// Writes a JSON value the way Python's `json.dumps(v, sort_keys=True)` does (`", "` and
/// `": "` separators; serde_json's map keeps keys sorted).
fn dump(v: &Value, out: &mut String) {
    match v {
        Value::Array(a) => {
            out.push('[');
            for (i, x) in a.iter().enumerate() {
                if i > 0 {
                    out.push_str(", ");
                }
                dump(x, out);
            }
            out.push(']');
        }
        Value::Object(m) => {
            out.push('{');
            for (i, (k, x)) in m.iter().enumerate() {
                if i > 0 {
                    out.push_str(", ");
                }
                out.push_str(&Value::String(k.clone()).to_string());
                out.push_str(": ");
                dump(x, out);
            }
            out.push('}');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// A top-level `{ "id": value, ... }` object, one key per line, keys in the given (numeric)
/// order, as bop_toolkit's `save_json` writes scene files.
fn dump_keyed(entries: &BTreeMap<u32, Value>) -> String {
    let mut out = String::from("{\n");
    for (i, (id, v)) in entries.iter().enumerate() {
        let _ = write!(out, "  \"{id}\": ");
        dump(v, &mut out);
        out.push_str(if i + 1 < entries.len() { ",\n" } else { "\n" });
    }
    out.push('}');
    out
}

/// Collects one value per image id; a repeated id is an error (the files are keyed by it).
fn per_image(
    path: &Path,
    frames: &[FrameInfo],
    f: impl Fn(&FrameInfo) -> Value,
) -> Result<BTreeMap<u32, Value>> {
    let mut out = BTreeMap::new();
    for fr in frames {
        if out.insert(fr.im_id, f(fr)).is_some() {
            return Err(DataError::invalid(
                path,
                "im_id",
                format!(
                    "image id {} appears twice (scene files hold one scene)",
                    fr.im_id
                ),
            ));
        }
    }
    Ok(out)
}

/// Writes `models_info.json`: diameter (mm), symmetries (4x4 row-major with translation in
/// mm, continuous axis/offset in mm), and the 3D box from `boxes` (`min_*`, `size_*`, mm).
/// The box is taken from the caller (e.g. [`ModelBox::from_points`] on the loaded mesh, or
/// [`read_model_boxes`] of the source dataset) because [`ObjectInfo`] does not carry it; an
/// object without a box is an error.
pub fn write_models_info(
    path: &Path,
    objects: &BTreeMap<u32, ObjectInfo>,
    boxes: &BTreeMap<u32, ModelBox>,
) -> Result<()> {
    let mut entries = BTreeMap::new();
    for (&id, obj) in objects {
        let b = boxes.get(&id).ok_or_else(|| {
            DataError::invalid(
                path,
                format!("{:?}", id.to_string()),
                format!("no 3D box given for object {id}"),
            )
        })?;
        let mut m = Map::new();
        m.insert("diameter".into(), json!(m_to_mm(obj.diameter_m)));
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            m.insert(format!("min_{axis}"), json!(m_to_mm(b.min_m[k])));
            m.insert(format!("size_{axis}"), json!(m_to_mm(b.size_m[k])));
        }
        if !obj.symmetries.discrete.is_empty() {
            let list: Vec<Value> = obj
                .symmetries
                .discrete
                .iter()
                .map(|s| {
                    let r = s.r_row_major();
                    let t = s.t_array().map(m_to_mm);
                    json!([
                        r[0], r[1], r[2], t[0], r[3], r[4], r[5], t[1], r[6], r[7], r[8], t[2],
                        0.0, 0.0, 0.0, 1.0
                    ])
                })
                .collect();
            m.insert("symmetries_discrete".into(), Value::Array(list));
        }
        if !obj.symmetries.continuous.is_empty() {
            let list: Vec<Value> = obj
                .symmetries
                .continuous
                .iter()
                .map(|c| json!({"axis": c.axis, "offset": c.offset_m.map(m_to_mm)}))
                .collect();
            m.insert("symmetries_continuous".into(), Value::Array(list));
        }
        entries.insert(id, Value::Object(m));
    }
    io::write_atomic(path, dump_keyed(&entries).as_bytes())
}

/// Writes `scene_camera.json` (`cam_K` row-major, `depth_scale`) for the frames of one scene.
pub fn write_scene_camera(path: &Path, frames: &[FrameInfo]) -> Result<()> {
    let entries = per_image(
        path,
        frames,
        |f| json!({"cam_K": f.intrinsics.k_row_major(), "depth_scale": f.depth_scale_mm}),
    )?;
    io::write_atomic(path, dump_keyed(&entries).as_bytes())
}

/// Writes `scene_gt.json` (`cam_R_m2c` row-major, `cam_t_m2c` in mm, `obj_id`) for the frames
/// of one scene, instances in `gt_index` order (their order in the list).
pub fn write_scene_gt(path: &Path, frames: &[FrameInfo]) -> Result<()> {
    let entries = per_image(path, frames, |f| {
        Value::Array(
            f.instances
                .iter()
                .map(|i| {
                    json!({
                        "cam_R_m2c": i.pose.r_row_major(),
                        "cam_t_m2c": i.pose.t_array().map(m_to_mm),
                        "obj_id": i.obj_id,
                    })
                })
                .collect(),
        )
    })?;
    io::write_atomic(path, dump_keyed(&entries).as_bytes())
}

/// Writes `scene_gt_info.json` for the frames of one scene. Each entry holds the fields that
/// are known (`bbox_obj`, `bbox_visib`, `visib_fract`, `px_count_*`); unknown ones are left
/// out, which the reader accepts.
pub fn write_scene_gt_info(path: &Path, frames: &[FrameInfo]) -> Result<()> {
    let entries = per_image(path, frames, |f| {
        Value::Array(
            f.instances
                .iter()
                .map(|i| {
                    let mut m = Map::new();
                    if let Some(b) = i.bbox_obj {
                        m.insert("bbox_obj".into(), json!(b));
                    }
                    if let Some(b) = i.bbox_visib {
                        m.insert("bbox_visib".into(), json!(b));
                    }
                    if let Some(c) = i.px_counts {
                        m.insert("px_count_all".into(), json!(c.all));
                        m.insert("px_count_valid".into(), json!(c.valid));
                        m.insert("px_count_visib".into(), json!(c.visib));
                    }
                    if let Some(v) = i.visib_fract {
                        m.insert("visib_fract".into(), json!(v));
                    }
                    Value::Object(m)
                })
                .collect(),
        )
    })?;
    io::write_atomic(path, dump_keyed(&entries).as_bytes())
}

/// Writes a BOP19 targets file: a list of `{im_id, inst_count, obj_id, scene_id}`, one per
/// line, in the given order.
pub fn write_targets(path: &Path, targets: &[Target]) -> Result<()> {
    let mut out = String::from("[\n");
    for (i, t) in targets.iter().enumerate() {
        out.push_str("  ");
        dump(
            &json!({"im_id": t.im_id, "inst_count": t.inst_count, "obj_id": t.obj_id, "scene_id": t.scene_id}),
            &mut out,
        );
        out.push_str(if i + 1 < targets.len() { ",\n" } else { "\n" });
    }
    out.push(']');
    io::write_atomic(path, out.as_bytes())
}

/// What [`write_bop_split`] writes besides the scene JSON files.
#[derive(Debug, Clone, Copy, Default)]
pub struct BopWriteOptions<'a> {
    /// Copy each frame's rgb, depth and mask files to their BOP names (`rgb/IMID.png|jpg`,
    /// `depth/IMID.png`, `mask[_visib]/IMID_GTID.png`). Files are copied byte for byte, so the
    /// depth keeps its raw units and `depth_scale`.
    pub copy_images: bool,
    /// 3D boxes of the objects: when given, `models/models_info.json` is written (and
    /// `models_eval/models_info.json` too when the dataset's eval models live in a
    /// `models_eval` folder). Model files themselves are never copied.
    pub model_boxes: Option<&'a BTreeMap<u32, ModelBox>>,
}

/// Writes `dataset` as BOP split `split` under `root`: per scene `root/<split>/SSSSSS/`
/// `scene_camera.json`, `scene_gt.json`, `scene_gt_info.json`; the root's `camera.json` (width,
/// height, K and depth_scale) when every frame shares one camera and size; the targets as
/// `root/test_targets_bop19.json` when the split name starts with `test` (other splits use
/// the default targets on reading, so none are written). Images are copied only when
/// `opts.copy_images` is set; YCB-Video labels and ROIs have no BOP counterpart and are not
/// written. Every file is written atomically.
pub fn write_bop_split(
    root: &Path,
    split: &str,
    dataset: &crate::Dataset,
    opts: &BopWriteOptions,
) -> Result<()> {
    let mut scenes: BTreeMap<u32, Vec<FrameInfo>> = BTreeMap::new();
    for f in &dataset.frames {
        scenes.entry(f.scene_id).or_default().push(f.clone());
    }
    for (scene_id, frames) in &scenes {
        let dir = root.join(split).join(format!("{scene_id:06}"));
        write_scene_camera(&dir.join(SCENE_CAMERA), frames)?;
        write_scene_gt(&dir.join(SCENE_GT), frames)?;
        write_scene_gt_info(&dir.join(SCENE_GT_INFO), frames)?;
        if opts.copy_images {
            for f in frames {
                copy_frame_images(&dir, f)?;
            }
        }
    }
    if let Some(first) = dataset.frames.first() {
        let shared = dataset.frames.iter().all(|f| {
            f.intrinsics == first.intrinsics
                && f.depth_scale_mm == first.depth_scale_mm
                && (f.width, f.height) == (first.width, first.height)
        });
        if shared {
            let k = &first.intrinsics;
            let cam = json!({
                "cx": k.cx, "cy": k.cy, "depth_scale": first.depth_scale_mm, "fx": k.fx, "fy": k.fy,
                "height": first.height, "width": first.width,
            });
            let text = serde_json::to_string_pretty(&cam)
                .map_err(|e| DataError::invalid(root.join(CAMERA_JSON), "camera", e.to_string()))?;
            io::write_atomic(&root.join(CAMERA_JSON), text.as_bytes())?;
        }
    }
    if let Some(boxes) = opts.model_boxes {
        write_models_info(
            &root.join(MODELS_DIR).join(MODELS_INFO),
            &dataset.objects,
            boxes,
        )?;
        let eval_in_models_eval = dataset.objects.values().any(|o| {
            o.eval_model_path
                .parent()
                .and_then(|p| p.file_name())
                .is_some_and(|n| n == MODELS_EVAL_DIR)
        });
        if eval_in_models_eval {
            write_models_info(
                &root.join(MODELS_EVAL_DIR).join(MODELS_INFO),
                &dataset.objects,
                boxes,
            )?;
        }
    }
    if split.starts_with("test") {
        write_targets(&root.join(TEST_TARGETS_BOP19), &dataset.targets)?;
    }
    Ok(())
}

fn copy_file(from: &Path, to: &Path) -> Result<()> {
    let bytes = io::read_bytes(from)?;
    io::write_atomic(to, &bytes)
}

fn copy_frame_images(dir: &Path, f: &FrameInfo) -> Result<()> {
    let ext = f
        .rgb_path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("png");
    copy_file(
        &f.rgb_path,
        &dir.join("rgb").join(format!("{:06}.{ext}", f.im_id)),
    )?;
    if let Some(d) = &f.depth_path {
        copy_file(d, &dir.join("depth").join(format!("{:06}.png", f.im_id)))?;
    }
    for inst in &f.instances {
        let name = format!("{:06}_{:06}.png", f.im_id, inst.gt_index);
        if let Some(m) = &inst.mask_path {
            copy_file(m, &dir.join("mask").join(&name))?;
        }
        if let Some(m) = &inst.mask_visib_path {
            copy_file(m, &dir.join("mask_visib").join(&name))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Dataset, DatasetFormat};
    use image::RgbImage;
    use std::fs;

    const R_IDENTITY: &str = "[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]";
    const K: &str = "[500.0, 0.0, 8.0, 0.0, 500.0, 6.0, 0.0, 0.0, 1.0]";

    /// A two-object, one-scene, two-image BOP dataset with 16x12 rgb images.
    fn tiny(root: &Path) {
        let models = root.join("models");
        fs::create_dir_all(&models).unwrap();
        fs::write(
            models.join(MODELS_INFO),
            r#"{"1": {"diameter": 100.0, "min_x": -10, "min_y": -10, "min_z": -10, "size_x": 20, "size_y": 20, "size_z": 20},
                "10": {"diameter": 50.5, "min_x": -1, "min_y": -2, "min_z": -3, "size_x": 2, "size_y": 4, "size_z": 6,
                       "symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 5.0, 0, 0, 0, 1]],
                       "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 10.0]}]}}"#,
        )
        .unwrap();
        let scene = root.join("test/000002");
        fs::create_dir_all(scene.join("rgb")).unwrap();
        fs::create_dir_all(scene.join("mask_visib")).unwrap();
        for im in [3, 17] {
            imageio::write_rgb(
                &scene.join(format!("rgb/{im:06}.png")),
                &RgbImage::new(16, 12),
            )
            .unwrap();
        }
        imageio::write_mask(
            &scene.join("mask_visib/000017_000001.png"),
            &image::GrayImage::new(16, 12),
        )
        .unwrap();
        fs::write(
            scene.join(SCENE_CAMERA),
            format!(r#"{{"17": {{"cam_K": {K}, "depth_scale": 0.1}}, "3": {{"cam_K": {K}, "depth_scale": 0.1}}}}"#),
        )
        .unwrap();
        fs::write(
            scene.join(SCENE_GT),
            format!(
                r#"{{"3": [{{"cam_R_m2c": {R_IDENTITY}, "cam_t_m2c": [1.0, 2.0, 500.0], "obj_id": 1}}],
                   "17": [{{"cam_R_m2c": {R_IDENTITY}, "cam_t_m2c": [0, 0, 400], "obj_id": 1}},
                          {{"cam_R_m2c": {R_IDENTITY}, "cam_t_m2c": [0, 10, 600], "obj_id": 10}},
                          {{"cam_R_m2c": {R_IDENTITY}, "cam_t_m2c": [5, 0, 700], "obj_id": 1}}]}}"#
            ),
        )
        .unwrap();
        let info = r#"{"bbox_obj": [1, 2, 3, 4], "bbox_visib": [1, 2, 3, 3], "px_count_all": 10, "px_count_valid": 9, "px_count_visib": 8, "visib_fract": 0.8}"#;
        fs::write(
            scene.join(SCENE_GT_INFO),
            format!(
                r#"{{"3": [{info}], "17": [{info}, {info}, {{"bbox_obj": [-1, -1, -1, -1]}}]}}"#
            ),
        )
        .unwrap();
    }

    fn open(root: &Path) -> Result<Dataset> {
        Dataset::open(root, None, "test", None)
    }

    fn replace(path: &Path, from: &str, to: &str) {
        let s = fs::read_to_string(path).unwrap();
        assert!(s.contains(from), "{from} not in {}", path.display());
        fs::write(path, s.replacen(from, to, 1)).unwrap();
    }

    #[test]
    fn reads_tiny_dataset_in_metres() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let ds = open(d.path()).unwrap();
        assert_eq!(ds.format, DatasetFormat::Bop);
        assert_eq!(ds.objects.len(), 2);
        let o10 = &ds.objects[&10];
        assert!((o10.diameter_m - 0.0505).abs() < 1e-12);
        assert!(o10.symmetric && !ds.objects[&1].symmetric);
        assert_eq!(o10.symmetries.discrete.len(), 1);
        assert!((o10.symmetries.discrete[0].t.z - 0.005).abs() < 1e-12);
        assert_eq!(o10.symmetries.continuous[0].offset_m, [0.0, 0.0, 0.01]);
        assert_eq!(o10.eval_model_path, d.path().join("models/obj_000010.ply"));
        assert_eq!(o10.eval_model_unit, LengthUnit::Millimetre);

        let ims: Vec<_> = ds.frames.iter().map(|f| (f.scene_id, f.im_id)).collect();
        assert_eq!(ims, vec![(2, 3), (2, 17)], "numeric, not string, order");
        let f = &ds.frames[1];
        assert_eq!((f.width, f.height), (16, 12));
        assert_eq!(f.depth_scale_mm, 0.1);
        assert_eq!(f.intrinsics.fx, 500.0);
        assert!(f.depth_path.is_none());
        assert_eq!(f.instances.len(), 3);
        assert!((f.instances[1].pose.t.z - 0.6).abs() < 1e-12);
        assert_eq!(
            f.instances[0].px_counts,
            Some(PxCounts {
                all: 10,
                valid: 9,
                visib: 8
            })
        );
        assert_eq!(f.instances[2].bbox_obj, Some(EMPTY_BBOX));
        assert_eq!(f.instances[2].visib_fract, None);
        assert!(
            f.instances[1].mask_visib_path.is_some() && f.instances[0].mask_visib_path.is_none()
        );
        // No targets file: every (frame, object) with its instance count.
        let t: Vec<_> = ds
            .targets
            .iter()
            .map(|t| (t.im_id, t.obj_id, t.inst_count))
            .collect();
        assert_eq!(t, vec![(3, 1, 1), (17, 1, 2), (17, 10, 1)]);
    }

    #[test]
    fn targets_file_is_used_and_checked() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let t = vec![Target {
            scene_id: 2,
            im_id: 17,
            obj_id: 10,
            inst_count: 1,
        }];
        write_targets(&d.path().join(TEST_TARGETS_BOP19), &t).unwrap();
        assert_eq!(open(d.path()).unwrap().targets, t);
        // A split not named test* ignores the test targets.
        fs::rename(d.path().join("test"), d.path().join("val")).unwrap();
        assert_eq!(
            Dataset::open(d.path(), None, "val", None)
                .unwrap()
                .targets
                .len(),
            3
        );
        fs::rename(d.path().join("val"), d.path().join("test")).unwrap();

        let bad = d.path().join("my_targets.json");
        write_targets(
            &bad,
            &[Target {
                scene_id: 2,
                im_id: 99,
                obj_id: 1,
                inst_count: 1,
            }],
        )
        .unwrap();
        let e = Dataset::open(d.path(), None, "test", Some(&bad))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my_targets.json: [0]") && e.contains("im_id 99"),
            "{e}"
        );
    }

    #[test]
    fn bad_inputs_name_file_and_field() {
        let cases: &[(&str, &str, &str, &[&str])] = &[
            (
                SCENE_GT,
                "[1.0, 2.0, 500.0]",
                "[1.0, 2.0]",
                &[
                    "scene_gt.json",
                    "3[0].cam_t_m2c",
                    "expected 3 numbers, got 2",
                ],
            ),
            (
                SCENE_GT,
                "\"3\": [{\"cam_R_m2c\": [1.0, 0.0,",
                "\"3\": [{\"cam_R_m2c\": [1.0,",
                &[
                    "scene_gt.json",
                    "3[0].cam_R_m2c",
                    "expected 9 numbers, got 8",
                ],
            ),
            (
                SCENE_GT,
                "\"3\": [{\"cam_R_m2c\": [1.0,",
                "\"3\": [{\"cam_R_m2c\": [1.5,",
                &["scene_gt.json", "3[0].cam_R_m2c", "not orthonormal"],
            ),
            (
                SCENE_GT,
                "\"obj_id\": 10",
                "\"obj_id\": 7",
                &["scene_gt.json", "unknown object id 7"],
            ),
            (
                SCENE_GT,
                ", \"obj_id\": 1}],",
                "}],",
                &["scene_gt.json", "3[0]: missing field `obj_id`"],
            ),
            (
                SCENE_GT,
                "\"17\": [",
                "\"17\" [",
                &["scene_gt.json line 2", "JSON"],
            ),
            (
                SCENE_CAMERA,
                "\"cam_K\"",
                "\"K\"",
                &["scene_camera.json", "17: missing field `cam_K`"],
            ),
            (
                SCENE_GT_INFO,
                "\"bbox_obj\": [-1, -1, -1, -1]",
                "\"bbox_obj\": [-1, -1, -1]",
                &[
                    "scene_gt_info.json",
                    "17[2].bbox_obj",
                    "expected 4 integers",
                ],
            ),
        ];
        for (file, from, to, wants) in cases {
            let d = tempfile::tempdir().unwrap();
            tiny(d.path());
            replace(&d.path().join("test/000002").join(file), from, to);
            let e = open(d.path()).unwrap_err().to_string();
            for w in *wants {
                assert!(e.contains(w), "{w:?} not in {e:?}");
            }
        }
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        replace(
            &d.path().join("models").join(MODELS_INFO),
            "[-1, 0, 0, 0,",
            "[-1, 0, 0, 0, 0,",
        );
        let e = open(d.path()).unwrap_err().to_string();
        assert!(
            e.contains("models_info.json")
                && e.contains("10.symmetries_discrete[0]")
                && e.contains("expected 16"),
            "{e}"
        );
    }

    #[test]
    fn wrong_image_size_from_camera_json_is_caught_by_imageio() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        fs::write(
            d.path().join(CAMERA_JSON),
            r#"{"width": 640, "height": 480}"#,
        )
        .unwrap();
        let ds = open(d.path()).unwrap();
        let f = &ds.frames[0];
        assert_eq!((f.width, f.height), (640, 480));
        let e = imageio::read_rgb(&f.rgb_path, Some((f.width, f.height)))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000003.png") && e.contains("16x12") && e.contains("640x480"),
            "{e}"
        );
    }

    #[test]
    fn write_read_round_trip() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        let ds = open(d.path()).unwrap();
        let boxes = read_model_boxes(&d.path().join("models").join(MODELS_INFO)).unwrap();
        let out = tempfile::tempdir().unwrap();
        let opts = BopWriteOptions {
            copy_images: true,
            model_boxes: Some(&boxes),
        };
        write_bop_split(out.path(), "test", &ds, &opts).unwrap();
        let back = open(out.path()).unwrap();
        assert_eq!(
            read_model_boxes(&out.path().join("models").join(MODELS_INFO)).unwrap(),
            boxes
        );
        assert_eq!(back.frames.len(), ds.frames.len());
        assert_eq!(back.targets, ds.targets);
        for (a, b) in ds.frames.iter().zip(&back.frames) {
            for (ia, ib) in a.instances.iter().zip(&b.instances) {
                assert!((ia.pose.t - ib.pose.t).norm() < 1e-12);
                assert_eq!(ia.pose.r, ib.pose.r);
                assert_eq!(
                    (ia.bbox_obj, ia.bbox_visib, ia.visib_fract, ia.px_counts),
                    (ib.bbox_obj, ib.bbox_visib, ib.visib_fract, ib.px_counts)
                );
                assert_eq!(ia.mask_visib_path.is_some(), ib.mask_visib_path.is_some());
            }
            assert_eq!(
                b.rgb_path.strip_prefix(out.path()).unwrap(),
                a.rgb_path.strip_prefix(d.path()).unwrap()
            );
        }
        assert_eq!(back.objects[&10].symmetries, ds.objects[&10].symmetries);
        assert_eq!(back.objects[&10].diameter_m, ds.objects[&10].diameter_m);

        // Layout as bop_toolkit writes it: numeric key order, one image per line.
        let text = fs::read_to_string(out.path().join("test/000002").join(SCENE_CAMERA)).unwrap();
        assert!(
            text.starts_with("{\n  \"3\": {\"cam_K\": [500.0, 0.0, 8.0,"),
            "{text}"
        );
        assert!(
            text.contains("\"depth_scale\": 0.1},\n  \"17\": "),
            "{text}"
        );
    }

    #[test]
    fn models_eval_is_preferred_for_eval_points() {
        let d = tempfile::tempdir().unwrap();
        tiny(d.path());
        fs::create_dir_all(d.path().join(MODELS_EVAL_DIR)).unwrap();
        fs::copy(
            d.path().join("models").join(MODELS_INFO),
            d.path().join(MODELS_EVAL_DIR).join(MODELS_INFO),
        )
        .unwrap();
        let ds = open(d.path()).unwrap();
        let o = &ds.objects[&1];
        assert_eq!(
            o.eval_model_path,
            d.path().join("models_eval/obj_000001.ply")
        );
        assert_eq!(
            o.mesh_path.as_deref(),
            Some(d.path().join("models/obj_000001.ply").as_path())
        );
    }

    #[test]
    fn model_box_from_points() {
        let b = ModelBox::from_points(&[[0.0, 1.0, -1.0], [2.0, -1.0, 0.5]]).unwrap();
        assert_eq!(b.min_m, [0.0, -1.0, -1.0]);
        assert_eq!(b.size_m, [2.0, 2.0, 1.5]);
        assert!(ModelBox::from_points(&[]).is_none());
    }
}
