//! The PLY reader: the mesh from a parsed header and its body (vertex layout, colours,
//! texture coordinates, faces fanned into triangles).

use std::path::Path;

use cfpose_geom::Vec3;

use super::body::{AsciiBody, BinaryBody, Body, list_len, skip_element};
use super::header::{Element, Format, Header, Kind, parse_header};
use crate::mesh::{LengthUnit, Mesh};
use crate::{DataError, Result, io};

/// Names accepted for the per-vertex texture coordinates, in order of preference.
const UV_NAMES: [[&str; 2]; 2] = [["texture_u", "texture_v"], ["s", "t"]];
/// Names accepted for the face index list.
const FACE_INDEX_NAMES: [&str; 2] = ["vertex_indices", "vertex_index"];
/// Largest 8-bit colour value, for converting float colours in `[0, 1]`.
const U8_MAX_F64: f64 = 255.0;

/// Loads a PLY mesh written in `unit`, converting to metres.
pub fn load_ply(path: &Path, unit: LengthUnit) -> Result<Mesh> {
    parse_ply(&io::read_bytes(path)?, path, unit)
}

/// Parses PLY bytes written in `unit`; `path` only names the source in errors. No file
/// system access (the fuzz target calls this).
///
/// The vertex element must have `x`, `y`, `z`; `nx ny nz`, `red green blue` (alpha ignored)
/// and `texture_u texture_v` (or `s t`) are read when present. Faces (`vertex_indices` or
/// `vertex_index`) are fanned into triangles and bounds-checked. A `comment TextureFile NAME`
/// header line sets `texture_path` to NAME beside `path` (whether or not that file exists).
pub fn parse_ply(bytes: &[u8], path: &Path, unit: LengthUnit) -> Result<Mesh> {
    let header = parse_header(bytes, path)?;
    let body = bytes.get(header.body_start..).unwrap_or_default();
    let mut reader = match header.format {
        Format::Ascii => Body::Ascii(AsciiBody::new(body, header.lines)),
        Format::Binary(order) => Body::Binary(BinaryBody::new(body, header.body_start, order)),
    };
    let mut vertex_seen = false;
    let vertex_count = vertex_element_count(&header, path)?;
    let mut mesh = Mesh::default();
    for el in &header.elements {
        let capacity = capacity_for(el, header.format, reader.remaining());
        match el.name.as_str() {
            "vertex" => {
                vertex_seen = true;
                let layout = VertexLayout::new(el, path)?;
                read_vertices(&mut reader, el, &layout, capacity, unit, path, &mut mesh)?;
            }
            "face" => {
                let idx = FACE_INDEX_NAMES
                    .iter()
                    .find_map(|n| el.scalar_index(n))
                    .ok_or_else(|| {
                        DataError::parse(
                            path,
                            Some(el.line),
                            "vertex_indices",
                            "face element has no vertex_indices list",
                        )
                    })?;
                if !matches!(el.props[idx].kind, Kind::List { .. }) {
                    return Err(DataError::parse(
                        path,
                        Some(el.line),
                        "vertex_indices",
                        "must be a list property",
                    ));
                }
                read_faces(
                    &mut reader,
                    el,
                    idx,
                    vertex_count,
                    capacity,
                    path,
                    &mut mesh,
                )?;
            }
            _ => skip_element(&mut reader, el, path)?,
        }
    }
    if !vertex_seen {
        return Err(DataError::parse(
            path,
            None,
            "vertex",
            "file has no vertex element",
        ));
    }
    if mesh.vertices_m.is_empty() {
        return Err(DataError::parse(
            path,
            None,
            "vertex",
            "file holds no vertices",
        ));
    }
    if reader.has_trailing_data() {
        tracing::warn!("{}: data after the last element ignored", path.display());
    }
    mesh.texture_path = header
        .texture_file
        .map(|t| path.parent().unwrap_or(Path::new("")).join(t));
    Ok(mesh)
}

