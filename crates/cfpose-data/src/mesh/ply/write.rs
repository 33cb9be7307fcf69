//! The PLY writer: ASCII or binary (either byte order), 32-bit floats as in BOP's files.

use std::fmt::Write as _;
use std::path::Path;

use crate::mesh::{LengthUnit, Mesh};
use crate::{DataError, Result, io};

/// Alpha written for every vertex (the reader ignores alpha).
const OPAQUE_ALPHA: u8 = 255;

/// How [`write_ply`] encodes the body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// `format ascii 1.0`: one element per line.
    Ascii,
    /// `format binary_little_endian 1.0`.
    BinaryLittleEndian,
    /// `format binary_big_endian 1.0`.
    BinaryBigEndian,
}

/// Writes `mesh` as PLY in `unit` (metres are converted), atomically.
///
/// Properties: `x y z` (float), `nx ny nz` (float) when the mesh has normals, `red green blue
/// alpha` (uchar, alpha 255) when it has colours, `texture_u texture_v` (float) when it has
/// UVs; faces as `list uchar int vertex_indices`. Floats are 32-bit, as in BOP's files.
pub fn write_ply(path: &Path, mesh: &Mesh, unit: LengthUnit, encoding: PlyEncoding) -> Result<()> {
    let bytes = encode_ply(mesh, unit, encoding, None, path)?;
    io::write_atomic(path, &bytes)
}

/// [`write_ply`] with a `comment TextureFile TEXTURE_FILE` header line, the way BOP's
/// `models/` name the texture that sits beside the PLY (e.g. `obj_000001.png`); the reader
/// sets [`Mesh::texture_path`] from it. `mesh.texture_path` itself is not written.
pub fn write_ply_textured(
    path: &Path,
    mesh: &Mesh,
    unit: LengthUnit,
    encoding: PlyEncoding,
    texture_file: &str,
) -> Result<()> {
    if texture_file.trim().is_empty() || texture_file.contains(['\n', '\r']) {
        return Err(DataError::invalid(
            path,
            "TextureFile",
            format!("texture file name {texture_file:?} is empty or spans lines"),
        ));
    }
    let bytes = encode_ply(mesh, unit, encoding, Some(texture_file), path)?;
    io::write_atomic(path, &bytes)
}

