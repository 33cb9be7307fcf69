//! Pose results: BOP19 CSV (`inout.load_bop_results` / `save_bop_results`) and the
//! DenseFusion YCB layout (one `poses` row `[qw qx qy qz tx ty tz]` per PoseCNN ROI, metres).
//!
//! The CSV stores `t` in millimetres; [`Estimate`] holds metres. Rotations are checked with
//! [`ORTHONORMAL_TOLERANCE`] and reported, never repaired. Spec: `formats_and_metrics.md` §1.1
//! ("Results CSV") and §1.2 ("DenseFusion prediction files").

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use cfpose_geom::Pose;
use cfpose_geom::pose::ORTHONORMAL_TOLERANCE;

use crate::{DataError, Estimate, FrameInfo, MM_PER_M, Result, io};

/// The header line of a BOP19 results CSV.
pub const BOP19_CSV_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";
/// Fields per CSV row.
const BOP19_FIELDS: usize = 7;
/// The BOP checker's limit on how much the `time` of estimates of one image may differ
/// from the first estimate of that image, seconds.
pub const BOP19_TIME_TOLERANCE_S: f64 = 0.001;
/// `time` written when the run time is unknown.
pub const UNKNOWN_TIME_S: f64 = -1.0;
/// Score given to DenseFusion estimates (its result files carry none).
pub const DENSEFUSION_SCORE: f64 = 1.0;
/// Numbers per DenseFusion `poses` row: `qw qx qy qz tx ty tz`.
pub const DENSEFUSION_ROW_LEN: usize = 7;
/// The MAT variable that holds DenseFusion's poses.
const DENSEFUSION_MAT_VARIABLE: &str = "poses";
/// Names of the columns of a DenseFusion row, for error messages.
const DENSEFUSION_FIELDS: [&str; DENSEFUSION_ROW_LEN] = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"];

/// Parses BOP19 results CSV text; `path` only names the source in errors.
///
/// The header is optional (skipped when it is the first non-blank line), blank lines are
/// skipped, every row has exactly 7 fields. Errors name the line and the field. Estimates of
/// one image whose `time` differs by more than 1 ms are logged as a warning (the BOP checker
/// rejects such a file; [`write_bop19_csv`] refuses to write one).
pub fn parse_bop19_csv(text: &str, path: &Path) -> Result<Vec<Estimate>> {
    let mut estimates = Vec::new();
    let mut first = true;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if std::mem::take(&mut first) && is_header(line) {
            continue;
        }
        estimates.push(parse_row(line, line_no, path)?);
    }
    if let Some(msg) = first_time_inconsistency(&estimates) {
        tracing::warn!(
            "{}: {msg} (the BOP checker rejects this file)",
            path.display()
        );
    }
    Ok(estimates)
}

/// Reads a BOP19 results CSV (see [`parse_bop19_csv`]).
pub fn read_bop19_csv(path: &Path) -> Result<Vec<Estimate>> {
    parse_bop19_csv(&io::read_text(path)?, path)
}

fn is_header(line: &str) -> bool {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    fields == BOP19_CSV_HEADER.split(',').collect::<Vec<_>>()
}

