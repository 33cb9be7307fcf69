//! Model sets from meshes (issue 13, "Objects from meshes"): a folder of textured meshes of
//! real objects becomes a BOP `models/` folder that synth, training and evaluation read.
//!
//! Input: one sub-folder per object holding its mesh (`textured.obj` + MTL + texture, or a
//! `.ply`), or a flat folder of mesh files; the object's name is the folder name or the file
//! stem. Optional: a transforms file (`name tx ty tz`, metres, `p_model = p_mesh + t`, as
//! `ycb_textured/to_ycbv_frame.txt`), an ids file (one class name per line, id = 1-based line,
//! as DenseFusion's `ycb_classes.txt`) and the list of symmetric ids.
//!
//! Output ([`build_model_set`]): `obj_NNNNNN.ply` (mm, normals, UVs, `comment TextureFile
//! obj_NNNNNN.png`), the texture as `obj_NNNNNN.png`, `models_info.json` (diameter, box and
//! symmetries in mm) and [`MODEL_NAMES`] (id -> name). Every mesh is loaded, checked and
//! repaired before anything is written, and the folder is built beside the target and renamed
//! into place. Run it with `cfpose models`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use cfpose_geom::kdtree::KdTree;
use cfpose_geom::pose::axis_angle;
use cfpose_geom::{ContinuousSymmetry, Pose, Symmetries, Vec3};
use nalgebra::{Matrix3, Vector3};

use crate::dataset::bop::{self, MODELS_INFO, ModelBox};
use crate::dataset::ycbv::{YCBV_CLASSES, YCBV_SYMMETRIC_OBJ_IDS};
use crate::mesh::{LengthUnit, Mesh, PlyEncoding, load_mesh, write_ply_textured};
use crate::synth::{MeshRepairs, model_diameter, output, sanitize_mesh_counted};
use crate::{DataError, ObjectInfo, Result, imageio, io};

/// The names file of a model set: a JSON object `{"1": "002_master_chef_can", ...}`.
pub const MODEL_NAMES: &str = "names.json";
/// The mesh a per-object folder is read from when it holds several (the YCB layout).
pub const PREFERRED_MESH: &str = "textured.obj";
/// Real objects have a bounding-box diagonal between these (metres); `auto` picks the unit
/// that puts the set's median diagonal nearest [`TYPICAL_DIAGONAL_M`] and warns about meshes
/// left outside this range.
pub const OBJECT_DIAGONAL_RANGE_M: (f64, f64) = (0.01, 2.0);
/// The geometric middle of [`OBJECT_DIAGONAL_RANGE_M`].
const TYPICAL_DIAGONAL_M: f64 = 0.141;
/// Share of non-manifold edges (shared by more than two triangles) above which a mesh is
/// rejected.
pub const MAX_NON_MANIFOLD_EDGE_SHARE: f64 = 0.05;
/// A symmetry candidate fits when the median distance from a rotated vertex to the nearest
/// surface sample (vertices, edge midpoints, face centroids) is within this share of the
/// diameter.
pub const SYMMETRY_TOLERANCE_OF_DIAMETER: f64 = 0.02;
/// Angles (degrees) a continuous symmetry must hold at.
const CONTINUOUS_TEST_ANGLES_DEG: [f64; 4] = [30.0, 45.0, 90.0, 180.0];

/// The unit of the input meshes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnitChoice {
    Stated(LengthUnit),
    /// Detected from the bounding-box diagonals (see [`OBJECT_DIAGONAL_RANGE_M`]).
    Auto,
}

impl std::str::FromStr for UnitChoice {
    type Err = String;

    /// `auto` or a [`LengthUnit`] name.
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        if s.trim().eq_ignore_ascii_case("auto") {
            Ok(Self::Auto)
        } else {
            s.parse()
                .map(Self::Stated)
                .map_err(|e| format!("{e}, or auto"))
        }
    }
}

