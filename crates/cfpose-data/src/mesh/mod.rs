//! Triangle meshes and point models: PLY (ASCII and binary, either byte order), OBJ, YCB
//! `points.xyz`. The unit of a file is stated by the caller at load and converted to metres.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use cfpose_geom::Vec3;
use serde::{Deserialize, Serialize};

use crate::{DataError, Result};

/// The length unit a mesh file is written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LengthUnit {
    Metre,
    Centimetre,
    Millimetre,
}

impl LengthUnit {
    /// Metres per file unit.
    pub fn to_metres(self) -> f64 {
        match self {
            Self::Metre => 1.0,
            Self::Centimetre => 0.01,
            Self::Millimetre => 0.001,
        }
    }
}

/// The spellings [`LengthUnit::from_str`] accepts, listed in its error.
const LENGTH_UNIT_NAMES: &str = "m, metre, meter, metres, meters, cm, centimetre, centimeter, centimetres, centimeters, \
     mm, millimetre, millimeter, millimetres, millimeters";

impl FromStr for LengthUnit {
    type Err = String;

    /// Parses a unit name, case-insensitively (`"mm"`, `"Metre"`, `"centimeters"`, ...).
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "m" | "metre" | "meter" | "metres" | "meters" => Ok(Self::Metre),
            "cm" | "centimetre" | "centimeter" | "centimetres" | "centimeters" => {
                Ok(Self::Centimetre)
            }
            "mm" | "millimetre" | "millimeter" | "millimetres" | "millimeters" => {
                Ok(Self::Millimetre)
            }
            _ => Err(format!(
                "unknown length unit {s:?}; expected one of: {LENGTH_UNIT_NAMES}"
            )),
        }
    }
}

/// A mesh or point model in metres. Faces index `vertices_m`; per-vertex attributes, when
/// present, have one entry per vertex.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    pub vertices_m: Vec<Vec3>,
    /// Unit normals per vertex.
    pub normals: Option<Vec<Vec3>>,
    /// 8-bit RGB per vertex.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Texture coordinates per vertex (u right, v up, as OBJ writes them).
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Triangles (polygons are fanned into triangles at load).
    pub faces: Vec<[u32; 3]>,
    /// Texture image named by the file (OBJ `map_Kd`), when there is one; it may not exist.
    pub texture_path: Option<PathBuf>,
}

/// What [`Mesh::surface_samples`] draws: points on the surface, the outward normal of the
/// face each lies on, and its colour when the mesh has one (texture through the UVs, else the
/// vertex colours), all in the same order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SurfaceSamples {
    /// Metres, model frame.
    pub points: Vec<Vec3>,
    /// Unit face normals (by the winding: outward for a closed mesh wound counter-clockwise);
    /// zero for a point model.
    pub normals: Vec<Vec3>,
    /// 8-bit RGB per point, `None` for a mesh without texture or vertex colours.
    pub colours: Option<Vec<[u8; 3]>>,
}

impl Mesh {
    /// `n` points spread uniformly over the surface (area-weighted triangles, uniform
    /// barycentric coordinates), the same for the same `seed`: the dense model an ICP matches
    /// depth against, where a box's vertices are only its corners. A point model (no faces,
    /// or only degenerate ones) gives its vertices, at most `n`, evenly spread over the list.
    pub fn surface_points(&self, n: usize, seed: u64) -> Vec<Vec3> {
        self.surface_samples(n, seed, None).points
    }

