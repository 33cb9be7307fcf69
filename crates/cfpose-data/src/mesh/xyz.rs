//! YCB-Video `points.xyz`: one `x y z` per line, metres, YCB-Video model frame.

use std::path::Path;

use cfpose_geom::Vec3;

use crate::{DataError, Result, io};

/// Loads a `points.xyz` file (metres).
pub fn load_points_xyz(path: &Path) -> Result<Vec<Vec3>> {
    parse_points_xyz(&io::read_text(path)?, path)
}

/// Parses `points.xyz` text; `path` only names the source in errors. Blank lines are skipped.
pub fn parse_points_xyz(text: &str, path: &Path) -> Result<Vec<Vec3>> {
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let mut fields = line.split_whitespace();
        let Some(first) = fields.next() else { continue };
        let mut p = [0.0; 3];
        for (k, tok) in std::iter::once(first)
            .chain(fields.by_ref())
            .take(3)
            .enumerate()
        {
            let v: f64 = tok.parse().map_err(|_| {
                DataError::parse(
                    path,
                    Some(line_no),
                    ["x", "y", "z"][k],
                    format!("not a number: {tok:?}"),
                )
            })?;
            if !v.is_finite() {
                return Err(DataError::parse(
                    path,
                    Some(line_no),
                    ["x", "y", "z"][k],
                    "not finite",
                ));
            }
            p[k] = v;
        }
        let extra = fields.count();
        let given = line.split_whitespace().count();
        if given != 3 {
            return Err(DataError::parse(
                path,
                Some(line_no),
                "point",
                format!("expected 3 numbers, found {}", given.min(3 + extra)),
            ));
        }
        points.push(p);
    }
    if points.is_empty() {
        return Err(DataError::parse(
            path,
            None,
            "points",
            "file holds no points",
        ));
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        let p = Path::new("m/points.xyz");
        let pts = parse_points_xyz("0.1 0.2 0.3\n\n-1e-3 0 2.5\n", p).unwrap();
        assert_eq!(pts, vec![[0.1, 0.2, 0.3], [-1e-3, 0.0, 2.5]]);
        let e = parse_points_xyz("0.1 0.2\n", p).unwrap_err().to_string();
        assert!(
            e.contains("m/points.xyz line 1") && e.contains("expected 3"),
            "{e}"
        );
        let e = parse_points_xyz("0.1 0.2 0.3\n0.1 zz 0.3\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2: y"), "{e}");
        let e = parse_points_xyz("0 0 nan\n", p).unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
        assert!(parse_points_xyz("", p).is_err());
    }

    #[test]
    fn real_ycb_points_when_present() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/ycbv_sample/models/025_mug/points.xyz");
        if !path.exists() {
            eprintln!(
                "skipped: {} not found (the shared sample data is absent)",
                path.display()
            );
            return;
        }
        let pts = load_points_xyz(&path).unwrap();
        assert_eq!(pts.len(), 2621);
        // A mug is about 12 cm across: every point within 10 cm of the origin.
        assert!(
            pts.iter()
                .all(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() < 0.1)
        );
    }
}
