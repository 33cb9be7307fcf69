//! The PLY header: the format line, elements and their property types, up to `end_header`.

use std::path::Path;

use crate::{DataError, Result};

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Scalar {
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
    pub(super) fn from_name(name: &str) -> Option<Self> {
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
    pub(super) fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    pub(super) fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    /// Decodes one value in byte order `order`; `b` holds exactly [`Scalar::size`] bytes
    /// (`None` otherwise).
    pub(super) fn decode(self, b: &[u8], order: ByteOrder) -> Option<f64> {
        macro_rules! num {
            ($t:ty) => {{
                let bytes = b.try_into().ok()?;
                match order {
                    ByteOrder::Little => <$t>::from_le_bytes(bytes),
                    ByteOrder::Big => <$t>::from_be_bytes(bytes),
                }
            }};
        }
        Some(match self {
            Self::I8 => f64::from(num!(i8)),
            Self::U8 => f64::from(num!(u8)),
            Self::I16 => f64::from(num!(i16)),
            Self::U16 => f64::from(num!(u16)),
            Self::I32 => f64::from(num!(i32)),
            Self::U32 => f64::from(num!(u32)),
            Self::F32 => f64::from(num!(f32)),
            Self::F64 => num!(f64),
        })
    }

    /// Parses one ASCII token as this type; integers must be in range.
    pub(super) fn parse_ascii(self, tok: &str) -> std::result::Result<f64, String> {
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
pub(super) enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
pub(super) struct Property {
    pub(super) name: String,
    pub(super) kind: Kind,
}

#[derive(Debug, Clone)]
pub(super) struct Element {
    pub(super) name: String,
    pub(super) count: u64,
    pub(super) props: Vec<Property>,
    /// The header line of its `element` keyword, for errors about its properties.
    pub(super) line: usize,
}

impl Element {
    /// The fewest bytes one record can take in the body: binary sizes, or for ASCII one
    /// character and one separator per value. Bounds allocations by what the file can hold.
    pub(super) fn min_record_bytes(&self, format: Format) -> usize {
        self.props
            .iter()
            .map(|p| match (format, p.kind) {
                (Format::Ascii, _) => 2,
                (Format::Binary(_), Kind::Scalar(s)) => s.size(),
                (Format::Binary(_), Kind::List { count, .. }) => count.size(),
            })
            .sum()
    }

    pub(super) fn scalar_index(&self, name: &str) -> Option<usize> {
        self.props.iter().position(|p| p.name == name)
    }
}

/// The byte order of a binary body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ByteOrder {
    /// `binary_little_endian`.
    Little,
    /// `binary_big_endian`.
    Big,
}

/// The body encoding the `format` line names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Format {
    Ascii,
    Binary(ByteOrder),
}

#[derive(Debug)]
pub(super) struct Header {
    pub(super) format: Format,
    pub(super) elements: Vec<Element>,
    /// Byte offset of the body.
    pub(super) body_start: usize,
    /// Number of lines the header takes (the body's first line is this + 1).
    pub(super) lines: usize,
    /// The texture image of a `comment TextureFile NAME` line (BOP's and MeshLab's way of
    /// naming it), as written: a path relative to the PLY's folder.
    pub(super) texture_file: Option<String>,
}

/// The comment keyword that names the texture image.
const TEXTURE_FILE_COMMENT: &str = "TextureFile";

/// Splits the header off `bytes`. Lines end in `\n` (a `\r` before it is dropped).
pub(super) fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let mut pos = 0;
    let mut line_no = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture_file = None;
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
            Some("comment") => {
                if words.next() == Some(TEXTURE_FILE_COMMENT) {
                    // The rest of the line, so a name with spaces survives.
                    let name = text
                        .trim_start()
                        .trim_start_matches("comment")
                        .trim_start()
                        .trim_start_matches(TEXTURE_FILE_COMMENT)
                        .trim();
                    if !name.is_empty() && texture_file.is_none() {
                        texture_file = Some(name.to_owned());
                    }
                }
            }
            None | Some("obj_info") => {}
            Some("format") => {
                let enc = words.next().unwrap_or_default();
                let version = words.next().unwrap_or_default();
                format = Some(match enc {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::Binary(ByteOrder::Little),
                    "binary_big_endian" => Format::Binary(ByteOrder::Big),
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
        texture_file,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn format_of(line: &str) -> Format {
        let text = format!("ply\n{line}\nelement vertex 0\nproperty float x\nend_header\n");
        parse_header(text.as_bytes(), Path::new("h.ply"))
            .unwrap()
            .format
    }

    #[test]
    fn format_lines_and_byte_orders() {
        assert_eq!(format_of("format ascii 1.0"), Format::Ascii);
        assert_eq!(
            format_of("format binary_little_endian 1.0"),
            Format::Binary(ByteOrder::Little)
        );
        assert_eq!(
            format_of("format binary_big_endian 1.0"),
            Format::Binary(ByteOrder::Big)
        );
        let e = parse_header(
            b"ply\nformat binary_middle_endian 1.0\nend_header\n",
            Path::new("h.ply"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("line 2: format: unknown encoding"), "{e}");
    }

    #[test]
    fn decode_in_both_byte_orders() {
        for (s, v) in [
            (Scalar::I8, -5.0_f64),
            (Scalar::U8, 200.0),
            (Scalar::I16, -1234.0),
            (Scalar::U16, 54321.0),
            (Scalar::I32, -7_654_321.0),
            (Scalar::U32, 4_000_000_000.0),
            (Scalar::F32, 0.15625),
            (Scalar::F64, -1.0e-300),
        ] {
            let (le, be): (Vec<u8>, Vec<u8>) = match s {
                Scalar::I8 => (
                    (v as i8).to_le_bytes().into(),
                    (v as i8).to_be_bytes().into(),
                ),
                Scalar::U8 => (
                    (v as u8).to_le_bytes().into(),
                    (v as u8).to_be_bytes().into(),
                ),
                Scalar::I16 => (
                    (v as i16).to_le_bytes().into(),
                    (v as i16).to_be_bytes().into(),
                ),
                Scalar::U16 => (
                    (v as u16).to_le_bytes().into(),
                    (v as u16).to_be_bytes().into(),
                ),
                Scalar::I32 => (
                    (v as i32).to_le_bytes().into(),
                    (v as i32).to_be_bytes().into(),
                ),
                Scalar::U32 => (
                    (v as u32).to_le_bytes().into(),
                    (v as u32).to_be_bytes().into(),
                ),
                Scalar::F32 => (
                    (v as f32).to_le_bytes().into(),
                    (v as f32).to_be_bytes().into(),
                ),
                Scalar::F64 => (v.to_le_bytes().into(), v.to_be_bytes().into()),
            };
            assert_eq!(s.decode(&le, ByteOrder::Little), Some(v), "{s:?}");
            assert_eq!(s.decode(&be, ByteOrder::Big), Some(v), "{s:?}");
            assert_eq!(s.decode(&le[1..], ByteOrder::Little), None, "{s:?} short");
        }
    }
}
