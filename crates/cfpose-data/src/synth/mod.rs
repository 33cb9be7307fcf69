//! Synthetic RGB-D training and test data (issue 3, "Scene sampler"): objects on a textured
//! table seen from random viewpoints, rendered by [`crate::render`], degraded by a sensor
//! model, and written as a BOP scenewise dataset with full ground truth.
//!
//! A scene is a fixed arrangement (objects, distractors, table, background); its frames are
//! views of it (camera, light, colour gain), as in BOP. Every random draw comes from a
//! ChaCha8 generator seeded from `(seed, scene)` or `(seed, scene, frame)`, so the output is
//! byte-identical for a given seed whatever the thread count.
//!
//! Run it with `cfpose synth`; speed: `cargo bench -p cfpose-data --bench synth`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cfpose_geom::{Intrinsics, Symmetries, Vec3};
use image::RgbImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dataset::bop::{
    self, BopWriteOptions, MODELS_DIR, MODELS_EVAL_DIR, MODELS_INFO, ModelBox, SCENE_CAMERA,
    SCENE_GT, SCENE_GT_INFO, TEST_TARGETS_BOP19,
};
use crate::mesh::{LengthUnit, Mesh, PlyEncoding, load_mesh, write_ply};
use crate::model_set::{MODEL_NAMES, read_model_names};
use crate::objects::BuiltinObject;
use crate::render::{DEFAULT_ALBEDO, Shading};
use crate::{
    DataError, Dataset, DatasetFormat, FrameInfo, GtInstance, MM_PER_M, ObjectInfo, Result, Target,
    imageio,
};

pub mod frame;
pub mod output;
pub mod realism;
pub mod scene;
pub mod sensor;

pub use output::{CONTACT_SHEET, PngCompression};
pub use realism::{CameraPreset, IntrinsicsJitter, LightsConfig, SpecularConfig};
pub use sensor::SensorConfig;

/// BOP's visibility tolerance for the bop19 rule (metres along the ray).
pub const VISIB_DELTA_M: f64 = 0.015;
/// Instances at least this visible become BOP19 test targets.
pub const TARGET_MIN_VISIB_FRACT: f64 = 0.1;
/// Millimetres per raw depth unit (0.1 mm, as YCB-V): 6.5 m of range in 16 bits.
pub const DEFAULT_DEPTH_SCALE_MM: f64 = 0.1;
/// Focal length of the default camera per pixel of image width (572.4 px at 640, LineMOD).
const DEFAULT_FOCAL_PER_WIDTH: f64 = 572.4 / 640.0;
/// Models with more vertices get their diameter from extreme points along fixed directions.
const EXACT_DIAMETER_MAX_VERTICES: usize = 6000;
/// Directions for the approximate diameter.
const DIAMETER_DIRECTIONS: usize = 256;
/// Twice the area (m^2) below which a triangle is degenerate.
const DEGENERATE_AREA2_M2: f64 = 1e-14;
/// Normal given to a vertex whose normal must be recomputed but that no face touches.
const FALLBACK_NORMAL: Vec3 = [0.0, 0.0, 1.0];
/// Scenes sampled and rendered per parallel batch (bounds memory for huge runs).
const SCENES_PER_BATCH: usize = 16;

/// How objects are posed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Placement {
    /// Resting on the table in one of the mesh's stable resting poses
    /// ([`crate::mesh::resting`]: a facet of its convex hull under its centre of mass, drawn
    /// by how likely a dropped object ends on it; half the time the one nearest the model's
    /// -z, the natural upright of BOP and YCB-Video models), a random turn about the up axis.
    #[default]
    Resting,
    /// Resting on the table on a random face of its bounding box (half the time model -z),
    /// a random turn about the up axis: the placement before stable poses, kept by
    /// [`SynthConfig::plain`].
    Table,
    /// Random rotation, floating above the table.
    FreeFloating,
}

/// Everything that shapes a synthetic dataset. The defaults turn on the domain randomisation
/// of issue 13 (random lights and highlights, procedural backgrounds, intrinsics jitter, the
/// sensor's colour errors and material-dependent depth holes); [`SynthConfig::plain`] is the
/// look before it. Fields missing from a serialised config take the defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthConfig {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub scenes: u32,
    pub frames_per_scene: u32,
    pub seed: u64,
    /// BOP split folder (`train`, `test`, ...); `test*` splits get `test_targets_bop19.json`.
    pub split: String,
    /// Annotated objects per scene, inclusive range.
    pub objects_per_frame: (usize, usize),
    /// Unannotated distractor primitives per scene, inclusive range.
    pub distractors: (usize, usize),
    pub placement: Placement,
    /// Radius of the disc objects are placed in, metres.
    pub scene_radius_m: f64,
    /// Camera elevation above the table, degrees.
    pub elevation_deg: (f64, f64),
    /// Camera distance to the scene centre, metres.
    pub distance_m: (f64, f64),
    /// Largest camera roll about the optical axis, degrees.
    pub max_roll_deg: f64,
    /// Per-channel colour gain drawn from `1 +- color_gain`.
    pub color_gain: f64,
    pub sensor: SensorConfig,
    /// Millimetres per raw depth unit.
    pub depth_scale_mm: f64,
    /// bop19 visibility tolerance, metres.
    pub visib_delta_m: f64,
    /// Render frames in parallel on the rayon pool.
    pub parallel_frames: bool,
    /// Let the rasteriser split one frame across threads too (off when frames run in
    /// parallel: that already fills the cores).
    pub parallel_render: bool,
    pub png_compression: PngCompression,
    /// Random coloured lights per frame; `None`: one white directional light and a grey
    /// ambient term (the plain look).
    pub lights: Option<LightsConfig>,
    /// Random Blinn–Phong highlights per surface; `None`: Lambert shading only.
    pub specular: Option<SpecularConfig>,
    /// Random procedural textures (noise, stripes, checker, wood) on the table, the far
    /// background and most distractors; false: the plain table textures, a noisy gradient
    /// behind and flat-coloured distractors.
    pub procedural_background: bool,
    /// Per-frame jitter of `intrinsics`, written per frame to `scene_camera.json`; `None`:
    /// every frame uses `intrinsics`.
    pub intrinsics_jitter: Option<IntrinsicsJitter>,
}