/// What [`build_model_set`] reads and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSetConfig {
    /// Folder of per-object folders or of mesh files.
    pub source: PathBuf,
    /// Optional `name tx ty tz` file (metres).
    pub transforms: Option<PathBuf>,
    /// Optional class-name-per-line file; else ids 1.. in sorted name order.
    pub ids: Option<PathBuf>,
    pub unit: UnitChoice,
    /// Symmetric object ids; `None`: [`YCBV_SYMMETRIC_OBJ_IDS`] when the ids are the
    /// YCB-Video classes, else none.
    pub symmetric_obj_ids: Option<Vec<u32>>,
    /// Replace a non-empty output folder.
    pub overwrite: bool,
}

/// How an object's symmetry was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SymmetryFit {
    /// Not listed as symmetric.
    None,
    /// A continuous rotation about a principal axis fits the geometry.
    Continuous,
    /// This many 180° or 90° turns about principal axes fit.
    Discrete(usize),
    /// Listed as symmetric but no candidate fits: the best one (continuous about the axis
    /// that fitted best) is written so the reader and the evaluation treat it as symmetric.
    Approximate,
}

impl std::fmt::Display for SymmetryFit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::None => f.write_str("no"),
            Self::Continuous => f.write_str("continuous"),
            Self::Discrete(n) => write!(f, "discrete x{n}"),
            Self::Approximate => f.write_str("approx. continuous"),
        }
    }
}

/// One written object.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelEntry {
    pub obj_id: u32,
    pub name: String,
    pub source: PathBuf,
    pub vertices: usize,
    pub faces: usize,
    pub diameter_m: f64,
    pub textured: bool,
    pub symmetry: SymmetryFit,
    pub symmetries: Symmetries,
    pub repairs: MeshRepairs,
    pub non_manifold_edges: usize,
}

/// What [`build_model_set`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSetSummary {
    pub out: PathBuf,
    pub unit: LengthUnit,
    /// True when `unit` was detected (`auto`).
    pub unit_detected: bool,
    pub models: Vec<ModelEntry>,
    pub seconds: f64,
}

/// A mesh found in the source folder.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Source {
    name: String,
    path: PathBuf,
}