fn parse_row(line: &str, line_no: usize, path: &Path) -> Result<Estimate> {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    if fields.len() != BOP19_FIELDS {
        return Err(DataError::parse(
            path,
            Some(line_no),
            "row",
            format!(
                "expected {BOP19_FIELDS} comma-separated fields, found {}",
                fields.len()
            ),
        ));
    }
    let err = |field: &str, reason: String| DataError::parse(path, Some(line_no), field, reason);
    let id = |k: usize, field: &str| -> Result<u32> {
        fields[k].parse::<u32>().map_err(|_| {
            err(
                field,
                format!("not a non-negative integer: {:?}", fields[k]),
            )
        })
    };
    let number = |tok: &str, field: &str| -> Result<f64> {
        let v: f64 = tok
            .parse()
            .map_err(|_| err(field, format!("not a number: {tok:?}")))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(err(field, format!("not finite: {tok:?}")))
        }
    };
    let numbers = |k: usize, field: &str, out: &mut [f64]| -> Result<()> {
        let toks: Vec<&str> = fields[k].split_ascii_whitespace().collect();
        if toks.len() != out.len() {
            return Err(err(
                field,
                format!(
                    "expected {} space-separated numbers, found {}",
                    out.len(),
                    toks.len()
                ),
            ));
        }
        for (slot, tok) in out.iter_mut().zip(toks) {
            *slot = number(tok, field)?;
        }
        Ok(())
    };
    let scene_id = id(0, "scene_id")?;
    let im_id = id(1, "im_id")?;
    let obj_id = id(2, "obj_id")?;
    let score = number(fields[3], "score")?;
    let mut r = [0.0; 9];
    numbers(4, "R", &mut r)?;
    let mut t_mm = [0.0; 3];
    numbers(5, "t", &mut t_mm)?;
    let time_s = number(fields[6], "time")?;
    let pose = Pose::from_row_major(&r, t_mm.map(|v| v / MM_PER_M), ORTHONORMAL_TOLERANCE)
        .map_err(|source| DataError::Geometry {
            path: path.to_path_buf(),
            line: Some(line_no),
            field: "R".into(),
            source,
        })?;
    Ok(Estimate {
        scene_id,
        im_id,
        obj_id,
        score,
        pose,
        time_s,
    })
}

/// The first image whose estimates' times differ from its first estimate's by more than
/// [`BOP19_TIME_TOLERANCE_S`] (the checker's rule), described.
fn first_time_inconsistency(estimates: &[Estimate]) -> Option<String> {
    let mut first_time: BTreeMap<(u32, u32), f64> = BTreeMap::new();
    for e in estimates {
        let t0 = *first_time.entry((e.scene_id, e.im_id)).or_insert(e.time_s);
        // Written so that a NaN time counts as inconsistent too.
        let consistent = (e.time_s - t0).abs() <= BOP19_TIME_TOLERANCE_S;
        if !consistent {
            return Some(format!(
                "scene {} image {}: time {} s differs from {t0} s by more than {BOP19_TIME_TOLERANCE_S} s",
                e.scene_id, e.im_id, e.time_s
            ));
        }
    }
    None
}

/// Writes estimates as a BOP19 results CSV, atomically: header, then one row per estimate
/// with `R` row-major and `t` in millimetres, every number in Rust's shortest round-trip
/// form (so write -> read is exact up to the mm <-> m conversion, < 1e-12).
///
/// Refuses (nothing is written) when the times of one image are inconsistent (the BOP
/// checker's 1 ms rule) or when a number is not finite.
pub fn write_bop19_csv(path: &Path, estimates: &[Estimate]) -> Result<()> {
    if let Some(msg) = first_time_inconsistency(estimates) {
        return Err(DataError::invalid(path, "time", msg));
    }
    let mut out = String::with_capacity(64 + estimates.len() * 160);
    out.push_str(BOP19_CSV_HEADER);
    out.push('\n');
    for (i, e) in estimates.iter().enumerate() {
        let r = e.pose.r_row_major();
        let t_mm = e.pose.t_array().map(|v| v * MM_PER_M);
        let bad = [
            ("score", !e.score.is_finite()),
            ("R", r.iter().any(|v| !v.is_finite())),
        ]
        .into_iter()
        .chain([("t", t_mm.iter().any(|v| !v.is_finite()))])
        .find(|&(_, bad)| bad);
        if let Some((field, _)) = bad {
            return Err(DataError::invalid(
                path,
                field,
                format!("estimate {i}: not finite"),
            ));
        }
        let join = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(" ");
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{}",
            e.scene_id,
            e.im_id,
            e.obj_id,
            e.score,
            join(&r),
            join(&t_mm),
            e.time_s
        );
    }
    io::write_atomic(path, out.as_bytes())
}