/// Intrinsics of the default camera for an image size: LineMOD's focal length scaled to the
/// width, principal point at the image centre.
pub fn default_intrinsics(width: u32, height: u32) -> Intrinsics {
    let f = DEFAULT_FOCAL_PER_WIDTH * f64::from(width);
    Intrinsics {
        fx: f,
        fy: f,
        cx: (f64::from(width) - 1.0) / 2.0,
        cy: (f64::from(height) - 1.0) / 2.0,
    }
}

impl Default for SynthConfig {
    fn default() -> Self {
        let (width, height) = (640, 480);
        Self {
            width,
            height,
            intrinsics: default_intrinsics(width, height),
            scenes: 1,
            frames_per_scene: 10,
            seed: 0,
            split: "train".into(),
            objects_per_frame: (4, 7),
            distractors: (1, 4),
            placement: Placement::Resting,
            scene_radius_m: 0.2,
            elevation_deg: (15.0, 70.0),
            distance_m: (0.5, 0.9),
            max_roll_deg: 10.0,
            color_gain: 0.12,
            sensor: SensorConfig::default(),
            depth_scale_mm: DEFAULT_DEPTH_SCALE_MM,
            visib_delta_m: VISIB_DELTA_M,
            parallel_frames: true,
            parallel_render: false,
            png_compression: PngCompression::Fast,
            lights: Some(LightsConfig::default()),
            specular: Some(SpecularConfig::default()),
            procedural_background: true,
            intrinsics_jitter: Some(IntrinsicsJitter::default()),
        }
    }
}

impl SynthConfig {
    /// The default configuration without the domain randomisation of issue 13: one white
    /// light, Lambert shading, plain table textures and background, fixed intrinsics and
    /// [`SensorConfig::plain`]. It renders byte for byte what the generator rendered before.
    pub fn plain() -> Self {
        Self::default().without_randomisation()
    }

    /// This configuration with every issue-13 element switched off (camera, sizes and counts
    /// kept; stable resting poses become box faces again, free floating stays).
    pub fn without_randomisation(self) -> Self {
        Self {
            placement: match self.placement {
                Placement::Resting => Placement::Table,
                other => other,
            },
            lights: None,
            specular: None,
            procedural_background: false,
            intrinsics_jitter: None,
            sensor: self.sensor.without_randomisation(),
            ..self
        }
    }

    /// This configuration seen through `preset`: its image size, intrinsics and viewpoint
    /// distances.
    pub fn with_camera(self, preset: CameraPreset) -> Self {
        match preset {
            CameraPreset::Default => Self {
                intrinsics: default_intrinsics(self.width, self.height),
                ..self
            },
            CameraPreset::Ycbv => Self {
                width: realism::YCBV_SIZE.0,
                height: realism::YCBV_SIZE.1,
                intrinsics: realism::YCBV_INTRINSICS,
                distance_m: realism::YCBV_DISTANCE_M,
                ..self
            },
        }
    }