/// Builds the model set of `cfg` into `out`.
pub fn build_model_set(cfg: &ModelSetConfig, out: &Path) -> Result<ModelSetSummary> {
    let started = Instant::now();
    check_output(out, cfg.overwrite)?;
    let sources = discover(&cfg.source)?;
    let names: BTreeSet<&str> = sources.iter().map(|s| s.name.as_str()).collect();
    let transforms = match &cfg.transforms {
        Some(p) => Some(check_transforms(p, &read_transforms(p)?, &names)?),
        None => None,
    };
    let ids = match &cfg.ids {
        Some(p) => ids_from_file(p, &names)?,
        None => names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.to_string(), i as u32 + 1))
            .collect(),
    };
    let symmetric: BTreeSet<u32> = match &cfg.symmetric_obj_ids {
        Some(list) => list.iter().copied().collect(),
        None if are_ycbv_classes(&ids) => YCBV_SYMMETRIC_OBJ_IDS.into_iter().collect(),
        None => BTreeSet::new(),
    };
    if let Some(id) = symmetric.iter().find(|id| !ids.values().any(|v| v == *id)) {
        return Err(DataError::Config {
            field: "symmetric".into(),
            reason: format!("object id {id} is not one of the meshes' ids"),
        });
    }

    let mut meshes = Vec::with_capacity(sources.len());
    for s in &sources {
        let mesh = load_mesh(&s.path, LengthUnit::Metre)?;
        if mesh.faces.is_empty() {
            return Err(DataError::invalid(
                &s.path,
                "faces",
                "the mesh has no faces (a point cloud is not a model)",
            ));
        }
        meshes.push(mesh);
    }
    let (unit, unit_detected) = match cfg.unit {
        UnitChoice::Stated(u) => (u, false),
        UnitChoice::Auto => (detect_unit(&cfg.source, &meshes)?, true),
    };
    if unit_detected {
        tracing::info!("{}: unit detected: {unit:?}", cfg.source.display());
    }

    // Load, convert, check and repair everything before writing anything.
    let mut prepared = Vec::with_capacity(sources.len());
    for (s, mut mesh) in sources.iter().zip(meshes) {
        let scale = unit.to_metres();
        let t = transforms
            .as_ref()
            .and_then(|t| t.get(&s.name))
            .copied()
            .unwrap_or([0.0; 3]);
        for v in &mut mesh.vertices_m {
            *v = [0, 1, 2].map(|k| v[k] * scale + t[k]);
        }
        warn_if_not_object_sized(&s.path, &mesh.vertices_m);
        if mesh.normals.is_none() {
            // No normals at all: computed like broken ones (and counted as repairs).
            mesh.normals = Some(vec![[0.0; 3]; mesh.vertices_m.len()]);
        }
        let (mesh, repairs) = sanitize_mesh_counted(mesh, &s.path)?;
        let non_manifold_edges = check_manifold(&mesh, &s.path)?;
        let texture = check_texture(&mesh, &s.path)?;
        let obj_id = *ids.get(&s.name).ok_or_else(|| {
            DataError::invalid(&s.path, "obj_id", format!("no id for {:?}", s.name))
        })?;
        let diameter_m = model_diameter(&mesh.vertices_m);
        let (symmetries, symmetry) = if symmetric.contains(&obj_id) {
            fit_symmetries(&mesh, diameter_m, &s.path)
        } else {
            (Symmetries::default(), SymmetryFit::None)
        };
        prepared.push((
            ModelEntry {
                obj_id,
                name: s.name.clone(),
                source: s.path.clone(),
                vertices: mesh.vertices_m.len(),
                faces: mesh.faces.len(),
                diameter_m,
                textured: texture.is_some(),
                symmetry,
                symmetries,
                repairs,
                non_manifold_edges,
            },
            mesh,
            texture,
        ));
    }
    prepared.sort_by_key(|(e, _, _)| e.obj_id);

    let tmp = output::TempDir::beside(out, "models-tmp")?;
    write_set(&tmp.path, out, &prepared)?;
    commit(out, tmp)?;
    Ok(ModelSetSummary {
        out: out.to_path_buf(),
        unit,
        unit_detected,
        models: prepared.into_iter().map(|(e, _, _)| e).collect(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Refuses an output that is a file, or a non-empty folder unless `overwrite`.
fn check_output(out: &Path, overwrite: bool) -> Result<()> {
    if !out.exists() {
        return Ok(());
    }
    if !out.is_dir() {
        return Err(DataError::invalid(
            out,
            "output",
            "exists and is not a folder",
        ));
    }
    let empty = std::fs::read_dir(out)
        .map_err(|e| DataError::io(out, e))?
        .next()
        .is_none();
    if !empty && !overwrite {
        return Err(DataError::invalid(
            out,
            "output",
            "is not empty; pass --overwrite to replace it",
        ));
    }
    Ok(())
}

fn is_mesh_file(p: &Path) -> bool {
    p.is_file()
        && p.extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .is_some_and(|e| e == "obj" || e == "ply")
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| DataError::io(dir, e))?
        .map(|e| e.map(|e| e.path()).map_err(|e| DataError::io(dir, e)))
        .collect::<Result<_>>()?;
    v.sort();
    Ok(v)
}

/// The meshes of `dir`: one per sub-folder that holds one (named by the folder) and every
/// mesh file at the top (named by its stem).
fn discover(dir: &Path) -> Result<Vec<Source>> {
    let mut out: Vec<Source> = Vec::new();
    for p in sorted_entries(dir)? {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if p.is_dir() {
            let meshes: Vec<PathBuf> = sorted_entries(&p)?
                .into_iter()
                .filter(|q| is_mesh_file(q))
                .collect();
            let pick = match meshes.as_slice() {
                [] => {
                    tracing::warn!("{}: no .obj or .ply mesh; skipped", p.display());
                    continue;
                }
                [one] => one.clone(),
                many => many
                    .iter()
                    .find(|q| q.file_name().is_some_and(|n| n == PREFERRED_MESH))
                    .cloned()
                    .ok_or_else(|| {
                        DataError::invalid(
                            &p,
                            "mesh",
                            format!(
                                "{} meshes and none is {PREFERRED_MESH}; keep one per folder",
                                many.len()
                            ),
                        )
                    })?,
            };
            out.push(Source { name, path: pick });
        } else if is_mesh_file(&p) {
            let stem = p
                .file_stem()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            out.push(Source {
                name: stem,
                path: p,
            });
        }
    }
    let mut seen = BTreeSet::new();
    for s in &out {
        if !seen.insert(&s.name) {
            return Err(DataError::invalid(
                &s.path,
                "name",
                format!("object name {:?} appears twice (folder and file)", s.name),
            ));
        }
    }
    if out.is_empty() {
        return Err(DataError::invalid(
            dir,
            "meshes",
            "no .obj or .ply meshes here or in its sub-folders",
        ));
    }
    Ok(out)
}

/// One line of a transforms file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransformLine {
    /// Metres, `p_model = p_mesh + t_m`.
    pub t_m: Vec3,
    /// 1-based line number.
    pub line: usize,
}

/// Parses a transforms file: `#` comment lines and blank lines are skipped; every other line
/// is `name tx ty tz [more columns ignored]` in metres.
pub fn parse_transforms(text: &str, path: &Path) -> Result<BTreeMap<String, TransformLine>> {
    let mut out = BTreeMap::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let cols: Vec<&str> = trimmed.split_ascii_whitespace().collect();
        let [name, tx, ty, tz, ..] = cols.as_slice() else {
            return Err(DataError::parse(
                path,
                Some(line),
                "columns",
                format!("expected `name tx ty tz`, got {} column(s)", cols.len()),
            ));
        };
        let mut t = [0.0; 3];
        for (k, (axis, s)) in ["tx", "ty", "tz"].iter().zip([tx, ty, tz]).enumerate() {
            t[k] = s
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    DataError::parse(
                        path,
                        Some(line),
                        *axis,
                        format!("{name}: {s:?} is not a finite number"),
                    )
                })?;
        }
        let entry = TransformLine { t_m: t, line };
        if let Some(prev) = out.insert(name.to_string(), entry) {
            return Err(DataError::parse(
                path,
                Some(line),
                "name",
                format!("{name:?} is already given on line {}", prev.line),
            ));
        }
    }
    Ok(out)
}