/// The BOP19 results file name `METHOD_DATASET-SPLIT.csv` (e.g. `densefusionrs_ycbv-test.csv`).
///
/// The BOP scripts split the name on `_` and then `-`, so `method` and `dataset` must not
/// contain either; `split` may hold one `-` before a split type (`test-primesense`).
pub fn bop19_results_file_name(method: &str, dataset: &str, split: &str) -> Result<String, String> {
    const FORBIDDEN: [char; 4] = ['_', '-', '.', '/'];
    for (what, value, forbidden) in [
        ("method", method, &FORBIDDEN[..]),
        ("dataset", dataset, &FORBIDDEN[..]),
        ("split", split, &['_', '.', '/'][..]),
    ] {
        if value.is_empty() {
            return Err(format!("BOP19 result file name: {what} is empty"));
        }
        if let Some(c) = value
            .chars()
            .find(|c| forbidden.contains(c) || c.is_whitespace())
        {
            return Err(format!(
                "BOP19 result file name: {what} {value:?} contains {c:?} (the BOP scripts split \
                 the name on '_' and '-')"
            ));
        }
    }
    if split.matches('-').count() > 1 {
        return Err(format!(
            "BOP19 result file name: split {split:?} has more than one '-'"
        ));
    }
    Ok(format!("{method}_{dataset}-{split}.csv"))
}

/// Reads a DenseFusion YCB result `.mat` (MAT v5): the `poses` variable, N x 7 double,
/// column-major, one row `[qw qx qy qz tx ty tz]` (metres) per PoseCNN ROI.
pub fn read_densefusion_ycb_mat(path: &Path) -> Result<Vec<[f64; DENSEFUSION_ROW_LEN]>> {
    let bytes = io::read_bytes(path)?;
    let mat = matfile::MatFile::parse(&bytes[..])
        .map_err(|e| DataError::parse(path, None, "mat", format!("not a MAT v5 file: {e}")))?;
    let var = DENSEFUSION_MAT_VARIABLE;
    let array = mat
        .find_by_name(var)
        .ok_or_else(|| DataError::invalid(path, var, "variable missing"))?;
    let size = array.size();
    let rows = match size.as_slice() {
        [n, c] if *c == DENSEFUSION_ROW_LEN => *n,
        // MATLAB's empty matrix: a frame with no ROI.
        [0, 0] => 0,
        _ => {
            return Err(DataError::invalid(
                path,
                var,
                format!("expected an N x {DENSEFUSION_ROW_LEN} array, found size {size:?}"),
            ));
        }
    };
    let matfile::NumericData::Double { real, .. } = array.data() else {
        return Err(DataError::invalid(path, var, "expected class double"));
    };
    if real.len() != rows * DENSEFUSION_ROW_LEN {
        return Err(DataError::invalid(
            path,
            var,
            format!("{} values for size {size:?}", real.len()),
        ));
    }
    let mut out = Vec::with_capacity(rows);
    for r in 0..rows {
        let mut row = [0.0; DENSEFUSION_ROW_LEN];
        for (c, slot) in row.iter_mut().enumerate() {
            // Column-major: element (r, c) at r + rows * c.
            *slot = real[r + rows * c];
            if !slot.is_finite() {
                return Err(DataError::invalid(
                    path,
                    format!("{var}[{r}].{}", DENSEFUSION_FIELDS[c]),
                    "not finite",
                ));
            }
        }
        out.push(row);
    }
    Ok(out)
}

/// Reads DenseFusion YCB results as text: 7 whitespace-separated numbers
/// (`qw qx qy qz tx ty tz`, metres) per line; blank lines are skipped.
pub fn read_densefusion_ycb_txt(path: &Path) -> Result<Vec<[f64; DENSEFUSION_ROW_LEN]>> {
    parse_densefusion_ycb_txt(&io::read_text(path)?, path)
}