    /// Checks the fields `generate` relies on; the error names the field (as it is spelt in
    /// the serialised config).
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, reason: String| Err(DataError::invalid(path, field, reason));
        let range = |(lo, hi): (f64, f64)| lo.is_finite() && hi.is_finite() && lo <= hi;
        if self.width == 0 || self.height == 0 {
            return bad("width/height", "the image size must be at least 1x1".into());
        }
        if self.scenes == 0 || self.frames_per_scene == 0 {
            return bad(
                "scenes/frames_per_scene",
                "scenes and frames must all be at least 1".into(),
            );
        }
        let k = &self.intrinsics;
        if ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0 {
            return bad(
                "intrinsics",
                format!("fx, fy must be > 0 and all finite: {k:?}"),
            );
        }
        if !range(self.distance_m) || self.distance_m.0 <= 0.0 {
            return bad(
                "distance_m",
                format!("must be 0 < MIN <= MAX metres, got {:?}", self.distance_m),
            );
        }
        if !range(self.elevation_deg) {
            return bad(
                "elevation_deg",
                format!("must be MIN <= MAX, got {:?}", self.elevation_deg),
            );
        }
        if !(self.color_gain.is_finite() && (0.0..1.0).contains(&self.color_gain)) {
            return bad(
                "color_gain",
                format!("must be in [0, 1), got {}", self.color_gain),
            );
        }
        if let Err((field, reason)) = self.sensor.validate() {
            return bad(field, reason);
        }
        if let Some(l) = &self.lights {
            if l.count.0 < 1 || l.count.0 > l.count.1 || l.count.1 > realism::MAX_LIGHTS {
                return bad(
                    "lights.count",
                    format!(
                        "must be 1 <= MIN <= MAX <= {}, got {:?}",
                        realism::MAX_LIGHTS,
                        l.count
                    ),
                );
            }
            if !(0.0..=1.0).contains(&l.point_probability) {
                return bad(
                    "lights.point_probability",
                    format!("is a probability in [0, 1], got {}", l.point_probability),
                );
            }
            for (field, r) in [
                ("lights.point_distance_m", l.point_distance_m),
                ("lights.temperature_k", l.temperature_k),
                ("lights.strength", l.strength),
                ("lights.ambient", l.ambient),
            ] {
                if !range(r) || r.0 < 0.0 {
                    return bad(field, format!("must be 0 <= MIN <= MAX, got {r:?}"));
                }
            }
            if !(l.tint.is_finite() && (0.0..1.0).contains(&l.tint)) {
                return bad("lights.tint", format!("must be in [0, 1), got {}", l.tint));
            }
        }
        if let Some(sp) = &self.specular {
            if !(0.0..=1.0).contains(&sp.probability) {
                return bad(
                    "specular.probability",
                    format!("is a probability in [0, 1], got {}", sp.probability),
                );
            }
            if !range(sp.strength) || sp.strength.0 < 0.0 {
                return bad(
                    "specular.strength",
                    format!("must be 0 <= MIN <= MAX, got {:?}", sp.strength),
                );
            }
            let (lo, hi) = sp.shininess_log2;
            if lo > hi || hi > crate::render::MAX_SHININESS_LOG2 {
                return bad(
                    "specular.shininess_log2",
                    format!(
                        "must be MIN <= MAX <= {}, got {:?}",
                        crate::render::MAX_SHININESS_LOG2,
                        sp.shininess_log2
                    ),
                );
            }
        }
        if let Some(j) = &self.intrinsics_jitter {
            if !(j.focal_fraction.is_finite() && (0.0..0.5).contains(&j.focal_fraction)) {
                return bad(
                    "intrinsics_jitter.focal_fraction",
                    format!("must be in [0, 0.5), got {}", j.focal_fraction),
                );
            }
            if !(j.principal_px.is_finite() && j.principal_px >= 0.0) {
                return bad(
                    "intrinsics_jitter.principal_px",
                    format!("must be finite and >= 0 pixels, got {}", j.principal_px),
                );
            }
        }
        Ok(())
    }
}

/// An object the sampler can place: a built-in or a user mesh.
#[derive(Debug, Clone)]
pub struct SynthObject {
    pub obj_id: u32,
    pub name: String,
    /// Metres, model frame.
    pub mesh: Mesh,
    pub symmetries: Symmetries,
    /// Texture for the mesh's UVs, when it has one that loaded.
    pub texture: Option<RgbImage>,
}

impl SynthObject {
    /// How the renderer colours it: texture, else vertex colours, else a flat grey.
    pub fn shading(&self) -> Shading<'_> {
        match (&self.texture, &self.mesh.uvs, &self.mesh.colors) {
            (Some(t), Some(_), _) => Shading::Texture(t),
            (_, _, Some(_)) => Shading::VertexColors,
            _ => Shading::Flat(DEFAULT_ALBEDO),
        }
    }

    /// From a built-in object.
    pub fn from_builtin(b: BuiltinObject) -> Self {
        Self {
            obj_id: b.obj_id,
            name: b.name.to_string(),
            mesh: b.mesh,
            symmetries: b.symmetries,
            texture: b.texture,
        }
    }
}

/// The built-in set as synth objects.
pub fn builtin_synth_objects() -> Vec<SynthObject> {
    crate::objects::builtin_objects()
        .into_iter()
        .map(SynthObject::from_builtin)
        .collect()
}

/// What [`sanitize_mesh_counted`] changed in a mesh.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MeshRepairs {
    /// Degenerate triangles (repeated index or near-zero area) dropped.
    pub dropped_faces: usize,
    /// Vertex normals that were not finite or zero, recomputed from the adjacent faces.
    pub recomputed_normals: usize,
}

impl MeshRepairs {
    /// True when nothing changed.
    pub fn is_empty(&self) -> bool {
        self.dropped_faces == 0 && self.recomputed_normals == 0
    }
}

impl std::fmt::Display for MeshRepairs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        let mut parts = Vec::new();
        if self.dropped_faces > 0 {
            parts.push(format!("{} degenerate face(s) dropped", self.dropped_faces));
        }
        if self.recomputed_normals > 0 {
            parts.push(format!("{} normal(s) recomputed", self.recomputed_normals));
        }
        f.write_str(&parts.join(", "))
    }
}

/// [`sanitize_mesh_counted`] without the counts (the warning is still logged).
pub fn sanitize_mesh(mesh: Mesh, path: &Path) -> Result<Mesh> {
    sanitize_mesh_counted(mesh, path).map(|(m, _)| m)
}