fn read_transforms(path: &Path) -> Result<BTreeMap<String, TransformLine>> {
    parse_transforms(&io::read_text(path)?, path)
}

/// Every transform names a mesh and every mesh has a transform.
fn check_transforms(
    path: &Path,
    lines: &BTreeMap<String, TransformLine>,
    names: &BTreeSet<&str>,
) -> Result<BTreeMap<String, Vec3>> {
    if let Some((name, l)) = lines.iter().find(|(n, _)| !names.contains(n.as_str())) {
        return Err(DataError::parse(
            path,
            Some(l.line),
            "name",
            format!("{name:?} has no mesh in the source folder"),
        ));
    }
    if let Some(name) = names.iter().find(|n| !lines.contains_key(**n)) {
        return Err(DataError::parse(
            path,
            None,
            "name",
            format!("no line for mesh {name:?}"),
        ));
    }
    Ok(lines.iter().map(|(n, l)| (n.clone(), l.t_m)).collect())
}

/// Parses an ids file: one class name per line, id = 1-based line number; blank lines at the
/// end are ignored, anywhere else they are an error (they would shift the ids silently).
pub fn parse_ids(text: &str, path: &Path) -> Result<BTreeMap<String, u32>> {
    let lines: Vec<&str> = text.trim_end().lines().collect();
    let mut out = BTreeMap::new();
    for (i, raw) in lines.iter().enumerate() {
        let line = i + 1;
        let name = raw.trim();
        if name.is_empty() {
            return Err(DataError::parse(
                path,
                Some(line),
                "name",
                "blank line (ids are line numbers, so it would shift the ids after it)",
            ));
        }
        let id = u32::try_from(line).map_err(|_| {
            DataError::parse(path, Some(line), "name", "too many lines for u32 ids")
        })?;
        if out.insert(name.to_string(), id).is_some() {
            return Err(DataError::parse(
                path,
                Some(line),
                "name",
                format!("{name:?} is listed twice"),
            ));
        }
    }
    Ok(out)
}