/// The declared count of the (single) vertex element, for bounds-checking faces that may come
/// before it.
fn vertex_element_count(header: &Header, path: &Path) -> Result<u64> {
    let mut it = header.elements.iter().filter(|e| e.name == "vertex");
    let first = it.next().map(|e| e.count).unwrap_or(0);
    if it.next().is_some() {
        return Err(DataError::parse(
            path,
            None,
            "vertex",
            "more than one vertex element",
        ));
    }
    Ok(first)
}

/// `min(count, what the remaining bytes can hold)`, the only safe pre-allocation.
fn capacity_for(el: &Element, format: Format, remaining: usize) -> usize {
    let per = el.min_record_bytes(format).max(1);
    usize::try_from(el.count)
        .unwrap_or(usize::MAX)
        .min(remaining / per)
}

/// Which property of the vertex element feeds which mesh attribute.
#[derive(Debug)]
struct VertexLayout {
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
    rgb: Option<[usize; 3]>,
    uv: Option<[usize; 2]>,
}

impl VertexLayout {
    fn new(el: &Element, path: &Path) -> Result<Self> {
        let scalar = |name: &str| -> Result<Option<usize>> {
            match el.scalar_index(name) {
                None => Ok(None),
                Some(i) if matches!(el.props[i].kind, Kind::Scalar(_)) => Ok(Some(i)),
                Some(_) => Err(DataError::parse(
                    path,
                    Some(el.line),
                    name,
                    "must be a scalar property, not a list",
                )),
            }
        };
        let group3 = |names: [&str; 3]| -> Result<Option<[usize; 3]>> {
            let found = [scalar(names[0])?, scalar(names[1])?, scalar(names[2])?];
            match found {
                [Some(a), Some(b), Some(c)] => Ok(Some([a, b, c])),
                [None, None, None] => Ok(None),
                _ => {
                    let k = found.iter().position(Option::is_none).unwrap_or_default();
                    Err(DataError::parse(
                        path,
                        Some(el.line),
                        names[k],
                        format!("vertex has some of {names:?} but not {:?}", names[k]),
                    ))
                }
            }
        };
        let xyz = group3(["x", "y", "z"])?.ok_or_else(|| {
            DataError::parse(
                path,
                Some(el.line),
                "x",
                "vertex element needs x, y and z properties",
            )
        })?;
        let normal = group3(["nx", "ny", "nz"])?;
        let rgb = group3(["red", "green", "blue"])?;
        let mut uv = None;
        for [u, v] in UV_NAMES {
            match (scalar(u)?, scalar(v)?) {
                (Some(a), Some(b)) => {
                    uv = Some([a, b]);
                    break;
                }
                (None, None) => {}
                _ => {
                    return Err(DataError::parse(
                        path,
                        Some(el.line),
                        u,
                        format!("vertex has only one of {u}/{v}"),
                    ));
                }
            }
        }
        Ok(Self {
            xyz,
            normal,
            rgb,
            uv,
        })
    }
}