/// The bytes [`write_ply`] writes; checks the mesh first.
fn encode_ply(
    mesh: &Mesh,
    unit: LengthUnit,
    encoding: PlyEncoding,
    texture_file: Option<&str>,
    path: &Path,
) -> Result<Vec<u8>> {
    let n = mesh.vertices_m.len();
    let check_len = |field: &str, len: Option<usize>| -> Result<()> {
        match len {
            Some(l) if l != n => Err(DataError::invalid(
                path,
                field,
                format!("{l} entries for {n} vertices"),
            )),
            _ => Ok(()),
        }
    };
    check_len("normals", mesh.normals.as_ref().map(Vec::len))?;
    check_len("colors", mesh.colors.as_ref().map(Vec::len))?;
    check_len("uvs", mesh.uvs.as_ref().map(Vec::len))?;
    if i32::try_from(n).is_err() {
        return Err(DataError::invalid(
            path,
            "vertices",
            format!("{n} vertices do not fit int indices"),
        ));
    }
    if let Some((i, f)) = mesh
        .faces
        .iter()
        .enumerate()
        .find(|(_, f)| f.iter().any(|&v| v as usize >= n))
    {
        return Err(DataError::invalid(
            path,
            "faces",
            format!("face {i} {f:?} indexes past {n} vertices"),
        ));
    }
    let per_unit = 1.0 / unit.to_metres();
    let mut positions: Vec<[f32; 3]> = Vec::with_capacity(n);
    for (i, v) in mesh.vertices_m.iter().enumerate() {
        let p = v.map(|c| (c * per_unit) as f32);
        if p.iter().any(|c| !c.is_finite()) {
            return Err(DataError::invalid(
                path,
                "vertices",
                format!("vertex {i} {v:?} is not finite as float"),
            ));
        }
        positions.push(p);
    }
    let normals: Option<Vec<[f32; 3]>> = mesh
        .normals
        .as_ref()
        .map(|ns| ns.iter().map(|v| v.map(|c| c as f32)).collect());
    if let Some(i) = normals
        .as_ref()
        .and_then(|ns| ns.iter().position(|v| v.iter().any(|c| !c.is_finite())))
    {
        return Err(DataError::invalid(
            path,
            "normals",
            format!("normal {i} is not finite"),
        ));
    }
    if let Some(i) = mesh
        .uvs
        .as_ref()
        .and_then(|uv| uv.iter().position(|v| v.iter().any(|c| !c.is_finite())))
    {
        return Err(DataError::invalid(
            path,
            "uvs",
            format!("uv {i} is not finite"),
        ));
    }

    let mut header = String::from("ply\n");
    header.push_str(match encoding {
        PlyEncoding::Ascii => "format ascii 1.0\n",
        PlyEncoding::BinaryLittleEndian => "format binary_little_endian 1.0\n",
        PlyEncoding::BinaryBigEndian => "format binary_big_endian 1.0\n",
    });
    let unit_name = match unit {
        LengthUnit::Metre => "m",
        LengthUnit::Centimetre => "cm",
        LengthUnit::Millimetre => "mm",
    };
    let _ = writeln!(header, "comment written by cfpose, unit {unit_name}");
    if let Some(t) = texture_file {
        let _ = writeln!(header, "comment TextureFile {t}");
    }
    let _ = writeln!(header, "element vertex {n}");
    header.push_str("property float x\nproperty float y\nproperty float z\n");
    if normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if mesh.colors.is_some() {
        header.push_str(
            "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n",
        );
    }
    if mesh.uvs.is_some() {
        header.push_str("property float texture_u\nproperty float texture_v\n");
    }
    let _ = writeln!(header, "element face {}", mesh.faces.len());
    header.push_str("property list uchar int vertex_indices\nend_header\n");

    let mut out = header.into_bytes();
    match encoding {
        PlyEncoding::Ascii => {
            let mut s = String::new();
            for (i, p) in positions.iter().enumerate() {
                let _ = write!(s, "{} {} {}", p[0], p[1], p[2]);
                if let Some(v) = normals.as_ref().map(|ns| ns[i]) {
                    let _ = write!(s, " {} {} {}", v[0], v[1], v[2]);
                }
                if let Some(c) = mesh.colors.as_ref().map(|cs| cs[i]) {
                    let _ = write!(s, " {} {} {} {OPAQUE_ALPHA}", c[0], c[1], c[2]);
                }
                if let Some(t) = mesh.uvs.as_ref().map(|uvs| uvs[i]) {
                    let _ = write!(s, " {} {}", t[0], t[1]);
                }
                s.push('\n');
            }
            for f in &mesh.faces {
                let _ = writeln!(s, "3 {} {} {}", f[0], f[1], f[2]);
            }
            out.extend_from_slice(s.as_bytes());
        }
        PlyEncoding::BinaryLittleEndian | PlyEncoding::BinaryBigEndian => {
            let big = encoding == PlyEncoding::BinaryBigEndian;
            let f32_bytes = |c: f32| {
                if big {
                    c.to_be_bytes()
                } else {
                    c.to_le_bytes()
                }
            };
            let i32_bytes = |v: i32| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            for (i, p) in positions.iter().enumerate() {
                p.iter().for_each(|&c| out.extend_from_slice(&f32_bytes(c)));
                if let Some(ns) = &normals {
                    ns[i]
                        .iter()
                        .for_each(|&c| out.extend_from_slice(&f32_bytes(c)));
                }
                if let Some(cs) = &mesh.colors {
                    out.extend_from_slice(&cs[i]);
                    out.push(OPAQUE_ALPHA);
                }
                if let Some(uvs) = &mesh.uvs {
                    uvs[i]
                        .iter()
                        .for_each(|&c| out.extend_from_slice(&f32_bytes(c)));
                }
            }
            for f in &mesh.faces {
                out.push(3);
                // Indices were checked to be below `n`, which fits i32.
                f.iter()
                    .for_each(|&v| out.extend_from_slice(&i32_bytes(v as i32)));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::load_ply;

    fn sample_mesh() -> Mesh {
        Mesh {
            vertices_m: vec![
                [0.0, 0.0, 0.0],
                [0.0123, -0.0456, 0.0789],
                [0.1, 0.2, -0.3],
                [-0.05, 0.0, 0.02],
            ],
            normals: Some(vec![
                [0.0, 0.0, 1.0],
                [0.6, 0.8, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, -1.0, 0.0],
            ]),
            colors: Some(vec![[1, 2, 3], [255, 0, 128], [0, 0, 0], [9, 99, 199]]),
            uvs: Some(vec![[0.0, 0.5], [0.25, 1.0], [1.0, 0.0], [0.125, 0.875]]),
            faces: vec![[0, 1, 2], [2, 3, 0]],
            texture_path: None,
        }
    }

    #[test]
    fn round_trip_both_encodings() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = sample_mesh();
        for enc in [
            PlyEncoding::Ascii,
            PlyEncoding::BinaryLittleEndian,
            PlyEncoding::BinaryBigEndian,
        ] {
            let path = dir.path().join(format!("{enc:?}.ply"));
            write_ply(&path, &mesh, LengthUnit::Millimetre, enc).unwrap();
            let back = load_ply(&path, LengthUnit::Millimetre).unwrap();
            assert_eq!(back.faces, mesh.faces);
            assert_eq!(back.colors, mesh.colors);
            assert_eq!(back.uvs, mesh.uvs);
            // Floats are 32-bit in the file: 6e-8 relative of 300 mm is 2e-8 m.
            for (a, b) in back.vertices_m.iter().zip(&mesh.vertices_m) {
                assert!(
                    (0..3).all(|k| (a[k] - b[k]).abs() < 1e-7),
                    "{enc:?}: {a:?} vs {b:?}"
                );
            }
            for (a, b) in back
                .normals
                .unwrap()
                .iter()
                .zip(mesh.normals.as_ref().unwrap())
            {
                assert!(
                    (0..3).all(|k| (a[k] - b[k]).abs() < 1e-7),
                    "{enc:?}: {a:?} vs {b:?}"
                );
            }
        }
        let plain = Mesh {
            vertices_m: vec![[1.0, 2.0, 3.0]],
            ..Default::default()
        };
        let path = dir.path().join("plain.ply");
        write_ply(
            &path,
            &plain,
            LengthUnit::Metre,
            PlyEncoding::BinaryLittleEndian,
        )
        .unwrap();
        assert_eq!(load_ply(&path, LengthUnit::Metre).unwrap(), plain);
    }

    #[test]
    fn textured_ply_names_its_texture_and_reads_it_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("obj_000003.ply");
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
            write_ply_textured(
                &path,
                &sample_mesh(),
                LengthUnit::Millimetre,
                enc,
                "obj_000003.png",
            )
            .unwrap();
            let text = std::fs::read(&path).unwrap();
            let header = String::from_utf8_lossy(&text[..200]);
            assert!(
                header.contains("\ncomment TextureFile obj_000003.png\n"),
                "{header}"
            );
            let back = load_ply(&path, LengthUnit::Millimetre).unwrap();
            assert_eq!(back.texture_path, Some(dir.path().join("obj_000003.png")));
            assert_eq!(back.uvs, sample_mesh().uvs);
        }
        let e = write_ply_textured(
            &path,
            &sample_mesh(),
            LengthUnit::Metre,
            PlyEncoding::Ascii,
            "a\nb.png",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("TextureFile"), "{e}");
    }

    #[test]
    fn big_and_little_endian_files_read_back_equal() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = sample_mesh();
        let le = dir.path().join("le.ply");
        let be = dir.path().join("be.ply");
        write_ply(
            &le,
            &mesh,
            LengthUnit::Millimetre,
            PlyEncoding::BinaryLittleEndian,
        )
        .unwrap();
        write_ply(
            &be,
            &mesh,
            LengthUnit::Millimetre,
            PlyEncoding::BinaryBigEndian,
        )
        .unwrap();
        let (le_bytes, be_bytes) = (std::fs::read(&le).unwrap(), std::fs::read(&be).unwrap());
        // The headers differ in the format word only; the bodies are byte-swapped twins.
        assert_eq!(
            le_bytes.len(),
            be_bytes.len() + "little".len() - "big".len()
        );
        assert_ne!(le_bytes, be_bytes);
        let a = load_ply(&le, LengthUnit::Millimetre).unwrap();
        let b = load_ply(&be, LengthUnit::Millimetre).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.faces, mesh.faces);
    }

    /// A big-endian file written by hand (not by our writer): double x, float y, short z, a
    /// skipped `uint` list, and `ushort`-count `uint` faces, equal to its little-endian twin.
    #[test]
    fn hand_written_big_endian_matches_its_little_endian_twin() {
        let file = |big: bool| {
            let mut b = format!(
                "ply\nformat binary_{}_endian 1.0\nelement vertex 3\nproperty double x\n\
                 property float y\nproperty short z\nproperty list uchar uint junk\n\
                 element face 1\nproperty list ushort uint vertex_indices\nend_header\n",
                if big { "big" } else { "little" }
            )
            .into_bytes();
            macro_rules! put {
                ($v:expr) => {
                    if big {
                        b.extend_from_slice(&$v.to_be_bytes())
                    } else {
                        b.extend_from_slice(&$v.to_le_bytes())
                    }
                };
            }
            for (x, y, z) in [(1.5f64, -2.25f32, 300i16), (-0.5, 0.0, -7), (0.0, 1.0, 0)] {
                put!(x);
                put!(y);
                put!(z);
                b.push(1);
                put!(0xDEAD_BEEFu32);
            }
            put!(3u16);
            for v in [0u32, 2, 1] {
                put!(v);
            }
            b
        };
        let p = Path::new("m/twin.ply");
        let le = crate::mesh::parse_ply(&file(false), p, LengthUnit::Metre).unwrap();
        let be = crate::mesh::parse_ply(&file(true), p, LengthUnit::Metre).unwrap();
        assert_eq!(le, be);
        assert_eq!(
            be.vertices_m,
            vec![[1.5, -2.25, 300.0], [-0.5, 0.0, -7.0], [0.0, 1.0, 0.0]]
        );
        assert_eq!(be.faces, vec![[0, 2, 1]]);
    }

    #[test]
    fn writer_refuses_inconsistent_meshes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.ply");
        let mut m = sample_mesh();
        m.faces.push([0, 1, 4]);
        let e = write_ply(&path, &m, LengthUnit::Metre, PlyEncoding::Ascii)
            .unwrap_err()
            .to_string();
        assert!(e.contains("faces") && e.contains("face 2"), "{e}");
        let mut m = sample_mesh();
        m.normals = Some(vec![[0.0; 3]]);
        let e = write_ply(&path, &m, LengthUnit::Metre, PlyEncoding::Ascii)
            .unwrap_err()
            .to_string();
        assert!(e.contains("normals: 1 entries for 4 vertices"), "{e}");
        assert!(!path.exists());
    }
}