/// Checks a loaded mesh before anything is rendered or written: non-finite vertices,
/// out-of-range indices and non-finite UVs are errors naming the file; degenerate triangles
/// are dropped and normals that are not finite or zero (the google_16k OBJs of the tuna can,
/// mug and large clamp hold `vn nan nan nan`) are recomputed from the adjacent faces, with one
/// warning counting both; a mesh left with no faces is an error.
pub fn sanitize_mesh_counted(mut mesh: Mesh, path: &Path) -> Result<(Mesh, MeshRepairs)> {
    if let Some(i) = mesh
        .vertices_m
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(DataError::invalid(
            path,
            "vertices",
            format!("vertex {i} is not finite: {:?}", mesh.vertices_m[i]),
        ));
    }
    if let Some(i) = mesh
        .uvs
        .as_ref()
        .and_then(|uv| uv.iter().position(|t| t.iter().any(|c| !c.is_finite())))
    {
        return Err(DataError::invalid(
            path,
            "uvs",
            format!("texture coordinate {i} is not finite"),
        ));
    }
    let n = mesh.vertices_m.len();
    if let Some(f) = mesh
        .faces
        .iter()
        .find(|f| f.iter().any(|&i| i as usize >= n))
    {
        return Err(DataError::invalid(
            path,
            "faces",
            format!("face {f:?} indexes past {n} vertices"),
        ));
    }
    let before = mesh.faces.len();
    let v = &mesh.vertices_m;
    mesh.faces.retain(|f| {
        let area2 = norm(face_cross(v, f));
        f[0] != f[1] && f[1] != f[2] && f[0] != f[2] && area2 > DEGENERATE_AREA2_M2
    });
    let mut repairs = MeshRepairs {
        dropped_faces: before - mesh.faces.len(),
        recomputed_normals: 0,
    };
    if mesh.faces.is_empty() {
        return Err(DataError::invalid(
            path,
            "faces",
            if before == 0 {
                "the mesh has no faces (a point cloud cannot be rendered)".to_string()
            } else {
                format!("all {before} triangles are degenerate")
            },
        ));
    }
    repairs.recomputed_normals = repair_normals(&mut mesh);
    if !repairs.is_empty() {
        tracing::warn!("{}: repaired: {repairs}", path.display());
    }
    Ok((mesh, repairs))
}

/// Twice the area vector of face `f` (edge cross product).
fn face_cross(v: &[Vec3], f: &[u32; 3]) -> Vec3 {
    let [a, b, c] = f.map(|i| v[i as usize]);
    let (e1, e2) = (
        [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
        [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
    );
    [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ]
}

fn norm(v: Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Replaces every normal that is not finite or has zero length by the area-weighted mean of
/// the adjacent faces' normals (the unnormalised cross products weigh by area); a vertex no
/// face touches gets [`FALLBACK_NORMAL`]. Returns how many were replaced.
fn repair_normals(mesh: &mut Mesh) -> usize {
    let Some(normals) = mesh.normals.as_mut() else {
        return 0;
    };
    let bad: Vec<bool> = normals
        .iter()
        .map(|n| !n.iter().all(|c| c.is_finite()) || norm(*n) == 0.0)
        .collect();
    let count = bad.iter().filter(|&&b| b).count();
    if count == 0 {
        return 0;
    }
    let mut sums = vec![[0.0; 3]; normals.len()];
    for f in &mesh.faces {
        if !f.iter().any(|&i| bad[i as usize]) {
            continue;
        }
        let c = face_cross(&mesh.vertices_m, f);
        for &i in f {
            let s = &mut sums[i as usize];
            for k in 0..3 {
                s[k] += c[k];
            }
        }
    }
    for (i, n) in normals.iter_mut().enumerate() {
        if bad[i] {
            let len = norm(sums[i]);
            *n = if len > 0.0 {
                sums[i].map(|c| c / len)
            } else {
                FALLBACK_NORMAL
            };
        }
    }
    count
}

/// Loads every `.ply` and `.obj` in `dir` (sorted by name) as objects, converting `unit` to
/// metres. Files named `obj_NNNNNN.*` keep id NNNNNN; the others are numbered 1.. in order.
/// A texture that is missing or cannot be read, or a texture without UVs, falls back to
/// vertex colours (or a flat colour) with a warning.
///
/// When `dir` is a BOP `models/` folder (e.g. one written by `cfpose models`), its
/// `models_info.json` gives the objects' symmetries and its [`MODEL_NAMES`] file their names;
/// an object either file does not list keeps no symmetry and its file stem.
pub fn load_object_dir(dir: &Path, unit: LengthUnit) -> Result<Vec<SynthObject>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| DataError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .map(|e| e.to_string_lossy().to_ascii_lowercase())
                    .is_some_and(|e| e == "ply" || e == "obj")
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DataError::invalid(
            dir,
            "objects",
            "no .ply or .obj meshes in this folder",
        ));
    }
    let named_ids: Vec<Option<u32>> = files
        .iter()
        .map(|p| {
            p.file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.strip_prefix("obj_"))
                .and_then(|s| s.parse().ok())
        })
        .collect();
    let all_named = named_ids.iter().all(Option::is_some);
    let info_path = dir.join(MODELS_INFO);
    let symmetries = if info_path.is_file() {
        bop::read_models_info_symmetries(&info_path)?
    } else {
        BTreeMap::new()
    };
    let names_path = dir.join(MODEL_NAMES);
    let names = if names_path.is_file() {
        read_model_names(&names_path)?
    } else {
        BTreeMap::new()
    };
    let mut out = Vec::with_capacity(files.len());
    let mut seen = std::collections::BTreeSet::new();
    for (i, path) in files.iter().enumerate() {
        let mesh = sanitize_mesh(load_mesh(path, unit)?, path)?;
        let obj_id = match named_ids[i] {
            Some(id) if all_named => id,
            _ => i as u32 + 1,
        };
        if !seen.insert(obj_id) {
            return Err(DataError::invalid(
                path,
                "obj_id",
                format!("object id {obj_id} appears twice"),
            ));
        }
        let texture = load_texture(&mesh, path);
        let name = names.get(&obj_id).cloned().unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| format!("obj_{obj_id:06}"))
        });
        out.push(SynthObject {
            obj_id,
            name,
            mesh,
            symmetries: symmetries.get(&obj_id).cloned().unwrap_or_default(),
            texture,
        });
    }
    Ok(out)
}

