//! Wavefront OBJ meshes (YCB `textured.obj`, the Drake copies) via `tobj`.
//!
//! Loaded triangulated and single-indexed, so a vertex that sits on a UV seam is duplicated
//! and per-vertex UVs line up with positions (the Drake sugar box: 8194 `v` lines give 8393
//! vertices). All models in the file are merged into one [`Mesh`].

use std::path::Path;

use super::{LengthUnit, Mesh};
use crate::{DataError, Result, io};

/// Loads an OBJ mesh written in `unit`, converting to metres.
///
/// Normals, UVs and vertex colours are kept when every model in the file has them.
/// `texture_path` is the diffuse texture (`map_Kd`) of the first material that names one,
/// resolved against the OBJ's folder; it is kept even when that file does not exist. A
/// missing or unreadable MTL file is logged as a warning, not an error.
pub fn load_obj(path: &Path, unit: LengthUnit) -> Result<Mesh> {
    let bytes = io::read_bytes(path)?;
    let folder = path.parent().map(Path::to_path_buf).unwrap_or_default();
    // The update keeps this compiling when a tobj feature (merging, reordering) adds fields.
    #[allow(clippy::needless_update)]
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let (models, materials) = tobj::load_obj_buf(&mut &bytes[..], &options, |mtl| {
        tobj::load_mtl(folder.join(mtl))
    })
    .map_err(|e| DataError::parse(path, None, "obj", format!("tobj: {e}")))?;
    let texture_path = match materials {
        Ok(materials) => materials
            .iter()
            .find_map(|m| m.diffuse_texture.as_deref())
            .map(|t| folder.join(t.trim())),
        Err(e) => {
            tracing::warn!(
                "{}: material library not loaded ({e}); no texture",
                path.display()
            );
            None
        }
    };
    let mut mesh = merge_models(&models, unit.to_metres(), path)?;
    mesh.texture_path = texture_path;
    Ok(mesh)
}

/// Concatenates the models' vertices and attributes, offsetting each model's indices.
fn merge_models(models: &[tobj::Model], scale: f64, path: &Path) -> Result<Mesh> {
    let vertex_total: usize = models.iter().map(|m| m.mesh.positions.len() / 3).sum();
    let has = |attr: fn(&tobj::Mesh) -> &Vec<f32>, per: usize| {
        models
            .iter()
            .all(|m| attr(&m.mesh).len() == m.mesh.positions.len() / 3 * per)
    };
    let with_normals = has(|m| &m.normals, 3);
    let with_uvs = has(|m| &m.texcoords, 2);
    let with_colors = has(|m| &m.vertex_color, 3);
    let mut mesh = Mesh {
        vertices_m: Vec::with_capacity(vertex_total),
        normals: with_normals.then(|| Vec::with_capacity(vertex_total)),
        colors: with_colors.then(|| Vec::with_capacity(vertex_total)),
        uvs: with_uvs.then(|| Vec::with_capacity(vertex_total)),
        ..Mesh::default()
    };
    for model in models {
        let m = &model.mesh;
        let offset = mesh.vertices_m.len();
        let count = m.positions.len() / 3;
        for (i, p) in m.positions.chunks_exact(3).enumerate() {
            if p.iter().any(|c| !c.is_finite()) {
                return Err(DataError::parse(
                    path,
                    None,
                    format!("v[{}]", offset + i),
                    format!("vertex {} of model {:?} is not finite", i, model.name),
                ));
            }
            mesh.vertices_m
                .push([p[0], p[1], p[2]].map(|c| f64::from(c) * scale));
        }
        if let Some(normals) = mesh.normals.as_mut() {
            normals.extend(
                m.normals
                    .chunks_exact(3)
                    .map(|n| [n[0], n[1], n[2]].map(f64::from)),
            );
        }
        if let Some(uvs) = mesh.uvs.as_mut() {
            uvs.extend(m.texcoords.chunks_exact(2).map(|t| [t[0], t[1]]));
        }
        if let Some(colors) = mesh.colors.as_mut() {
            colors.extend(
                m.vertex_color
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]].map(unit_to_u8)),
            );
        }
        if m.indices.len() % 3 != 0 {
            return Err(DataError::parse(
                path,
                None,
                "f",
                format!(
                    "model {:?}: {} indices do not form triangles",
                    model.name,
                    m.indices.len()
                ),
            ));
        }
        for tri in m.indices.chunks_exact(3) {
            let mut face = [0_u32; 3];
            for (slot, &v) in face.iter_mut().zip(tri) {
                let global = (v as usize)
                    .checked_add(offset)
                    .filter(|_| (v as usize) < count)
                    .and_then(|g| u32::try_from(g).ok())
                    .ok_or_else(|| {
                        DataError::parse(
                            path,
                            None,
                            "f",
                            format!(
                                "model {:?}: index {v} is not one of its {count} vertices",
                                model.name
                            ),
                        )
                    })?;
                *slot = global;
            }
            mesh.faces.push(face);
        }
    }
    for (kept, name, any) in [
        (
            with_normals,
            "normals",
            models.iter().any(|m| !m.mesh.normals.is_empty()),
        ),
        (
            with_uvs,
            "uvs",
            models.iter().any(|m| !m.mesh.texcoords.is_empty()),
        ),
    ] {
        if !kept && any {
            tracing::warn!(
                "{}: {name} missing on some vertices; none loaded",
                path.display()
            );
        }
    }
    Ok(mesh)
}