fn read_vertices(
    body: &mut Body<'_>,
    el: &Element,
    layout: &VertexLayout,
    capacity: usize,
    unit: LengthUnit,
    path: &Path,
    mesh: &mut Mesh,
) -> Result<()> {
    let scale = unit.to_metres();
    let mut vertices: Vec<Vec3> = Vec::with_capacity(capacity);
    let mut normals: Vec<Vec3> =
        Vec::with_capacity(if layout.normal.is_some() { capacity } else { 0 });
    let mut colors: Vec<[u8; 3]> =
        Vec::with_capacity(if layout.rgb.is_some() { capacity } else { 0 });
    let mut uvs: Vec<[f32; 2]> = Vec::with_capacity(if layout.uv.is_some() { capacity } else { 0 });
    let mut values = vec![0.0_f64; el.props.len()];
    for i in 0..el.count {
        body.begin_record(el, i, path)?;
        let line = body.line();
        for (k, p) in el.props.iter().enumerate() {
            let what = || format!("vertex[{i}].{}", p.name);
            match p.kind {
                Kind::Scalar(s) => values[k] = body.value(s, &what, path)?,
                Kind::List { count, item } => {
                    let n = list_len(body, count, &what, path)?;
                    body.skip(item, n, &what, path)?;
                }
            }
        }
        body.end_record(el, i, path)?;
        let finite = |idx: &[usize], kind: &str| -> Result<()> {
            match idx.iter().find(|&&k| !values[k].is_finite()) {
                Some(&k) => Err(DataError::parse(
                    path,
                    line,
                    format!("vertex[{i}].{}", el.props[k].name),
                    format!("{kind} of vertex {i} is not finite ({})", values[k]),
                )),
                None => Ok(()),
            }
        };
        let [x, y, z] = layout.xyz;
        finite(&layout.xyz, "coordinate")?;
        vertices.push([values[x] * scale, values[y] * scale, values[z] * scale]);
        if let Some(n) = layout.normal {
            finite(&n, "normal")?;
            normals.push([values[n[0]], values[n[1]], values[n[2]]]);
        }
        if let Some(c) = layout.rgb {
            let mut rgb = [0_u8; 3];
            for (slot, &k) in rgb.iter_mut().zip(&c) {
                *slot = color_u8(values[k], el.props[k].kind).map_err(|r| {
                    DataError::parse(path, line, format!("vertex[{i}].{}", el.props[k].name), r)
                })?;
            }
            colors.push(rgb);
        }
        if let Some([u, v]) = layout.uv {
            finite(&[u, v], "texture coordinate")?;
            uvs.push([values[u] as f32, values[v] as f32]);
        }
    }
    mesh.vertices_m = vertices;
    mesh.normals = layout.normal.map(|_| normals);
    mesh.colors = layout.rgb.map(|_| colors);
    mesh.uvs = layout.uv.map(|_| uvs);
    Ok(())
}

/// A colour channel as 8 bits: integer types must hold 0..=255; float types are in `[0, 1]`.
fn color_u8(v: f64, kind: Kind) -> std::result::Result<u8, String> {
    let is_int = matches!(kind, Kind::Scalar(s) if s.is_integer());
    if is_int {
        u8::try_from(v as i64).map_err(|_| format!("colour {v} is outside 0..=255"))
    } else if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok((v * U8_MAX_F64).round() as u8)
    } else {
        Err(format!("float colour {v} is outside [0, 1]"))
    }
}