fn load_texture(mesh: &Mesh, path: &Path) -> Option<RgbImage> {
    let tex = mesh.texture_path.as_ref()?;
    let fallback = if mesh.colors.is_some() {
        "vertex colours"
    } else {
        "a flat colour"
    };
    if mesh.uvs.is_none() {
        tracing::warn!(
            "{}: texture {} but no UVs; using {fallback}",
            path.display(),
            tex.display()
        );
        return None;
    }
    match imageio::read_rgb(tex, None) {
        Ok(img) => Some(img),
        Err(e) => {
            tracing::warn!(
                "{}: texture unusable ({e}); using {fallback}",
                path.display()
            );
            None
        }
    }
}

/// Largest vertex distance: exact for small models, else exact among the extreme vertices
/// along [`DIAMETER_DIRECTIONS`] fixed directions (within a fraction of a percent).
pub fn model_diameter(vertices: &[Vec3]) -> f64 {
    if vertices.len() <= EXACT_DIAMETER_MAX_VERTICES {
        return cfpose_geom::model::diameter(vertices);
    }
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut picks = Vec::with_capacity(2 * DIAMETER_DIRECTIONS);
    for i in 0..DIAMETER_DIRECTIONS {
        // Fibonacci sphere directions.
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / DIAMETER_DIRECTIONS as f64;
        let r = (1.0 - z * z).sqrt();
        let d = [
            r * (golden * i as f64).cos(),
            r * (golden * i as f64).sin(),
            z,
        ];
        let proj = |v: &Vec3| v[0] * d[0] + v[1] * d[1] + v[2] * d[2];
        let (mut lo, mut hi) = (0, 0);
        for (k, v) in vertices.iter().enumerate() {
            if proj(v) < proj(&vertices[lo]) {
                lo = k;
            }
            if proj(v) > proj(&vertices[hi]) {
                hi = k;
            }
        }
        picks.push(vertices[lo]);
        picks.push(vertices[hi]);
    }
    cfpose_geom::model::diameter(&picks)
}

/// What to do when the output folder already holds something.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutputMode {
    /// Refuse a non-empty folder.
    #[default]
    Create,
    /// Add scenes after the existing ones (same objects required).
    Append,
    /// Replace the folder.
    Overwrite,
}

/// What a run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSummary {
    pub frames: usize,
    pub instances: usize,
    /// Mean `visib_fract` over the instances (0 when none).
    pub mean_visib_fract: f64,
    pub seconds: f64,
    /// First and last scene id written.
    pub scene_ids: (u32, u32),
    pub contact_sheet: PathBuf,
}

impl SynthSummary {
    /// Frames per second of wall time.
    pub fn frames_per_second(&self) -> f64 {
        if self.seconds > 0.0 {
            self.frames as f64 / self.seconds
        } else {
            0.0
        }
    }
}

/// The generator of a scene (`frame = None`) or of one frame.
/// One annotated object of an [`ExampleFrame`].
#[derive(Debug, Clone)]
pub struct ExampleInstance {
    pub obj_id: u32,
    /// Model -> camera, metres.
    pub pose: cfpose_geom::Pose,
    /// Visible pixels (row-major).
    pub mask: Vec<bool>,
}

/// A frame of the built-in objects rendered in memory, with its annotations.
#[derive(Debug, Clone)]
pub struct ExampleFrame {
    pub frame: crate::sample::FrameImages,
    pub intrinsics: Intrinsics,
    pub instances: Vec<ExampleInstance>,
}

