//! PLY meshes, read and written by hand: ASCII and binary little-endian 1.0, the two
//! encodings BOP ships (`models/` ASCII with normals and RGBA, `models_eval/` binary xyz).
//!
//! The reader takes any scalar type (`char`..`double` and the `int8`..`float64` aliases),
//! list properties with any count and item types, and skips unknown elements and properties
//! in both encodings. Header counts are never trusted for allocation beyond what the
//! remaining bytes can hold, so a hostile header cannot exhaust memory (`fuzz/` checks this).
//!
//! Coordinates are converted from the caller-stated [`LengthUnit`] to metres at load and back
//! at write.

use std::fmt::Write as _;
use std::path::Path;

use cfpose_geom::Vec3;

use super::{LengthUnit, Mesh};
use crate::{DataError, Result, io};

/// Names accepted for the per-vertex texture coordinates, in order of preference.
const UV_NAMES: [[&str; 2]; 2] = [["texture_u", "texture_v"], ["s", "t"]];
/// Names accepted for the face index list.
const FACE_INDEX_NAMES: [&str; 2] = ["vertex_indices", "vertex_index"];
/// Alpha written for every vertex (the reader ignores alpha).
const OPAQUE_ALPHA: u8 = 255;
/// Largest 8-bit colour value, for converting float colours in `[0, 1]`.
const U8_MAX_F64: f64 = 255.0;

/// How [`write_ply`] encodes the body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// `format ascii 1.0`: one element per line.
    Ascii,
    /// `format binary_little_endian 1.0`.
    BinaryLittleEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// Bytes per value in the binary encoding.
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    /// Decodes one little-endian value; `bytes` holds exactly [`Scalar::size`] bytes.
    fn decode_le(self, b: &[u8]) -> Option<f64> {
        Some(match self {
            Self::I8 => f64::from(i8::from_le_bytes(b.try_into().ok()?)),
            Self::U8 => f64::from(u8::from_le_bytes(b.try_into().ok()?)),
            Self::I16 => f64::from(i16::from_le_bytes(b.try_into().ok()?)),
            Self::U16 => f64::from(u16::from_le_bytes(b.try_into().ok()?)),
            Self::I32 => f64::from(i32::from_le_bytes(b.try_into().ok()?)),
            Self::U32 => f64::from(u32::from_le_bytes(b.try_into().ok()?)),
            Self::F32 => f64::from(f32::from_le_bytes(b.try_into().ok()?)),
            Self::F64 => f64::from_le_bytes(b.try_into().ok()?),
        })
    }

    /// Parses one ASCII token as this type; integers must be in range.
    fn parse_ascii(self, tok: &str) -> std::result::Result<f64, String> {
        if self.is_integer() {
            let v: i64 = tok
                .parse()
                .map_err(|_| format!("not an integer: {tok:?}"))?;
            let (lo, hi) = match self {
                Self::I8 => (i64::from(i8::MIN), i64::from(i8::MAX)),
                Self::U8 => (0, i64::from(u8::MAX)),
                Self::I16 => (i64::from(i16::MIN), i64::from(i16::MAX)),
                Self::U16 => (0, i64::from(u16::MAX)),
                Self::I32 => (i64::from(i32::MIN), i64::from(i32::MAX)),
                _ => (0, i64::from(u32::MAX)),
            };
            if v < lo || v > hi {
                return Err(format!("{v} is out of range for {self:?}"));
            }
            // Every value in range of a 32-bit integer is exact in f64.
            Ok(v as f64)
        } else {
            tok.parse::<f64>()
                .map_err(|_| format!("not a number: {tok:?}"))
        }
    }
}

/// A property's type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
    /// The header line of its `element` keyword, for errors about its properties.
    line: usize,
}

impl Element {
    /// The fewest bytes one record can take in the body: binary sizes, or for ASCII one
    /// character and one separator per value. Bounds allocations by what the file can hold.
    fn min_record_bytes(&self, format: Format) -> usize {
        self.props
            .iter()
            .map(|p| match (format, p.kind) {
                (Format::Ascii, _) => 2,
                (Format::BinaryLe, Kind::Scalar(s)) => s.size(),
                (Format::BinaryLe, Kind::List { count, .. }) => count.size(),
            })
            .sum()
    }