/// The ids of the meshes from an ids file; meshes it does not list are an error.
fn ids_from_file(path: &Path, names: &BTreeSet<&str>) -> Result<BTreeMap<String, u32>> {
    let all = parse_ids(&io::read_text(path)?, path)?;
    let missing: Vec<&str> = names
        .iter()
        .copied()
        .filter(|n| !all.contains_key(*n))
        .collect();
    if !missing.is_empty() {
        return Err(DataError::invalid(
            path,
            "name",
            format!("meshes not listed: {}", missing.join(", ")),
        ));
    }
    Ok(all
        .into_iter()
        .filter(|(n, _)| names.contains(n.as_str()))
        .collect())
}

/// True when every name sits at its YCB-Video class id.
fn are_ycbv_classes(ids: &BTreeMap<String, u32>) -> bool {
    !ids.is_empty()
        && ids.iter().all(|(name, &id)| {
            (id as usize)
                .checked_sub(1)
                .and_then(|i| YCBV_CLASSES.get(i))
                .is_some_and(|c| c == name)
        })
}

fn bbox_diagonal(vertices: &[Vec3]) -> f64 {
    ModelBox::from_points(vertices).map_or(0.0, |b| {
        (b.size_m[0].powi(2) + b.size_m[1].powi(2) + b.size_m[2].powi(2)).sqrt()
    })
}

/// The unit that puts the median bounding-box diagonal (in file units) nearest
/// [`TYPICAL_DIAGONAL_M`] on a log scale; an error when even that leaves it outside
/// [`OBJECT_DIAGONAL_RANGE_M`].
fn detect_unit(source: &Path, meshes: &[Mesh]) -> Result<LengthUnit> {
    let mut diagonals: Vec<f64> = meshes
        .iter()
        .map(|m| bbox_diagonal(&m.vertices_m))
        .collect();
    diagonals.sort_by(f64::total_cmp);
    let median = diagonals.get(diagonals.len() / 2).copied().unwrap_or(0.0);
    let (lo, hi) = OBJECT_DIAGONAL_RANGE_M;
    let best = [
        LengthUnit::Metre,
        LengthUnit::Centimetre,
        LengthUnit::Millimetre,
    ]
    .into_iter()
    .min_by(|a, b| {
        let off = |u: &LengthUnit| (median * u.to_metres() / TYPICAL_DIAGONAL_M).ln().abs();
        off(a).total_cmp(&off(b))
    })
    .unwrap_or(LengthUnit::Metre);
    let d = median * best.to_metres();
    if !(lo..=hi).contains(&d) {
        return Err(DataError::invalid(
            source,
            "unit",
            format!(
                "cannot detect the unit: the median bounding-box diagonal is {median} file \
                 units, outside {lo}-{hi} m in m, cm and mm; pass --unit"
            ),
        ));
    }
    Ok(best)
}

fn warn_if_not_object_sized(path: &Path, vertices_m: &[Vec3]) {
    let d = bbox_diagonal(vertices_m);
    let (lo, hi) = OBJECT_DIAGONAL_RANGE_M;
    if !(lo..=hi).contains(&d) {
        tracing::warn!(
            "{}: bounding-box diagonal {:.4} m is outside {lo}-{hi} m (wrong unit?)",
            path.display(),
            d
        );
    }
}