    /// [`Self::surface_points`] (the same points for the same `seed`) with each point's face
    /// normal and colour: `texture` sampled bilinearly through the interpolated UVs when the
    /// mesh has UVs, else the interpolated vertex colours, else none. What the appearance
    /// check of `cfpose_geom::turns` compares with the camera's colours.
    pub fn surface_samples(
        &self,
        n: usize,
        seed: u64,
        texture: Option<&image::RgbImage>,
    ) -> SurfaceSamples {
        use rand::{Rng, SeedableRng};
        let v = &self.vertices_m;
        let mut cumulative = Vec::with_capacity(self.faces.len());
        let mut total = 0.0;
        for f in &self.faces {
            let [a, b, c] = f.map(|i| v.get(i as usize).copied().unwrap_or([f64::NAN; 3]));
            let area = 0.5 * norm(cross(sub(b, a), sub(c, a)));
            if area.is_finite() {
                total += area;
            }
            cumulative.push(total);
        }
        // Per-vertex attributes of another length than the vertices are ignored, as the
        // renderer ignores them.
        let uvs = self.uvs.as_ref().filter(|u| u.len() == v.len());
        let vertex_colours = self.colors.as_ref().filter(|c| c.len() == v.len());
        let texture = texture.filter(|_| uvs.is_some());
        if total <= 0.0 || n == 0 {
            let step = v.len().div_ceil(n.max(1)).max(1);
            let pick: Vec<usize> = (0..v.len()).step_by(step).take(n).collect();
            return SurfaceSamples {
                points: pick.iter().map(|&i| v[i]).collect(),
                normals: vec![[0.0; 3]; pick.len()],
                colours: vertex_colours.map(|c| pick.iter().map(|&i| c[i]).collect()),
            };
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = SurfaceSamples {
            points: Vec::with_capacity(n),
            normals: Vec::with_capacity(n),
            colours: (texture.is_some() || vertex_colours.is_some()).then(|| Vec::with_capacity(n)),
        };
        for _ in 0..n {
            let pick = rng.random::<f64>() * total;
            let i = cumulative
                .partition_point(|&c| c <= pick)
                .min(self.faces.len() - 1);
            let face = self.faces[i];
            let [a, b, c] = face.map(|j| v[j as usize]);
            let (mut r1, mut r2): (f64, f64) = (rng.random(), rng.random());
            if r1 + r2 > 1.0 {
                (r1, r2) = (1.0 - r1, 1.0 - r2);
            }
            out.points
                .push([0, 1, 2].map(|k| a[k] + r1 * (b[k] - a[k]) + r2 * (c[k] - a[k])));
            let nrm = cross(sub(b, a), sub(c, a));
            let len = norm(nrm);
            out.normals.push(if len > 0.0 {
                nrm.map(|x| x / len)
            } else {
                [0.0; 3]
            });
            let w = [1.0 - r1 - r2, r1, r2];
            let colour = match (texture, uvs, vertex_colours) {
                (Some(img), Some(uvs), _) => {
                    let uv = mix(w, face.map(|j| uvs[j as usize].map(f64::from)));
                    let rgb = crate::render::sample_texture(img, uv.map(|c| c as f32));
                    Some(rgb.map(|x| x.round().clamp(0.0, 255.0) as u8))
                }
                (_, _, Some(cols)) => {
                    let rgb = mix(w, face.map(|j| cols[j as usize].map(f64::from)));
                    Some(rgb.map(|x| x.round().clamp(0.0, 255.0) as u8))
                }
                _ => None,
            };
            if let (Some(cs), Some(col)) = (out.colours.as_mut(), colour) {
                cs.push(col);
            }
        }
        out
    }
}

/// The barycentric mix `w[0] v[0] + w[1] v[1] + w[2] v[2]` of a face's per-vertex values.
fn mix<const N: usize>(w: [f64; 3], v: [[f64; N]; 3]) -> [f64; N] {
    std::array::from_fn(|k| w[0] * v[0][k] + w[1] * v[1][k] + w[2] * v[2][k])
}

/// `a - b`.
pub(crate) fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `a x b`.
pub(crate) fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: Vec3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

pub mod obj;
pub mod ply;
pub mod resting;
mod xyz;
pub use obj::load_obj;
pub use ply::{PlyEncoding, load_ply, parse_ply, write_ply, write_ply_textured};
pub use xyz::{load_points_xyz, parse_points_xyz};

/// Loads a mesh or point model by file extension (case-insensitive), converting `unit` to
/// metres: `.ply` ([`load_ply`]), `.obj` ([`load_obj`]), `.xyz` ([`load_points_xyz`]: points
/// only, no faces; the file's numbers are taken to be in `unit`, metres for YCB-Video).
pub fn load_mesh(path: &Path, unit: LengthUnit) -> Result<Mesh> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "ply" => load_ply(path, unit),
        "obj" => load_obj(path, unit),
        "xyz" => {
            let scale = unit.to_metres();
            let points = load_points_xyz(path)?;
            Ok(Mesh {
                vertices_m: points.iter().map(|p| p.map(|c| c * scale)).collect(),
                ..Mesh::default()
            })
        }
        _ => Err(DataError::invalid(
            path,
            "extension",
            format!("unknown mesh extension {ext:?}; expected ply, obj or xyz"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn length_units_parse() {
        assert_eq!("mm".parse::<LengthUnit>(), Ok(LengthUnit::Millimetre));
        assert_eq!(
            " Millimetre".parse::<LengthUnit>(),
            Ok(LengthUnit::Millimetre)
        );
        assert_eq!("meter".parse::<LengthUnit>(), Ok(LengthUnit::Metre));
        assert_eq!("M".parse::<LengthUnit>(), Ok(LengthUnit::Metre));
        assert_eq!(
            "centimetres".parse::<LengthUnit>(),
            Ok(LengthUnit::Centimetre)
        );
        let e = "inch".parse::<LengthUnit>().unwrap_err();
        assert!(
            e.contains("\"inch\"") && e.contains("mm") && e.contains("metre"),
            "{e}"
        );
    }

    #[test]
    fn surface_points_cover_the_faces_by_area() {
        // Two triangles of a unit square in z = 0 and one 4x larger in z = 1.
        let mesh = Mesh {
            vertices_m: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [4.0, 0.0, 1.0],
                [0.0, 2.0, 1.0],
            ],
            faces: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [0, 0, 1]],
            ..Mesh::default()
        };
        let pts = mesh.surface_points(4000, 7);
        assert_eq!(pts.len(), 4000);
        assert_eq!(pts, mesh.surface_points(4000, 7), "seeded");
        let top = pts.iter().filter(|p| p[2] == 1.0).count() as f64 / 4000.0;
        // Areas 1 (square) and 4 (triangle): 80 % on top, within sampling noise.
        assert!((top - 0.8).abs() < 0.03, "{top}");
        for p in &pts {
            if p[2] == 1.0 {
                assert!(p[0] >= 0.0 && p[1] >= 0.0 && p[0] / 4.0 + p[1] / 2.0 <= 1.0 + 1e-12);
            } else {
                assert!(p[2] == 0.0 && (0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1]));
            }
        }
        // A point model gives its points, evenly thinned.
        let cloud = Mesh {
            vertices_m: (0..10).map(|i| [f64::from(i), 0.0, 0.0]).collect(),
            ..Mesh::default()
        };
        assert_eq!(cloud.surface_points(100, 1).len(), 10);
        assert_eq!(
            cloud.surface_points(5, 1),
            (0..5)
                .map(|i| [f64::from(2 * i), 0.0, 0.0])
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn surface_samples_take_the_texture_or_the_vertex_colours_and_the_face_normal() {
        // A unit square in z = 0 wound towards +z, its UVs its x and y; the texture is red on
        // its left half and blue on its right.
        let mut mesh = Mesh {
            vertices_m: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            uvs: Some(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
            ..Mesh::default()
        };
        let tex = image::RgbImage::from_fn(64, 64, |x, _| {
            image::Rgb(if x < 32 { [255, 0, 0] } else { [0, 0, 255] })
        });
        let s = mesh.surface_samples(500, 3, Some(&tex));
        assert_eq!(s.points, mesh.surface_points(500, 3), "the same points");
        assert!(s.normals.iter().all(|n| *n == [0.0, 0.0, 1.0]));
        let cols = s.colours.as_ref().unwrap();
        for (p, c) in s.points.iter().zip(cols) {
            // Away from the seam between the halves the colour is the half's own.
            if p[0] < 0.45 {
                assert_eq!(*c, [255, 0, 0], "{p:?}");
            } else if p[0] > 0.55 {
                assert_eq!(*c, [0, 0, 255], "{p:?}");
            }
        }
        // No texture: none (no vertex colours either).
        assert_eq!(mesh.surface_samples(10, 3, None).colours, None);
        // Vertex colours: interpolated, a grey ramp along x.
        mesh.colors = Some(vec![[0, 0, 0], [200, 200, 200], [200, 200, 200], [0, 0, 0]]);
        let s = mesh.surface_samples(200, 3, None);
        for (p, c) in s.points.iter().zip(s.colours.as_ref().unwrap()) {
            assert!((f64::from(c[0]) - 200.0 * p[0]).abs() <= 1.0, "{p:?} {c:?}");
        }
    }

    #[test]
    fn load_mesh_dispatches_on_extension() {
        let dir = tempfile::tempdir().unwrap();
        let xyz = dir.path().join("points.XYZ");
        std::fs::write(&xyz, "1 2 3\n").unwrap();
        let m = load_mesh(&xyz, LengthUnit::Millimetre).unwrap();
        assert_eq!(m.vertices_m, vec![[0.001, 0.002, 0.003]]);
        assert!(m.faces.is_empty());
        let ply = dir.path().join("tri.ply");
        std::fs::write(
            &ply,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
        )
        .unwrap();
        assert_eq!(
            load_mesh(&ply, LengthUnit::Metre).unwrap().faces,
            vec![[0, 1, 2]]
        );
        let obj = dir.path().join("tri.obj");
        std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        assert_eq!(
            load_mesh(&obj, LengthUnit::Metre).unwrap().faces,
            vec![[0, 1, 2]]
        );
        let e = load_mesh(Path::new("a/model.stl"), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("a/model.stl") && e.contains("\"stl\""), "{e}");
        let e = load_mesh(Path::new("a/model"), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("a/model"), "{e}");
    }
}