    fn scalar_index(&self, name: &str) -> Option<usize> {
        self.props.iter().position(|p| p.name == name)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    BinaryLe,
}

#[derive(Debug)]
struct Header {
    format: Format,
    elements: Vec<Element>,
    /// Byte offset of the body.
    body_start: usize,
    /// Number of lines the header takes (the body's first line is this + 1).
    lines: usize,
}

/// Loads a PLY mesh written in `unit`, converting to metres.
pub fn load_ply(path: &Path, unit: LengthUnit) -> Result<Mesh> {
    parse_ply(&io::read_bytes(path)?, path, unit)
}

/// Parses PLY bytes written in `unit`; `path` only names the source in errors. No file
/// system access (the fuzz target calls this).
///
/// The vertex element must have `x`, `y`, `z`; `nx ny nz`, `red green blue` (alpha ignored)
/// and `texture_u texture_v` (or `s t`) are read when present. Faces (`vertex_indices` or
/// `vertex_index`) are fanned into triangles and bounds-checked.
pub fn parse_ply(bytes: &[u8], path: &Path, unit: LengthUnit) -> Result<Mesh> {
    let header = parse_header(bytes, path)?;
    let body = bytes.get(header.body_start..).unwrap_or_default();
    let mut reader = match header.format {
        Format::Ascii => Body::Ascii(AsciiBody::new(body, header.lines)),
        Format::BinaryLe => Body::Binary(BinaryBody {
            bytes: body,
            pos: 0,
            start: header.body_start,
        }),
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

/// Splits the header off `bytes`. Lines end in `\n` (a `\r` before it is dropped).
fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let mut pos = 0;
    let mut line_no = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(nl) = bytes
            .get(pos..)
            .and_then(|b| b.iter().position(|&c| c == b'\n'))
        else {
            return Err(DataError::parse(
                path,
                Some(line_no + 1),
                "header",
                "truncated: no end_header line",
            ));
        };
        let raw = &bytes[pos..pos + nl];
        pos += nl + 1;
        line_no += 1;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let text = String::from_utf8_lossy(raw);
        let mut words = text.split_ascii_whitespace();
        let first = words.next();
        let err =
            |field: &str, reason: String| DataError::parse(path, Some(line_no), field, reason);
        if line_no == 1 {
            if first != Some("ply") || words.next().is_some() {
                return Err(err(
                    "magic",
                    "not a PLY file (first line is not \"ply\")".into(),
                ));
            }
            continue;
        }
        match first {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                let enc = words.next().unwrap_or_default();
                let version = words.next().unwrap_or_default();
                format = Some(match enc {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => {
                        return Err(err(
                            "format",
                            "binary_big_endian PLY is not supported (convert to ascii or \
                             binary_little_endian)"
                                .into(),
                        ));
                    }
                    other => return Err(err("format", format!("unknown encoding {other:?}"))),
                });
                if version != "1.0" || words.next().is_some() {
                    return Err(err(
                        "format",
                        format!("unsupported version {version:?} (want 1.0)"),
                    ));
                }
            }
            Some("element") => {
                let (Some(name), Some(count), None) = (words.next(), words.next(), words.next())
                else {
                    return Err(err("element", "expected `element NAME COUNT`".into()));
                };
                let count: u64 = count
                    .parse()
                    .map_err(|_| err("element", format!("bad count {count:?}")))?;
                elements.push(Element {
                    name: name.to_owned(),
                    count,
                    props: Vec::new(),
                    line: line_no,
                });
            }
            Some("property") => {
                let Some(el) = elements.last_mut() else {
                    return Err(err("property", "property before any element".into()));
                };
                let ty = words.next().unwrap_or_default();
                let scalar = |name: &str| {
                    Scalar::from_name(name)
                        .ok_or_else(|| err("property", format!("unknown type {name:?}")))
                };
                let kind = if ty == "list" {
                    let count = scalar(words.next().unwrap_or_default())?;
                    let item = scalar(words.next().unwrap_or_default())?;
                    if !count.is_integer() {
                        return Err(err("property", "list count type must be an integer".into()));
                    }
                    Kind::List { count, item }
                } else {
                    Kind::Scalar(scalar(ty)?)
                };
                let (Some(name), None) = (words.next(), words.next()) else {
                    return Err(err("property", "expected `property TYPE NAME`".into()));
                };
                el.props.push(Property {
                    name: name.to_owned(),
                    kind,
                });
            }
            Some("end_header") => break,
            Some(other) => return Err(err("header", format!("unknown keyword {other:?}"))),
        }
    }
    let format = format
        .ok_or_else(|| DataError::parse(path, None, "format", "header has no format line"))?;
    Ok(Header {
        format,
        elements,
        body_start: pos,
        lines: line_no,
    })
}