/// Counts the edges shared by more than two triangles. Scanned meshes often hold a few (a
/// fin or a doubled sliver where the scan was closed), which render and evaluate fine, so
/// they only warn; more than [`MAX_NON_MANIFOLD_EDGE_SHARE`] of the edges means the file is
/// not a surface (a triangle soup, faces written twice) and is an error.
pub fn check_manifold(mesh: &Mesh, path: &Path) -> Result<usize> {
    let mut edges: BTreeMap<(u32, u32), u32> = BTreeMap::new();
    for f in &mesh.faces {
        for (a, b) in [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])] {
            *edges.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let bad = edges.values().filter(|&&c| c > 2).count();
    if bad == 0 {
        return Ok(0);
    }
    let share = bad as f64 / edges.len() as f64;
    if share > MAX_NON_MANIFOLD_EDGE_SHARE {
        return Err(DataError::invalid(
            path,
            "faces",
            format!(
                "{bad} of {} edges ({:.1} %) are shared by more than two triangles \
                 (more than {:.0} %: not a surface)",
                edges.len(),
                share * 100.0,
                MAX_NON_MANIFOLD_EDGE_SHARE * 100.0
            ),
        ));
    }
    tracing::warn!(
        "{}: {bad} of {} edges are shared by more than two triangles (non-manifold)",
        path.display(),
        edges.len()
    );
    Ok(bad)
}

/// A texture the mesh names must exist and decode, and needs UVs; returns its path.
fn check_texture(mesh: &Mesh, path: &Path) -> Result<Option<PathBuf>> {
    let Some(tex) = &mesh.texture_path else {
        return Ok(None);
    };
    let field = if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("obj"))
    {
        "map_Kd"
    } else {
        "TextureFile"
    };
    if !tex.is_file() {
        return Err(DataError::invalid(
            path,
            field,
            format!("texture {} does not exist", tex.display()),
        ));
    }
    if mesh.uvs.is_none() {
        return Err(DataError::invalid(
            path,
            "uvs",
            format!("texture {} named but no texture coordinates", tex.display()),
        ));
    }
    imageio::read_rgb(tex, None)?;
    Ok(Some(tex.clone()))
}

/// Principal axes (columns) and the centroid of the vertices.
fn principal_axes(vertices: &[Vec3]) -> (Matrix3<f64>, Vector3<f64>) {
    let n = vertices.len().max(1) as f64;
    let c = vertices
        .iter()
        .fold(Vector3::zeros(), |acc, v| acc + Vector3::from(*v))
        / n;
    let mut cov = Matrix3::zeros();
    for v in vertices {
        let d = Vector3::from(*v) - c;
        cov += d * d.transpose();
    }
    let axes = nalgebra::SymmetricEigen::new(cov / n).eigenvectors;
    // The box centre in the principal frame: unlike the centroid, it does not lean towards
    // where the scan put more vertices (a can's textured label, its seams).
    let mut centre = c;
    for k in 0..3 {
        let a = axes.column(k).into_owned();
        let (lo, hi) = vertices
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                let p = (Vector3::from(*v) - c).dot(&a);
                (lo.min(p), hi.max(p))
            });
        centre += a * ((lo + hi) / 2.0);
    }
    (axes, centre)
}

/// Median distance from each vertex turned by `pose` to the nearest surface sample of `tree`.
fn turn_residual(tree: &KdTree, vertices: &[Vec3], pose: &Pose) -> f64 {
    let turned = pose.transform_all(vertices);
    let mut d: Vec<f64> = tree
        .nearest_each(&turned)
        .map(|(_, d2)| d2.sqrt())
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(f64::INFINITY)
}

/// The vertices, the edge midpoints and the face centroids: a denser sampling of the surface
/// than the vertices alone, so a turned vertex that lands between vertices still finds a
/// near sample.
fn surface_samples(mesh: &Mesh) -> Vec<Vec3> {
    let v = &mesh.vertices_m;
    let mut out = v.clone();
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| v[i as usize]);
        let mid = |p: Vec3, q: Vec3| [0, 1, 2].map(|k| (p[k] + q[k]) / 2.0);
        out.extend([mid(a, b), mid(b, c), mid(c, a)]);
        out.push([0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0));
    }
    out
}

