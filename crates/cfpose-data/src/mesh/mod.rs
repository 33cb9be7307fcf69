//! Triangle meshes and point models: PLY (ASCII and binary little-endian), OBJ, YCB
//! `points.xyz`. The unit of a file is stated by the caller at load and converted to metres.

use std::path::PathBuf;

use cfpose_geom::Vec3;
use serde::{Deserialize, Serialize};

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

mod xyz;
pub use xyz::{load_points_xyz, parse_points_xyz};