/// The body in either encoding, read value by value.
#[derive(Debug)]
enum Body<'a> {
    Ascii(AsciiBody<'a>),
    Binary(BinaryBody<'a>),
}

#[derive(Debug)]
struct AsciiBody<'a> {
    rest: &'a [u8],
    /// The line number of the current record.
    line: usize,
    tokens: std::vec::IntoIter<&'a str>,
    bad_utf8: bool,
}

#[derive(Debug)]
struct BinaryBody<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// Offset of the body in the file, for error messages.
    start: usize,
}

impl<'a> AsciiBody<'a> {
    fn new(rest: &'a [u8], header_lines: usize) -> Self {
        Self {
            rest,
            line: header_lines,
            tokens: Vec::new().into_iter(),
            bad_utf8: false,
        }
    }

    /// Moves to the next non-blank line; false at the end of the file.
    fn next_record(&mut self) -> bool {
        while !self.rest.is_empty() {
            let end = self
                .rest
                .iter()
                .position(|&c| c == b'\n')
                .unwrap_or(self.rest.len());
            let raw = &self.rest[..end];
            self.rest = self.rest.get(end + 1..).unwrap_or_default();
            self.line += 1;
            let text = match std::str::from_utf8(raw) {
                Ok(t) => t,
                Err(_) => {
                    self.bad_utf8 = true;
                    self.tokens = Vec::new().into_iter();
                    return true;
                }
            };
            let tokens: Vec<&'a str> = text.split_ascii_whitespace().collect();
            if !tokens.is_empty() {
                self.bad_utf8 = false;
                self.tokens = tokens.into_iter();
                return true;
            }
        }
        false
    }
}

impl Body<'_> {
    fn remaining(&self) -> usize {
        match self {
            Self::Ascii(a) => a.rest.len(),
            Self::Binary(b) => b.bytes.len().saturating_sub(b.pos),
        }
    }

    /// The line of the current record (ASCII only; binary errors name the field instead).
    fn line(&self) -> Option<usize> {
        match self {
            Self::Ascii(a) => Some(a.line),
            Self::Binary(_) => None,
        }
    }

    /// Starts record `index` of `el`; in ASCII this moves to the next line.
    fn begin_record(&mut self, el: &Element, index: u64, path: &Path) -> Result<()> {
        if let Self::Ascii(a) = self {
            if !a.next_record() {
                return Err(DataError::parse(
                    path,
                    Some(a.line),
                    el.name.as_str(),
                    format!(
                        "truncated: file ends before {} {index} of {}",
                        el.name, el.count
                    ),
                ));
            }
            if a.bad_utf8 {
                return Err(DataError::parse(
                    path,
                    Some(a.line),
                    el.name.as_str(),
                    "line is not UTF-8 text",
                ));
            }
        }
        Ok(())
    }

    /// Ends a record; in ASCII the line must hold nothing more.
    fn end_record(&mut self, el: &Element, index: u64, path: &Path) -> Result<()> {
        if let Self::Ascii(a) = self
            && let Some(extra) = a.tokens.next()
        {
            return Err(DataError::parse(
                path,
                Some(a.line),
                el.name.as_str(),
                format!(
                    "{} {index}: more values than the header declares (extra {extra:?})",
                    el.name
                ),
            ));
        }
        Ok(())
    }

    /// Reads one value of type `ty`; `what` names it in errors (`"vertex 3 x"`).
    fn value(&mut self, ty: Scalar, what: &dyn Fn() -> String, path: &Path) -> Result<f64> {
        match self {
            Self::Ascii(a) => {
                let Some(tok) = a.tokens.next() else {
                    return Err(DataError::parse(
                        path,
                        Some(a.line),
                        what(),
                        "line ends early (missing value)",
                    ));
                };
                ty.parse_ascii(tok)
                    .map_err(|r| DataError::parse(path, Some(a.line), what(), r))
            }
            Self::Binary(b) => {
                let end = b.pos.checked_add(ty.size());
                let Some(chunk) = end.and_then(|e| b.bytes.get(b.pos..e)) else {
                    return Err(DataError::parse(
                        path,
                        None,
                        what(),
                        format!("truncated: file ends at byte {}", b.start + b.bytes.len()),
                    ));
                };
                b.pos += ty.size();
                ty.decode_le(chunk)
                    .ok_or_else(|| DataError::parse(path, None, what(), "internal decode error"))
            }
        }
    }

    /// Skips `n` values of type `ty` (an unwanted list).
    fn skip(&mut self, ty: Scalar, n: u64, what: &dyn Fn() -> String, path: &Path) -> Result<()> {
        match self {
            Self::Binary(b) => {
                let bytes = usize::try_from(n)
                    .ok()
                    .and_then(|n| n.checked_mul(ty.size()));
                match bytes
                    .and_then(|k| b.pos.checked_add(k))
                    .filter(|&e| e <= b.bytes.len())
                {
                    Some(end) => {
                        b.pos = end;
                        Ok(())
                    }
                    None => Err(DataError::parse(
                        path,
                        None,
                        what(),
                        format!("truncated: list of {n} values runs past the end of the file"),
                    )),
                }
            }
            Self::Ascii(_) => {
                for _ in 0..n {
                    self.value(ty, what, path)?;
                }
                Ok(())
            }
        }
    }

    fn has_trailing_data(&mut self) -> bool {
        match self {
            Self::Ascii(a) => a.next_record(),
            Self::Binary(b) => b.pos < b.bytes.len(),
        }
    }
}

