//! The PLY body, read value by value in any encoding: ASCII records are lines of tokens,
//! binary records packed values of the header's types in the file's byte order.

use std::path::Path;

use super::header::{ByteOrder, Element, Kind, Scalar};
use crate::{DataError, Result};

/// The body in either encoding, read value by value.
#[derive(Debug)]
pub(super) enum Body<'a> {
    Ascii(AsciiBody<'a>),
    Binary(BinaryBody<'a>),
}

#[derive(Debug)]
pub(super) struct AsciiBody<'a> {
    rest: &'a [u8],
    /// The line number of the current record.
    line: usize,
    tokens: std::vec::IntoIter<&'a str>,
    bad_utf8: bool,
}

#[derive(Debug)]
pub(super) struct BinaryBody<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// Offset of the body in the file, for error messages.
    start: usize,
    order: ByteOrder,
}

impl<'a> BinaryBody<'a> {
    /// The body `bytes`, starting at byte `start` of the file, in byte order `order`.
    pub(super) fn new(bytes: &'a [u8], start: usize, order: ByteOrder) -> Self {
        Self {
            bytes,
            pos: 0,
            start,
            order,
        }
    }
}

impl<'a> AsciiBody<'a> {
    /// The body `rest`, whose first line follows the `header_lines` of the header.
    pub(super) fn new(rest: &'a [u8], header_lines: usize) -> Self {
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
    pub(super) fn remaining(&self) -> usize {
        match self {
            Self::Ascii(a) => a.rest.len(),
            Self::Binary(b) => b.bytes.len().saturating_sub(b.pos),
        }
    }

    /// The line of the current record (ASCII only; binary errors name the field instead).
    pub(super) fn line(&self) -> Option<usize> {
        match self {
            Self::Ascii(a) => Some(a.line),
            Self::Binary(_) => None,
        }
    }

    /// Starts record `index` of `el`; in ASCII this moves to the next line.
    pub(super) fn begin_record(&mut self, el: &Element, index: u64, path: &Path) -> Result<()> {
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
    pub(super) fn end_record(&mut self, el: &Element, index: u64, path: &Path) -> Result<()> {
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
    pub(super) fn value(
        &mut self,
        ty: Scalar,
        what: &dyn Fn() -> String,
        path: &Path,
    ) -> Result<f64> {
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
                ty.decode(chunk, b.order)
                    .ok_or_else(|| DataError::parse(path, None, what(), "internal decode error"))
            }
        }
    }

    /// Skips `n` values of type `ty` (an unwanted list).
    pub(super) fn skip(
        &mut self,
        ty: Scalar,
        n: u64,
        what: &dyn Fn() -> String,
        path: &Path,
    ) -> Result<()> {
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

    pub(super) fn has_trailing_data(&mut self) -> bool {
        match self {
            Self::Ascii(a) => a.next_record(),
            Self::Binary(b) => b.pos < b.bytes.len(),
        }
    }
}

/// Reads a list length: a non-negative integer.
pub(super) fn list_len(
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
pub(super) fn skip_element(body: &mut Body<'_>, el: &Element, path: &Path) -> Result<()> {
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