/// Renders one `width`×`height` frame of the built-in objects (ids 1..=9) with the plain
/// ([`SynthConfig::plain`]) scene settings and `objects` annotated objects, without writing files: the frame the API
/// examples, tests and benchmarks run on.
pub fn example_frame(width: u32, height: u32, objects: usize, seed: u64) -> Result<ExampleFrame> {
    let synth_objects = builtin_synth_objects();
    // The plain look: the frame downstream tests and benchmarks were tuned on.
    let cfg = SynthConfig {
        width,
        height,
        intrinsics: default_intrinsics(width, height),
        objects_per_frame: (objects, objects),
        seed,
        ..SynthConfig::plain()
    };
    let mut rng = rng_for(seed, 0, None);
    let resting = scene::resting_poses_of(&synth_objects, &cfg);
    let scene = scene::sample_scene(&mut rng, &synth_objects, &resting, &cfg);
    let mut rng = rng_for(seed, 0, Some(0));
    let view = scene::sample_view(&mut rng, &scene, &cfg);
    let fr = frame::render_frame(
        &synth_objects,
        &scene,
        &view,
        &cfg,
        &sensor::GaussTable::new(),
        &mut rng,
    );
    let depth_m = imageio::depth_to_metres(&fr.depth, cfg.depth_scale_mm);
    Ok(ExampleFrame {
        frame: crate::sample::FrameImages::new(fr.rgb, depth_m)?,
        intrinsics: fr.intrinsics,
        instances: fr
            .instances
            .into_iter()
            .map(|i| ExampleInstance {
                obj_id: i.obj_id,
                pose: i.pose,
                mask: i.mask_visib.pixels().map(|p| p[0] != 0).collect(),
            })
            .collect(),
    })
}

pub fn rng_for(seed: u64, scene_id: u32, frame: Option<u32>) -> ChaCha8Rng {
    let f = frame.map_or(u64::MAX, u64::from);
    ChaCha8Rng::seed_from_u64(crate::seed::mix(&[seed, u64::from(scene_id), f]))
}

fn is_dataset(dir: &Path) -> bool {
    dir.join(MODELS_DIR).join(MODELS_INFO).is_file()
}

fn is_empty_dir(dir: &Path) -> Result<bool> {
    Ok(std::fs::read_dir(dir)
        .map_err(|e| DataError::io(dir, e))?
        .next()
        .is_none())
}

fn object_infos(root: &Path, objects: &[SynthObject]) -> BTreeMap<u32, ObjectInfo> {
    objects
        .iter()
        .map(|o| {
            let file = format!("obj_{:06}.ply", o.obj_id);
            (
                o.obj_id,
                ObjectInfo {
                    obj_id: o.obj_id,
                    name: o.name.clone(),
                    diameter_m: model_diameter(&o.mesh.vertices_m),
                    symmetric: o.symmetries.is_symmetric(),
                    symmetries: o.symmetries.clone(),
                    eval_model_path: root.join(MODELS_EVAL_DIR).join(&file),
                    eval_model_unit: LengthUnit::Millimetre,
                    mesh_path: Some(root.join(MODELS_DIR).join(&file)),
                },
            )
        })
        .collect()
}

/// Writes `models/` (full mesh with colours and UVs) and `models_eval/` (geometry only), in
/// millimetres, plus both `models_info.json`.
fn write_models(
    root: &Path,
    objects: &[SynthObject],
    infos: &BTreeMap<u32, ObjectInfo>,
) -> Result<()> {
    let mut boxes = BTreeMap::new();
    for o in objects {
        let file = format!("obj_{:06}.ply", o.obj_id);
        let ply = root.join(MODELS_DIR).join(&file);
        match (&o.texture, &o.mesh.uvs) {
            // BOP's way: the texture beside the PLY, named by a `TextureFile` comment, so the
            // model set renders (and colours its surface samples) as the frames were drawn.
            (Some(tex), Some(_)) => {
                let png = format!("obj_{:06}.png", o.obj_id);
                imageio::write_rgb(&root.join(MODELS_DIR).join(&png), tex)?;
                crate::mesh::write_ply_textured(
                    &ply,
                    &o.mesh,
                    LengthUnit::Millimetre,
                    PlyEncoding::Ascii,
                    &png,
                )?;
            }
            _ => write_ply(&ply, &o.mesh, LengthUnit::Millimetre, PlyEncoding::Ascii)?,
        }
        let eval = Mesh {
            vertices_m: o.mesh.vertices_m.clone(),
            faces: o.mesh.faces.clone(),
            ..Mesh::default()
        };
        write_ply(
            &root.join(MODELS_EVAL_DIR).join(&file),
            &eval,
            LengthUnit::Millimetre,
            PlyEncoding::BinaryLittleEndian,
        )?;
        if let Some(b) = ModelBox::from_points(&o.mesh.vertices_m) {
            boxes.insert(o.obj_id, b);
        }
    }
    for dir in [MODELS_DIR, MODELS_EVAL_DIR] {
        bop::write_models_info(&root.join(dir).join(MODELS_INFO), infos, &boxes)?;
    }
    Ok(())
}

/// Checks that an existing dataset has the same objects (ids and diameters) before appending.
fn check_same_objects(out: &Path, infos: &BTreeMap<u32, ObjectInfo>) -> Result<()> {
    let existing = bop::read_objects(out)?;
    let same = existing.len() == infos.len()
        && existing.iter().zip(infos).all(|((ia, a), (ib, b))| {
            ia == ib && (a.diameter_m - b.diameter_m).abs() * MM_PER_M < 1e-3
        });
    if same {
        Ok(())
    } else {
        Err(DataError::invalid(
            out,
            "objects",
            "cannot append: the dataset holds different objects (ids or diameters differ)",
        ))
    }
}