fn read_faces(
    body: &mut Body<'_>,
    el: &Element,
    index_prop: usize,
    vertex_count: u64,
    capacity: usize,
    path: &Path,
    mesh: &mut Mesh,
) -> Result<()> {
    let mut faces: Vec<[u32; 3]> = Vec::with_capacity(capacity);
    let mut polygon: Vec<u32> = Vec::new();
    for i in 0..el.count {
        body.begin_record(el, i, path)?;
        let line = body.line();
        for (k, p) in el.props.iter().enumerate() {
            let what = || format!("face[{i}].{}", p.name);
            match p.kind {
                Kind::Scalar(s) => {
                    body.value(s, &what, path)?;
                }
                Kind::List { count, item } => {
                    let n = list_len(body, count, &what, path)?;
                    if k != index_prop {
                        body.skip(item, n, &what, path)?;
                        continue;
                    }
                    if n < 3 {
                        return Err(DataError::parse(
                            path,
                            line,
                            what(),
                            format!("face {i} has {n} vertices, a polygon needs at least 3"),
                        ));
                    }
                    polygon.clear();
                    for _ in 0..n {
                        let v = body.value(item, &what, path)?;
                        if !(v >= 0.0
                            && v.fract() == 0.0
                            && v < vertex_count as f64
                            && v <= f64::from(u32::MAX))
                        {
                            return Err(DataError::parse(
                                path,
                                line,
                                what(),
                                format!(
                                    "face {i}: index {v} is not a vertex (file has {vertex_count})"
                                ),
                            ));
                        }
                        // Checked above: an integer in 0..=u32::MAX.
                        polygon.push(v as u32);
                    }
                    for j in 1..polygon.len() - 1 {
                        faces.push([polygon[0], polygon[j], polygon[j + 1]]);
                    }
                }
            }
        }
        body.end_record(el, i, path)?;
    }
    mesh.faces.extend(faces);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("m/test.ply")
    }

    fn shared_data() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
    }

    const ASCII_QUAD: &str = "ply\r\nformat ascii 1.0\ncomment hand-made\nobj_info nothing\n\
        element vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
        property float nx\nproperty float ny\nproperty float nz\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n\
        property float s\nproperty float t\n\
        element face 1\nproperty list uchar int vertex_indices\n\
        element extra 2\nproperty list int double stuff\nproperty short k\n\
        end_header\n\
        0 0 0 0 0 1 255 0 0 128 0 0\n\
        1000 0 0 0 0 1 0 255 0 128 1 0\n\n\
        1000 1000 0 0 0 1 0 0 255 128 1 1\n\
        0 1000 0 0 0 1 10 20 30 128 0 1\n\
        4 0 1 2 3\n\
        3 1.5 2.5 3.5 -7\n\
        0 8\n";

    #[test]
    fn ascii_quad_is_fanned_and_scaled() {
        let m = parse_ply(ASCII_QUAD.as_bytes(), p(), LengthUnit::Millimetre).unwrap();
        assert_eq!(
            m.vertices_m,
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0]
            ]
        );
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.normals.as_ref().unwrap()[3], [0.0, 0.0, 1.0]);
        assert_eq!(
            m.colors.as_ref().unwrap(),
            &vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]]
        );
        assert_eq!(m.uvs.as_ref().unwrap()[2], [1.0, 1.0]);
        assert_eq!(m.texture_path, None);
    }

    #[test]
    fn texture_file_comment_names_the_texture_beside_the_file() {
        let text = ASCII_QUAD.replace(
            "comment hand-made\n",
            "comment hand-made\ncomment TextureFile obj 7.png \ncomment TextureFile other.png\n",
        );
        let m = parse_ply(text.as_bytes(), p(), LengthUnit::Millimetre).unwrap();
        assert_eq!(m.texture_path, Some(Path::new("m/obj 7.png").to_path_buf()));
        assert_eq!(m.faces.len(), 2);
    }

    /// A binary file with an unknown element before the vertices, an int16 and a skipped list
    /// property in the vertex, and uint16-count/uint32-index faces.
    fn binary_sample() -> Vec<u8> {
        let mut b = b"ply\nformat binary_little_endian 1.0\ncomment x\n\
            element junk 2\nproperty list uint8 float64 q\n\
            element vertex 3\nproperty double x\nproperty short tag\nproperty float y\n\
            property list uchar uchar flags\nproperty int8 z\n\
            element face 1\nproperty uchar w\nproperty list ushort uint vertex_index\n\
            end_header\n"
            .to_vec();
        // junk: [1 value], [0 values]
        b.push(1);
        b.extend_from_slice(&9.0f64.to_le_bytes());
        b.push(0);
        for (x, y, z) in [(1.0f64, 2.0f32, 3i8), (-1.0, 0.5, -4), (0.0, 0.0, 0)] {
            b.extend_from_slice(&x.to_le_bytes());
            b.extend_from_slice(&(-3i16).to_le_bytes());
            b.extend_from_slice(&y.to_le_bytes());
            b.extend_from_slice(&[2, 7, 7]);
            b.push(z as u8);
        }
        b.push(42);
        b.extend_from_slice(&3u16.to_le_bytes());
        for v in [2u32, 1, 0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    #[test]
    fn binary_with_unknown_elements_and_properties() {
        let m = parse_ply(&binary_sample(), p(), LengthUnit::Metre).unwrap();
        assert_eq!(
            m.vertices_m,
            vec![[1.0, 2.0, 3.0], [-1.0, 0.5, -4.0], [0.0, 0.0, 0.0]]
        );
        assert_eq!(m.faces, vec![[2, 1, 0]]);
        assert!(m.normals.is_none() && m.colors.is_none() && m.uvs.is_none());
        let cm = parse_ply(&binary_sample(), p(), LengthUnit::Centimetre).unwrap();
        assert_eq!(cm.vertices_m[0], [0.01, 0.02, 0.03]);
    }

    #[test]
    fn truncated_binary_is_an_error_at_every_length() {
        let full = binary_sample();
        let header_len = full.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        for len in 0..full.len() {
            let e = parse_ply(&full[..len], p(), LengthUnit::Metre);
            assert!(e.is_err(), "prefix of {len} bytes parsed");
            if len >= header_len {
                let msg = e.unwrap_err().to_string();
                assert!(
                    msg.starts_with("m/test.ply") && msg.contains("truncated"),
                    "{len}: {msg}"
                );
            }
        }
    }

    #[test]
    fn truncated_ascii_names_the_line() {
        let text = ASCII_QUAD.replace("4 0 1 2 3\n3 1.5 2.5 3.5 -7\n0 8\n", "");
        let e = parse_ply(text.as_bytes(), p(), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated") && e.contains("face"), "{e}");
        let short = ASCII_QUAD.replace("1000 0 0 0 0 1 0 255 0 128 1 0", "1000 0 0");
        let e = parse_ply(short.as_bytes(), p(), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        // The header is 23 lines; the second vertex is on line 25.
        assert!(
            e.contains("line 25: vertex[1].nx") && e.contains("missing"),
            "{e}"
        );
    }

    #[test]
    fn rejects_bad_inputs_with_field_names() {
        let cases: [(&str, &str); 9] = [
            (
                "ply\nformat binary_big_endian 1.0\nend_header\n",
                "no vertex element",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\nend_header\n0 0\n",
                "line 3: x: vertex has some of",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
                "no end_header",
            ),
            ("plx\nformat ascii 1.0\nend_header\n", "magic"),
            (
                "ply\nelement vertex 1\nproperty float x\nend_header\n",
                "format",
            ),
            (
                "ply\nformat ascii 1.0\nproperty float x\nend_header\n",
                "before any element",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
                "unknown type",
            ),
            ("ply\nformat ascii 2.0\nend_header\n", "version"),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3 4\n",
                "more values",
            ),
        ];
        for (text, needle) in cases {
            let e = parse_ply(text.as_bytes(), p(), LengthUnit::Metre)
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with("m/test.ply") && e.contains(needle),
                "{needle}: {e}"
            );
        }
    }

    #[test]
    fn rejects_non_finite_vertex_and_bad_indices() {
        let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
            property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";
        let e = parse_ply(
            format!("{head}0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n").as_bytes(),
            p(),
            LengthUnit::Metre,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 11: vertex[1].y") && e.contains("not finite"),
            "{e}"
        );
        let e = parse_ply(
            format!("{head}0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n").as_bytes(),
            p(),
            LengthUnit::Metre,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 13: face[0].vertex_indices") && e.contains("index 3"),
            "{e}"
        );
        let e = parse_ply(
            format!("{head}0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n").as_bytes(),
            p(),
            LengthUnit::Metre,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("index -1"), "{e}");
        let e = parse_ply(
            format!("{head}0 0 0\n1 0 0\n0 1 0\n2 0 1\n").as_bytes(),
            p(),
            LengthUnit::Metre,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("at least 3"), "{e}");
        let e = parse_ply(
            format!("{head}0 0 0\n1 0 0\n0 1 0\n3 0 1 2.5\n").as_bytes(),
            p(),
            LengthUnit::Metre,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("not an integer"), "{e}");
    }

    #[test]
    fn huge_header_counts_do_not_allocate() {
        let text = "ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n\
            property float y\nproperty float z\nelement face 18446744073709551615\n\
            property list uint uint vertex_indices\nend_header\n\0\0\0\0";
        let e = parse_ply(text.as_bytes(), p(), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated"), "{e}");
        let mut list =
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n\
            property float y\nproperty float z\nproperty list uint double junk\nend_header\n"
                .to_vec();
        list.extend_from_slice(&[0; 12]);
        list.extend_from_slice(&u32::MAX.to_le_bytes());
        let e = parse_ply(&list, p(), LengthUnit::Metre)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("vertex[0].junk") && e.contains("truncated"),
            "{e}"
        );
    }

    const LMO_IDS: [u32; 8] = [1, 5, 6, 8, 9, 10, 11, 12];
    /// (vertices, faces) of the LM-O `models/` files, from the data README.
    const LMO_COUNTS: [(usize, usize); 8] = [
        (5841, 11678),
        (22831, 45666),
        (15736, 31468),
        (12655, 25306),
        (7912, 15820),
        (18473, 36942),
        (7479, 14954),
        (15972, 31952),
    ];

    #[test]
    fn real_lmo_models_when_present() {
        let dir = shared_data().join("lmo_bop_sample/models");
        if !dir.exists() {
            eprintln!(
                "skipped: {} not found (the shared sample data is absent)",
                dir.display()
            );
            return;
        }
        for (id, (nv, nf)) in LMO_IDS.iter().zip(LMO_COUNTS) {
            let path = dir.join(format!("obj_{id:06}.ply"));
            let m = load_ply(&path, LengthUnit::Millimetre).unwrap();
            assert_eq!(
                (m.vertices_m.len(), m.faces.len()),
                (nv, nf),
                "{}",
                path.display()
            );
            assert_eq!(m.normals.as_ref().map(Vec::len), Some(nv));
            assert_eq!(m.colors.as_ref().map(Vec::len), Some(nv));
            // LM objects are under 30 cm across: metres, not millimetres.
            assert!(
                m.vertices_m.iter().all(|v| v.iter().all(|c| c.abs() < 0.3)),
                "{}",
                path.display()
            );
        }
        let ape = load_ply(&dir.join("obj_000001.ply"), LengthUnit::Millimetre).unwrap();
        // First vertex line: -23.0565 17.4191 -6.756 -0.617876 0.77406 -0.138061 148 57 57 255
        let v = ape.vertices_m[0];
        assert!(
            (v[0] + 0.0230565).abs() < 1e-9
                && (v[1] - 0.0174191).abs() < 1e-9
                && (v[2] + 0.006756).abs() < 1e-9
        );
        assert_eq!(ape.colors.unwrap()[0], [148, 57, 57]);
    }

    #[test]
    fn real_lmo_eval_models_when_present() {
        let dir = shared_data().join("lmo_bop_sample/models_eval");
        if !dir.exists() {
            eprintln!(
                "skipped: {} not found (the shared sample data is absent)",
                dir.display()
            );
            return;
        }
        for id in LMO_IDS {
            let path = dir.join(format!("obj_{id:06}.ply"));
            let m = load_ply(&path, LengthUnit::Millimetre).unwrap();
            assert!(
                (2825..=10215).contains(&m.vertices_m.len()),
                "{}",
                path.display()
            );
            assert!(m.normals.is_none() && m.colors.is_none());
            assert!(
                m.vertices_m.iter().all(|v| v.iter().all(|c| c.abs() < 0.3)),
                "{}",
                path.display()
            );
        }
        let ape = load_ply(&dir.join("obj_000001.ply"), LengthUnit::Millimetre).unwrap();
        assert_eq!((ape.vertices_m.len(), ape.faces.len()), (2825, 5646));
    }
}