/// Candidate symmetry frames of a mesh: its principal axes about their box centre, and the
/// file's own axes about the bounding-box centre (scanned models are often written
/// axis-aligned, and a can's two nearly equal principal moments leave its principal axes
/// ill-defined).
fn candidate_frames(vertices: &[Vec3]) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let mut out = vec![principal_axes(vertices)];
    if let Some(b) = ModelBox::from_points(vertices) {
        let centre = Vector3::from([0, 1, 2].map(|k| b.min_m[k] + b.size_m[k] / 2.0));
        out.push((Matrix3::identity(), centre));
    }
    out
}

/// A turn by `deg` about `axis` through `centre`.
fn turn(axis: Vector3<f64>, centre: Vector3<f64>, deg: f64) -> Pose {
    let r = axis_angle(axis.into(), deg.to_radians());
    Pose::new(r, centre - r * centre)
}

/// The symmetries of an object listed as symmetric, found on its geometry over the
/// [`candidate_frames`]: a continuous rotation about a candidate axis when turns of
/// [`CONTINUOUS_TEST_ANGLES_DEG`] all fit (see [`SYMMETRY_TOLERANCE_OF_DIAMETER`]); else the
/// 180° (and 90°) turns about the axes of the frame where most fit; else, with a warning, the
/// continuous rotation about the axis that fitted best, so the object is still treated as
/// symmetric (ADD-S, and MSSD over those turns).
fn fit_symmetries(mesh: &Mesh, diameter_m: f64, path: &Path) -> (Symmetries, SymmetryFit) {
    let v = &mesh.vertices_m;
    let tree = KdTree::new(&surface_samples(mesh));
    let tol = SYMMETRY_TOLERANCE_OF_DIAMETER * diameter_m;
    let frames = candidate_frames(v);
    let mut best: Option<(f64, Vector3<f64>, Vector3<f64>)> = None;
    for (axes, c) in &frames {
        for k in 0..3 {
            let axis = axes.column(k).into_owned();
            let worst = CONTINUOUS_TEST_ANGLES_DEG
                .iter()
                .map(|&deg| turn_residual(&tree, v, &turn(axis, *c, deg)))
                .fold(0.0, f64::max);
            tracing::debug!(
                "{}: continuous about {:?}: worst residual {:.2} mm",
                path.display(),
                axis.as_slice(),
                worst * 1e3
            );
            if best.is_none_or(|(b, _, _)| worst < b) {
                best = Some((worst, axis, *c));
            }
        }
    }
    let continuous = |axis: Vector3<f64>, c: Vector3<f64>| Symmetries {
        discrete: Vec::new(),
        continuous: vec![ContinuousSymmetry {
            axis: axis.into(),
            offset_m: c.into(),
        }],
    };
    if let Some((_, axis, c)) = best.filter(|(w, _, _)| *w <= tol) {
        return (continuous(axis, c), SymmetryFit::Continuous);
    }
    let mut discrete: Vec<Pose> = Vec::new();
    for (axes, c) in &frames {
        let mut found = Vec::new();
        for k in 0..3 {
            let axis = axes.column(k).into_owned();
            let half = turn(axis, *c, 180.0);
            let r = turn_residual(&tree, v, &half);
            tracing::debug!(
                "{}: 180 about {:?}: {:.2} mm",
                path.display(),
                axis.as_slice(),
                r * 1e3
            );
            if r <= tol {
                found.push(half);
                if turn_residual(&tree, v, &turn(axis, *c, 90.0)) <= tol {
                    found.push(turn(axis, *c, 90.0));
                    found.push(turn(axis, *c, 270.0));
                }
            }
        }
        if found.len() > discrete.len() {
            discrete = found;
        }
    }
    if !discrete.is_empty() {
        let n = discrete.len();
        return (
            Symmetries {
                discrete,
                continuous: Vec::new(),
            },
            SymmetryFit::Discrete(n),
        );
    }
    let (worst, axis, c) = best.unwrap_or((f64::INFINITY, Vector3::z(), Vector3::zeros()));
    tracing::warn!(
        "{}: listed as symmetric but no rotation fits within {:.1} mm (best: continuous \
         about {:?}, {:.1} mm); writing that continuous symmetry so it is evaluated as \
         symmetric",
        path.display(),
        tol * 1e3,
        axis.as_slice(),
        worst * 1e3
    );
    (continuous(axis, c), SymmetryFit::Approximate)
}