/// BOP19 targets of `frames`: instances with `visib_fract >= TARGET_MIN_VISIB_FRACT`, one
/// target per (scene, image, object) with their count.
pub fn targets_of(frames: &[FrameInfo]) -> Vec<Target> {
    let mut counts: BTreeMap<(u32, u32, u32), u32> = BTreeMap::new();
    for f in frames {
        for i in &f.instances {
            if i.visib_fract.unwrap_or(0.0) >= TARGET_MIN_VISIB_FRACT {
                *counts.entry((f.scene_id, f.im_id, i.obj_id)).or_default() += 1;
            }
        }
    }
    counts
        .into_iter()
        .map(|((scene_id, im_id, obj_id), inst_count)| Target {
            scene_id,
            im_id,
            obj_id,
            inst_count,
        })
        .collect()
}

/// Generates the dataset into `out`. `on_frame` is called once per finished frame (from any
/// thread), for progress reporting.
pub fn generate(
    out: &Path,
    objects: &[SynthObject],
    cfg: &SynthConfig,
    mode: OutputMode,
    on_frame: &(dyn Fn() + Sync),
) -> Result<SynthSummary> {
    let started = Instant::now();
    if objects.is_empty() {
        return Err(DataError::invalid(out, "objects", "no objects to place"));
    }
    cfg.validate(out)?;
    let exists = out.exists();
    if exists && !out.is_dir() {
        return Err(DataError::invalid(
            out,
            "output",
            "exists and is not a folder",
        ));
    }
    let occupied = exists && !is_empty_dir(out)?;
    if occupied && mode == OutputMode::Create {
        let what = if is_dataset(out) {
            "already holds a dataset"
        } else {
            "is not empty"
        };
        return Err(DataError::invalid(
            out,
            "output",
            format!("{what}; pass --append to add scenes or --overwrite to replace it"),
        ));
    }
    let appending = mode == OutputMode::Append && occupied;
    if appending && !is_dataset(out) {
        return Err(DataError::invalid(
            out,
            "output",
            "cannot append: no models/models_info.json here",
        ));
    }

    let tmp = output::TempDir::beside(out, "synth-tmp")?;
    let final_infos = object_infos(out, objects);
    let first_scene = if appending {
        check_same_objects(out, &final_infos)?;
        let split_dir = out.join(&cfg.split);
        if split_dir.is_dir() {
            crate::dataset::numeric_subdirs(&split_dir)?
                .last()
                .map_or(0, |(id, _)| id + 1)
        } else {
            0
        }
    } else {
        0
    };
    let last_scene = first_scene + cfg.scenes - 1;
    let gauss = sensor::GaussTable::new();

    let resting = scene::resting_poses_of(objects, cfg);
    // Render in batches of scenes; frames of a batch run in parallel.
    let mut frames: Vec<FrameInfo> = Vec::new();
    let mut sheet_tiles: Vec<RgbImage> = Vec::new();
    let scene_ids: Vec<u32> = (first_scene..=last_scene).collect();
    for batch in scene_ids.chunks(SCENES_PER_BATCH) {
        // Each scene has its own generator, so sampling them in parallel changes nothing but
        // the time (procedural textures make a scene cost a few frames' worth).
        let sample = |&s: &u32| {
            let mut rng = rng_for(cfg.seed, s, None);
            (s, scene::sample_scene(&mut rng, objects, &resting, cfg))
        };
        let scenes: Vec<(u32, scene::Scene)> = if cfg.parallel_frames {
            batch.par_iter().map(sample).collect()
        } else {
            batch.iter().map(sample).collect()
        };
        for (s, _) in &scenes {
            output::create_scene_dirs(&tmp.path.join(&cfg.split).join(format!("{s:06}")))?;
        }
        let jobs: Vec<(usize, u32)> = (0..scenes.len())
            .flat_map(|i| (0..cfg.frames_per_scene).map(move |f| (i, f)))
            .collect();
        let want_tiles = output::CONTACT_SHEET_FRAMES.saturating_sub(sheet_tiles.len());
        let run =
            |(job, &(i, im_id)): (usize, &(usize, u32))| -> Result<(FrameInfo, Option<RgbImage>)> {
                let (scene_id, sc) = (&scenes[i].0, &scenes[i].1);
                let mut rng = rng_for(cfg.seed, *scene_id, Some(im_id));
                let view = scene::sample_view(&mut rng, sc, cfg);
                let fr = frame::render_frame(objects, sc, &view, cfg, &gauss, &mut rng);
                let dir = tmp.path.join(&cfg.split).join(format!("{scene_id:06}"));
                output::write_frame_images(&dir, im_id, &fr, cfg.png_compression)?;
                let tile = (job < want_tiles).then(|| output::outlined(&fr));
                let info = frame_info(*scene_id, im_id, cfg, &dir, &fr);
                on_frame();
                Ok((info, tile))
            };
        let results: Vec<Result<(FrameInfo, Option<RgbImage>)>> = if cfg.parallel_frames {
            jobs.par_iter().enumerate().map(run).collect()
        } else {
            jobs.iter().enumerate().map(run).collect()
        };
        for r in results {
            let (info, tile) = r?;
            frames.push(info);
            sheet_tiles.extend(tile);
        }
    }

    // Ground truth, models and the contact sheet into the temporary folder.
    let tmp_infos = object_infos(&tmp.path, objects);
    let mut targets = targets_of(&frames);
    let split_is_test = cfg.split.starts_with("test");
    if appending && split_is_test {
        let existing = out.join(TEST_TARGETS_BOP19);
        if existing.is_file() {
            let mut old = bop::read_targets(&existing)?;
            old.extend(targets);
            targets = old;
        }
    }
    let dataset = Dataset {
        root: tmp.path.clone(),
        format: DatasetFormat::Bop,
        split: cfg.split.clone(),
        objects: tmp_infos.clone(),
        frames: frames.clone(),
        targets: targets.clone(),
    };
    if appending {
        let mut by_scene: BTreeMap<u32, Vec<FrameInfo>> = BTreeMap::new();
        for f in &frames {
            by_scene.entry(f.scene_id).or_default().push(f.clone());
        }
        for (s, fs) in &by_scene {
            let dir = tmp.path.join(&cfg.split).join(format!("{s:06}"));
            bop::write_scene_camera(&dir.join(SCENE_CAMERA), fs)?;
            bop::write_scene_gt(&dir.join(SCENE_GT), fs)?;
            bop::write_scene_gt_info(&dir.join(SCENE_GT_INFO), fs)?;
        }
    } else {
        write_models(&tmp.path, objects, &tmp_infos)?;
        let boxes: BTreeMap<u32, ModelBox> = objects
            .iter()
            .filter_map(|o| ModelBox::from_points(&o.mesh.vertices_m).map(|b| (o.obj_id, b)))
            .collect();
        bop::write_bop_split(
            &tmp.path,
            &cfg.split,
            &dataset,
            &BopWriteOptions {
                copy_images: false,
                model_boxes: Some(&boxes),
            },
        )?;
    }
    let sheet = output::contact_sheet(&sheet_tiles);
    output::write_rgb_png(&tmp.path.join(CONTACT_SHEET), &sheet, cfg.png_compression)?;

    commit(
        out,
        tmp,
        &cfg.split,
        &scene_ids,
        appending,
        split_is_test,
        &targets,
    )?;

    let instances: Vec<f64> = frames
        .iter()
        .flat_map(|f| f.instances.iter().map(|i| i.visib_fract.unwrap_or(0.0)))
        .collect();
    Ok(SynthSummary {
        frames: frames.len(),
        instances: instances.len(),
        mean_visib_fract: if instances.is_empty() {
            0.0
        } else {
            instances.iter().sum::<f64>() / instances.len() as f64
        },
        seconds: started.elapsed().as_secs_f64(),
        scene_ids: (first_scene, last_scene),
        contact_sheet: out.join(CONTACT_SHEET),
    })
}