/// Reads a list length: a non-negative integer.
fn list_len(
    body: &mut Body<'_>,
    ty: Scalar,
    what: &dyn Fn() -> String,
    path: &Path,
) -> Result<u64> {
    let line = body.line();
    let v = body.value(ty, what, path)?;
    if v < 0.0 {
        return Err(DataError::parse(
            path,
            line,
            what(),
            format!("negative list length {v}"),
        ));
    }
    // `ty` is an integer type of at most 32 bits, so `v` is an exact non-negative integer.
    Ok(v as u64)
}

/// Skips every record of an element cfpose does not use.
fn skip_element(body: &mut Body<'_>, el: &Element, path: &Path) -> Result<()> {
    if el.props.is_empty() {
        return Ok(());
    }
    for i in 0..el.count {
        body.begin_record(el, i, path)?;
        for p in &el.props {
            let what = || format!("{}[{i}].{}", el.name, p.name);
            match p.kind {
                Kind::Scalar(s) => {
                    body.value(s, &what, path)?;
                }
                Kind::List { count, item } => {
                    let n = list_len(body, count, &what, path)?;
                    body.skip(item, n, &what, path)?;
                }
            }
        }
        body.end_record(el, i, path)?;
    }
    Ok(())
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

/// Writes `mesh` as PLY in `unit` (metres are converted), atomically.
///
/// Properties: `x y z` (float), `nx ny nz` (float) when the mesh has normals, `red green blue
/// alpha` (uchar, alpha 255) when it has colours, `texture_u texture_v` (float) when it has
/// UVs; faces as `list uchar int vertex_indices`. Floats are 32-bit, as in BOP's files.
pub fn write_ply(path: &Path, mesh: &Mesh, unit: LengthUnit, encoding: PlyEncoding) -> Result<()> {
    let bytes = encode_ply(mesh, unit, encoding, path)?;
    io::write_atomic(path, &bytes)
}

/// The bytes [`write_ply`] writes; checks the mesh first.
fn encode_ply(
    mesh: &Mesh,
    unit: LengthUnit,
    encoding: PlyEncoding,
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
    });
    let unit_name = match unit {
        LengthUnit::Metre => "m",
        LengthUnit::Centimetre => "cm",
        LengthUnit::Millimetre => "mm",
    };
    let _ = writeln!(header, "comment written by cfpose, unit {unit_name}");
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
        PlyEncoding::BinaryLittleEndian => {
            for (i, p) in positions.iter().enumerate() {
                p.iter()
                    .for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
                if let Some(ns) = &normals {
                    ns[i]
                        .iter()
                        .for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
                }
                if let Some(cs) = &mesh.colors {
                    out.extend_from_slice(&cs[i]);
                    out.push(OPAQUE_ALPHA);
                }
                if let Some(uvs) = &mesh.uvs {
                    uvs[i]
                        .iter()
                        .for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
                }
            }
            for f in &mesh.faces {
                out.push(3);
                // Indices were checked to be below `n`, which fits i32.
                f.iter()
                    .for_each(|&v| out.extend_from_slice(&(v as i32).to_le_bytes()));
            }
        }
    }
    Ok(out)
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
                "binary_big_endian",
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
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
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