/// `obj_NNNNNN` of an id.
fn file_stem(obj_id: u32) -> String {
    format!("obj_{obj_id:06}")
}

/// Writes the set into `dir` (the temporary folder); `final_dir` is where it will live.
fn write_set(
    dir: &Path,
    final_dir: &Path,
    prepared: &[(ModelEntry, Mesh, Option<PathBuf>)],
) -> Result<()> {
    let mut infos = BTreeMap::new();
    let mut boxes = BTreeMap::new();
    let mut names = serde_json::Map::new();
    for (entry, mesh, texture) in prepared {
        let stem = file_stem(entry.obj_id);
        let ply = dir.join(format!("{stem}.ply"));
        let png = format!("{stem}.png");
        match texture {
            Some(src) => {
                copy_texture(src, &dir.join(&png))?;
                write_ply_textured(&ply, mesh, LengthUnit::Millimetre, PlyEncoding::Ascii, &png)?;
            }
            None => crate::mesh::write_ply(&ply, mesh, LengthUnit::Millimetre, PlyEncoding::Ascii)?,
        }
        if let Some(b) = ModelBox::from_points(&mesh.vertices_m) {
            boxes.insert(entry.obj_id, b);
        }
        let final_ply = final_dir.join(format!("{stem}.ply"));
        infos.insert(
            entry.obj_id,
            ObjectInfo {
                obj_id: entry.obj_id,
                name: entry.name.clone(),
                diameter_m: entry.diameter_m,
                symmetric: entry.symmetries.is_symmetric(),
                symmetries: entry.symmetries.clone(),
                eval_model_path: final_ply.clone(),
                eval_model_unit: LengthUnit::Millimetre,
                mesh_path: Some(final_ply),
            },
        );
        names.insert(
            entry.obj_id.to_string(),
            serde_json::Value::String(entry.name.clone()),
        );
    }
    bop::write_models_info(&dir.join(MODELS_INFO), &infos, &boxes)?;
    let text = serde_json::to_string_pretty(&serde_json::Value::Object(names))
        .map_err(|e| DataError::invalid(dir.join(MODEL_NAMES), "names", e.to_string()))?;
    io::write_atomic(&dir.join(MODEL_NAMES), format!("{text}\n").as_bytes())
}

/// A PNG texture is copied as is; another format is decoded and written as PNG.
fn copy_texture(src: &Path, dst: &Path) -> Result<()> {
    if src
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        std::fs::copy(src, dst).map_err(|e| DataError::io(dst, e))?;
        Ok(())
    } else {
        imageio::write_rgb(dst, &imageio::read_rgb(src, None)?)
    }
}

/// Moves the finished temporary folder to `out`, replacing what was there.
fn commit(out: &Path, tmp: output::TempDir) -> Result<()> {
    if out.exists() {
        let old = output::sibling(out, "models-old");
        output::rename(out, &old)?;
        if let Err(e) = output::rename(&tmp.path, out) {
            // Put the previous folder back; the temporary is removed by its guard.
            let _ = output::rename(&old, out);
            return Err(e);
        }
        tmp.keep();
        std::fs::remove_dir_all(&old).map_err(|e| DataError::io(&old, e))
    } else {
        output::rename(&tmp.path, out)?;
        tmp.keep();
        Ok(())
    }
}

/// Reads a [`MODEL_NAMES`] file: id -> name.
pub fn read_model_names(path: &Path) -> Result<BTreeMap<u32, String>> {
    let text = io::read_text(path)?;
    let raw: BTreeMap<String, String> = serde_json::from_str(&text)
        .map_err(|e| DataError::parse(path, Some(e.line()), "JSON", e.to_string()))?;
    raw.into_iter()
        .map(|(k, v)| {
            k.parse::<u32>()
                .map(|id| (id, v))
                .map_err(|_| DataError::invalid(path, format!("{k:?}"), "key is not an object id"))
        })
        .collect()
}

#[cfg(test)]
mod tests;