/// Moves the finished temporary folder into place.
fn commit(
    out: &Path,
    tmp: output::TempDir,
    split: &str,
    scene_ids: &[u32],
    appending: bool,
    split_is_test: bool,
    targets: &[Target],
) -> Result<()> {
    if appending {
        let split_dir = out.join(split);
        std::fs::create_dir_all(&split_dir).map_err(|e| DataError::io(&split_dir, e))?;
        for s in scene_ids {
            let name = format!("{s:06}");
            output::rename(&tmp.path.join(split).join(&name), &split_dir.join(&name))?;
        }
        if split_is_test {
            bop::write_targets(&out.join(TEST_TARGETS_BOP19), targets)?;
        }
        output::rename(&tmp.path.join(CONTACT_SHEET), &out.join(CONTACT_SHEET))?;
        return Ok(());
    }
    if out.exists() {
        let old = output::sibling(out, "synth-old");
        output::rename(out, &old)?;
        if let Err(e) = output::rename(&tmp.path, out) {
            // Put the previous dataset back; the temporary is removed by its guard.
            let _ = output::rename(&old, out);
            return Err(e);
        }
        tmp.keep();
        std::fs::remove_dir_all(&old).map_err(|e| DataError::io(&old, e))?;
    } else {
        output::rename(&tmp.path, out)?;
        tmp.keep();
    }
    Ok(())
}

/// The annotations of a finished frame as the BOP writer takes them.
fn frame_info(
    scene_id: u32,
    im_id: u32,
    cfg: &SynthConfig,
    dir: &Path,
    fr: &frame::Frame,
) -> FrameInfo {
    FrameInfo {
        scene_id,
        im_id,
        intrinsics: fr.intrinsics,
        depth_scale_mm: cfg.depth_scale_mm,
        width: cfg.width,
        height: cfg.height,
        rgb_path: dir.join(format!("rgb/{im_id:06}.png")),
        depth_path: Some(dir.join(format!("depth/{im_id:06}.png"))),
        label_path: None,
        instances: fr
            .instances
            .iter()
            .enumerate()
            .map(|(gt_index, i)| GtInstance {
                obj_id: i.obj_id,
                gt_index,
                pose: i.pose,
                bbox_obj: Some(i.bbox_obj),
                bbox_visib: Some(i.bbox_visib),
                visib_fract: Some(i.visib_fract),
                mask_path: None,
                mask_visib_path: None,
                px_counts: Some(i.px_counts),
            })
            .collect(),
        rois: Vec::new(),
    }
}

#[cfg(test)]
mod tests;