fn parse_densefusion_ycb_txt(text: &str, path: &Path) -> Result<Vec<[f64; DENSEFUSION_ROW_LEN]>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.is_empty() {
            continue;
        }
        if toks.len() != DENSEFUSION_ROW_LEN {
            return Err(DataError::parse(
                path,
                Some(line_no),
                "row",
                format!(
                    "expected {DENSEFUSION_ROW_LEN} numbers, found {}",
                    toks.len()
                ),
            ));
        }
        let mut row = [0.0; DENSEFUSION_ROW_LEN];
        for ((slot, tok), field) in row.iter_mut().zip(toks).zip(DENSEFUSION_FIELDS) {
            let v: f64 = tok.parse().map_err(|_| {
                DataError::parse(path, Some(line_no), field, format!("not a number: {tok:?}"))
            })?;
            if !v.is_finite() {
                return Err(DataError::parse(path, Some(line_no), field, "not finite"));
            }
            *slot = v;
        }
        out.push(row);
    }
    Ok(out)
}

/// Turns DenseFusion rows into estimates for `frame`: row i belongs to `frame.rois[i]`.
/// All-zero rows (DenseFusion's mark for a failed ROI) are skipped as missing. Score is
/// [`DENSEFUSION_SCORE`], time [`UNKNOWN_TIME_S`]. `path` names the result file in errors.
pub fn densefusion_rows_to_estimates(
    rows: &[[f64; DENSEFUSION_ROW_LEN]],
    frame: &FrameInfo,
    path: &Path,
) -> Result<Vec<Estimate>> {
    if rows.len() != frame.rois.len() {
        return Err(DataError::invalid(
            path,
            DENSEFUSION_MAT_VARIABLE,
            format!(
                "{} rows, but scene {} image {} has {} ROIs",
                rows.len(),
                frame.scene_id,
                frame.im_id,
                frame.rois.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(rows.len());
    for (i, (row, roi)) in rows.iter().zip(&frame.rois).enumerate() {
        if row.iter().all(|&v| v == 0.0) {
            continue;
        }
        let geometry = |source| DataError::Geometry {
            path: path.to_path_buf(),
            line: None,
            field: format!("{DENSEFUSION_MAT_VARIABLE}[{i}]"),
            source,
        };
        let t_m = [row[4], row[5], row[6]];
        if t_m.iter().any(|v| !v.is_finite()) {
            return Err(geometry(cfpose_geom::GeomError::NonFinite {
                what: "translation",
            }));
        }
        let pose =
            Pose::from_quaternion_wxyz([row[0], row[1], row[2], row[3]], t_m).map_err(geometry)?;
        out.push(Estimate {
            scene_id: frame.scene_id,
            im_id: frame.im_id,
            obj_id: roi.obj_id,
            score: DENSEFUSION_SCORE,
            pose,
            time_s: UNKNOWN_TIME_S,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use cfpose_geom::{GeomError, Intrinsics};
    use nalgebra::{Matrix3, Vector3};

    use super::*;
    use crate::Roi;

    fn p() -> &'static Path {
        Path::new("res/x_lmo-test.csv")
    }

    /// Rotation by 90 degrees about z.
    const RZ90: &str = "0 -1 0 1 0 0 0 0 1";

    #[test]
    fn parses_rows_with_and_without_header() {
        let text = format!(
            "{BOP19_CSV_HEADER}\n2,3,1,0.9,{RZ90},10 -20 500.5,0.25\n\n 2 , 3 , 5 ,0.5,1 0 0 0 1 0 0 0 1,0 0 0,0.2505\r\n"
        );
        let est = parse_bop19_csv(&text, p()).unwrap();
        assert_eq!(est.len(), 2);
        let e = &est[0];
        assert_eq!(
            (e.scene_id, e.im_id, e.obj_id, e.score, e.time_s),
            (2, 3, 1, 0.9, 0.25)
        );
        assert_eq!(
            e.pose.r,
            Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        );
        assert_eq!(e.pose.t, Vector3::new(0.01, -0.02, 0.5005));
        assert_eq!(est[1].obj_id, 5);
        let no_header =
            parse_bop19_csv(&format!("2,3,1,0.9,{RZ90},10 -20 500.5,0.25\n"), p()).unwrap();
        assert_eq!(no_header[0], est[0]);
        assert!(parse_bop19_csv("", p()).unwrap().is_empty());
    }

    #[test]
    fn errors_name_line_and_field() {
        let good = format!("1,2,3,0.5,{RZ90},1 2 3,-1");
        let cases = [
            (good.replacen("1,", "-1,", 1), "line 2: scene_id"),
            (good.replacen(",2,", ",x,", 1), "line 2: im_id"),
            (good.replacen(",3,", ",3.5,", 1), "line 2: obj_id"),
            (good.replacen("0.5", "nan", 1), "line 2: score: not finite"),
            (good.replacen("0 -1 0", "0 -1", 1), "line 2: R: expected 9"),
            (
                good.replacen("0 -1 0", "0 -1 inf", 1),
                "line 2: R: not finite",
            ),
            (
                good.replacen("1 2 3", "1 2 z", 1),
                "line 2: t: not a number",
            ),
            (good.replacen(",-1", ",", 1), "line 2: time"),
            (good.replacen(",-1", "", 1), "line 2: row: expected 7"),
            (format!("{good},9"), "found 8"),
        ];
        for (row, needle) in cases {
            let text = format!("{BOP19_CSV_HEADER}\n{row}\n");
            let e = parse_bop19_csv(&text, p()).unwrap_err().to_string();
            assert!(
                e.starts_with("res/x_lmo-test.csv") && e.contains(needle),
                "{needle}: {e}"
            );
        }
        // A second header line is a bad row, not a header.
        let e = parse_bop19_csv(&format!("{good}\n{BOP19_CSV_HEADER}\n"), p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2: scene_id"), "{e}");
    }

    #[test]
    fn non_orthonormal_rotation_is_reported_not_fixed() {
        let text = "1,2,3,0.5,1 0 0 0 1.01 0 0 0 1,0 0 0,-1\n";
        match parse_bop19_csv(text, p()).unwrap_err() {
            DataError::Geometry {
                line,
                field,
                source,
                ..
            } => {
                assert_eq!((line, field.as_str()), (Some(1), "R"));
                assert!(
                    matches!(source, GeomError::NotOrthonormal { .. }),
                    "{source}"
                );
            }
            other => panic!("{other}"),
        }
        let mirror = "1,2,3,0.5,-1 0 0 0 1 0 0 0 1,0 0 0,-1\n";
        let e = parse_bop19_csv(mirror, p()).unwrap_err();
        assert!(
            matches!(
                e,
                DataError::Geometry {
                    source: GeomError::Reflection { .. },
                    ..
                }
            ),
            "{e}"
        );
    }

    fn estimate(scene_id: u32, im_id: u32, obj_id: u32, time_s: f64) -> Estimate {
        let r = cfpose_geom::pose::axis_angle([0.3, -0.5, 0.8], 1.234567890123);
        let t = Vector3::new(0.0123456789012345, -0.1, 0.987654321);
        Estimate {
            scene_id,
            im_id,
            obj_id,
            score: 0.123456789,
            pose: Pose::new(r, t),
            time_s,
        }
    }

    #[test]
    fn write_read_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m_lmo-test.csv");
        let est = vec![
            estimate(2, 3, 1, 0.5),
            estimate(2, 3, 5, 0.5005),
            estimate(2, 8, 1, -1.0),
        ];
        write_bop19_csv(&path, &est).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.123456789,"),
            "{text}"
        );
        let back = read_bop19_csv(&path).unwrap();
        assert_eq!(back.len(), est.len());
        for (a, b) in back.iter().zip(&est) {
            assert_eq!(
                (a.scene_id, a.im_id, a.obj_id, a.score, a.time_s),
                (b.scene_id, b.im_id, b.obj_id, b.score, b.time_s)
            );
            assert_eq!(a.pose.r, b.pose.r);
            assert!(
                (a.pose.t - b.pose.t).abs().max() < 1e-12,
                "{} vs {}",
                a.pose.t,
                b.pose.t
            );
        }
    }

    #[test]
    fn writer_refuses_inconsistent_times() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m_lmo-test.csv");
        let est = vec![
            estimate(2, 3, 1, 0.5),
            estimate(2, 4, 1, 9.0),
            estimate(2, 3, 5, 0.502),
        ];
        let e = write_bop19_csv(&path, &est).unwrap_err().to_string();
        assert!(e.contains("time") && e.contains("scene 2 image 3"), "{e}");
        assert!(!path.exists());
        let mut nan = estimate(1, 1, 1, 0.1);
        nan.score = f64::NAN;
        let e = write_bop19_csv(&path, &[nan]).unwrap_err().to_string();
        assert!(e.contains("score"), "{e}");
        // Reading such a file only warns.
        let text = format!("1,3,1,0.5,{RZ90},0 0 0,0.5\n1,3,2,0.5,{RZ90},0 0 0,0.6\n");
        assert_eq!(parse_bop19_csv(&text, p()).unwrap().len(), 2);
    }

    #[test]
    fn results_file_names() {
        assert_eq!(
            bop19_results_file_name("densefusionrs", "ycbv", "test").unwrap(),
            "densefusionrs_ycbv-test.csv"
        );
        assert_eq!(
            bop19_results_file_name("m", "tless", "test-primesense").unwrap(),
            "m_tless-test-primesense.csv"
        );
        for (m, d, s) in [
            ("dense_fusion", "ycbv", "test"),
            ("dense-fusion", "ycbv", "test"),
            ("", "ycbv", "test"),
            ("m", "y_cbv", "test"),
            ("m", "ycbv", ""),
        ] {
            assert!(bop19_results_file_name(m, d, s).is_err(), "{m} {d} {s}");
        }
        let e = bop19_results_file_name("a_b", "ycbv", "test").unwrap_err();
        assert!(e.contains("method") && e.contains("'_'"), "{e}");
    }

    /// A minimal MAT v5 writer for the tests: one uncompressed double matrix.
    fn mat_v5_double(name: &str, rows: u32, cols: u32, column_major: &[f64]) -> Vec<u8> {
        fn pad8(v: &mut Vec<u8>) {
            while !v.len().is_multiple_of(8) {
                v.push(0);
            }
        }
        const MI_INT8: u32 = 1;
        const MI_INT32: u32 = 5;
        const MI_UINT32: u32 = 6;
        const MI_DOUBLE: u32 = 9;
        const MI_MATRIX: u32 = 14;
        const MX_DOUBLE_CLASS: u32 = 6;
        let tag = |v: &mut Vec<u8>, ty: u32, len: usize| {
            v.extend_from_slice(&ty.to_le_bytes());
            v.extend_from_slice(&(len as u32).to_le_bytes());
        };
        let mut body = Vec::new();
        tag(&mut body, MI_UINT32, 8);
        body.extend_from_slice(&MX_DOUBLE_CLASS.to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes());
        tag(&mut body, MI_INT32, 8);
        body.extend_from_slice(&(rows as i32).to_le_bytes());
        body.extend_from_slice(&(cols as i32).to_le_bytes());
        tag(&mut body, MI_INT8, name.len());
        body.extend_from_slice(name.as_bytes());
        pad8(&mut body);
        tag(&mut body, MI_DOUBLE, column_major.len() * 8);
        column_major
            .iter()
            .for_each(|x| body.extend_from_slice(&x.to_le_bytes()));
        pad8(&mut body);
        let mut file = vec![b' '; 116];
        let text = b"MATLAB 5.0 MAT-file, written by the cfpose tests";
        file[..text.len()].copy_from_slice(text);
        file.extend_from_slice(&[0; 8]);
        file.extend_from_slice(&0x0100u16.to_le_bytes());
        file.extend_from_slice(b"IM");
        tag(&mut file, MI_MATRIX, body.len());
        file.extend_from_slice(&body);
        file
    }

    fn frame(obj_ids: &[u32]) -> FrameInfo {
        FrameInfo {
            scene_id: 48,
            im_id: 1,
            intrinsics: Intrinsics::new(1066.778, 1067.487, 312.9869, 241.3109).unwrap(),
            depth_scale_mm: 0.1,
            width: 640,
            height: 480,
            rgb_path: "x-color.png".into(),
            depth_path: None,
            label_path: None,
            instances: Vec::new(),
            rois: obj_ids
                .iter()
                .map(|&obj_id| Roi {
                    obj_id,
                    box_xyxy: [0.0, 0.0, 1.0, 1.0],
                })
                .collect(),
        }
    }

    #[test]
    fn densefusion_mat_reads_column_major_rows() {
        let dir = tempfile::tempdir().unwrap();
        let rows = [
            [1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3],
            [0.0; 7],
            [0.0, 0.0, 0.0, 1.0, -0.1, 0.0, 1.5],
        ];
        let column_major: Vec<f64> = (0..7)
            .flat_map(|c| rows.iter().map(move |r| r[c]))
            .collect();
        let path = dir.path().join("0000.mat");
        std::fs::write(&path, mat_v5_double("poses", 3, 7, &column_major)).unwrap();
        let read = read_densefusion_ycb_mat(&path).unwrap();
        assert_eq!(read, rows.to_vec());

        let est = densefusion_rows_to_estimates(&read, &frame(&[3, 14, 21]), &path).unwrap();
        assert_eq!(est.len(), 2, "the all-zero row is a missing estimate");
        assert_eq!((est[0].obj_id, est[1].obj_id), (3, 21));
        assert_eq!(
            (est[0].score, est[0].time_s, est[0].scene_id, est[0].im_id),
            (1.0, -1.0, 48, 1)
        );
        assert_eq!(est[0].pose.r, Matrix3::identity());
        assert_eq!(est[0].pose.t, Vector3::new(0.1, 0.2, 0.3));
        // q = (0, 0, 0, 1): 180 degrees about z.
        assert!(
            (est[1].pose.r - Matrix3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0))
                .abs()
                .max()
                < 1e-15
        );

        let e = densefusion_rows_to_estimates(&read, &frame(&[3, 14]), &path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("poses") && e.contains("3 rows") && e.contains("2 ROIs"),
            "{e}"
        );
    }

    #[test]
    fn densefusion_mat_rejects_wrong_shape_and_missing_variable() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.mat");
        std::fs::write(&path, mat_v5_double("poses", 2, 3, &[0.0; 6])).unwrap();
        let e = read_densefusion_ycb_mat(&path).unwrap_err().to_string();
        assert!(
            e.contains("bad.mat: poses") && e.contains("N x 7") && e.contains("[2, 3]"),
            "{e}"
        );
        std::fs::write(&path, mat_v5_double("other", 1, 7, &[0.0; 7])).unwrap();
        let e = read_densefusion_ycb_mat(&path).unwrap_err().to_string();
        assert!(e.contains("bad.mat: poses: variable missing"), "{e}");
        std::fs::write(&path, b"not a mat file").unwrap();
        assert!(read_densefusion_ycb_mat(&path).is_err());
    }

    #[test]
    fn densefusion_txt_rows() {
        let p = Path::new("r/0001.txt");
        let rows = parse_densefusion_ycb_txt("1 0 0 0 0.1 0.2 0.3\n\n0 0 0 0 0 0 0\n", p).unwrap();
        assert_eq!(rows, vec![[1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3], [0.0; 7]]);
        let e = parse_densefusion_ycb_txt("1 0 0 0 0.1 0.2\n", p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("r/0001.txt line 1") && e.contains("expected 7"),
            "{e}"
        );
        let e = parse_densefusion_ycb_txt("1 0 0 0 0.1 0.2 0.3\n1 0 0 0 0.1 x 0.3\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2: ty"), "{e}");
        let e = parse_densefusion_ycb_txt("1 0 inf 0 0.1 0.2 0.3\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1: qy: not finite"), "{e}");
        let zero_q = [[0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0]];
        let e = densefusion_rows_to_estimates(&zero_q, &frame(&[1]), p).unwrap_err();
        assert!(
            matches!(
                e,
                DataError::Geometry {
                    source: GeomError::ZeroQuaternion,
                    ..
                }
            ),
            "{e}"
        );
    }
}