/// A colour channel in `[0, 1]` as 8 bits (out-of-range values are clamped).
fn unit_to_u8(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * f32::from(u8::MAX)).round() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merges_models_and_fans_quads() {
        let dir = tempfile::tempdir().unwrap();
        let obj = dir.path().join("two.obj");
        std::fs::write(
            &obj,
            "mtllib two.mtl\no a\nv 0 0 0\nv 1000 0 0\nv 1000 1000 0\nv 0 1000 0\n\
             vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl red\nf 1/1 2/2 3/3 4/4\n\
             o b\nv 0 0 5\nv 1 0 5\nv 0 1 5\nvt 0 0\nvt 1 0\nvt 0 1\nf 5/5 6/6 7/7\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("two.mtl"),
            "newmtl red\nKd 1 0 0\nmap_Kd tex/red.png\n",
        )
        .unwrap();
        let m = load_obj(&obj, LengthUnit::Millimetre).unwrap();
        assert_eq!(m.vertices_m.len(), 7);
        assert_eq!(m.vertices_m[2], [1.0, 1.0, 0.0]);
        assert_eq!(m.vertices_m[4], [0.0, 0.0, 0.005]);
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]]);
        assert_eq!(m.uvs.as_ref().map(Vec::len), Some(7));
        assert_eq!(m.uvs.as_ref().unwrap()[2], [1.0, 1.0]);
        assert!(m.normals.is_none());
        assert_eq!(m.texture_path, Some(dir.path().join("tex/red.png")));
        assert!(!m.texture_path.as_ref().unwrap().exists());
    }

    #[test]
    fn missing_mtl_is_not_an_error_but_missing_obj_is() {
        let dir = tempfile::tempdir().unwrap();
        let obj = dir.path().join("t.obj");
        std::fs::write(
            &obj,
            "mtllib nowhere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        )
        .unwrap();
        let m = load_obj(&obj, LengthUnit::Metre).unwrap();
        assert_eq!(m.faces, vec![[0, 1, 2]]);
        assert_eq!(m.texture_path, None);
        let e = load_obj(&dir.path().join("none.obj"), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.obj"), "{e}");
        std::fs::write(&obj, "v 0 0 0\nf 1 2 9\n").unwrap();
        let e = load_obj(&obj, LengthUnit::Metre).unwrap_err().to_string();
        assert!(
            e.starts_with(&obj.display().to_string()) && e.contains("obj"),
            "{e}"
        );
    }

    #[test]
    fn real_drake_sugar_box_when_present() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/ycb_meshes_drake/004_sugar_box_textured.obj");
        if !path.exists() {
            eprintln!(
                "skipped: {} not found (the shared sample data is absent)",
                path.display()
            );
            return;
        }
        let m = load_obj(&path, LengthUnit::Metre).unwrap();
        assert_eq!(m.vertices_m.len(), 8393);
        assert_eq!(m.faces.len(), 16384);
        assert_eq!(m.uvs.as_ref().map(Vec::len), Some(8393));
        assert_eq!(m.normals.as_ref().map(Vec::len), Some(8393));
        let tex = m.texture_path.as_ref().unwrap();
        assert!(
            tex.ends_with("004_sugar_box_textured.png"),
            "{}",
            tex.display()
        );
        assert_eq!(tex.parent(), path.parent());
        // The sugar box is about 9 x 18 x 4 cm: metres.
        assert!(m.vertices_m.iter().all(|v| v.iter().all(|c| c.abs() < 0.2)));
    }
}
