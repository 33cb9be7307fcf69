//! Replays the fuzz regression inputs in `tests/fuzz_regressions/{ply,results_csv}/`: inputs
//! that once crashed or hung a parser (copied there by `scripts/fuzz.sh`) and hand-made nasty
//! ones (`nasty_*`, which must be rejected). Every input must return, Ok or Err, without a
//! panic.

// A test binary: its helpers may fail loudly.
#![allow(clippy::unwrap_used)]

use std::fs;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use cfpose_data::mesh::{LengthUnit, parse_ply};
use cfpose_data::results::parse_bop19_csv;

/// Files whose names start with this must be rejected by the parser.
const NASTY_PREFIX: &str = "nasty_";

fn inputs(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions")
        .join(target);
    let mut files: Vec<PathBuf> = fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "{} holds no regression inputs",
        dir.display()
    );
    files
}

fn is_nasty(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with(NASTY_PREFIX))
}

/// Runs `parse` on every input of `target`; returns how many were checked.
fn replay(target: &str, parse: impl Fn(&[u8], &Path) -> Option<Result<(), String>>) -> usize {
    let mut checked = 0;
    for path in inputs(target) {
        let bytes = fs::read(&path).unwrap();
        let outcome = catch_unwind(AssertUnwindSafe(|| parse(&bytes, &path)));
        let Ok(result) = outcome else {
            panic!("{}: the parser panicked", path.display());
        };
        let Some(result) = result else { continue };
        checked += 1;
        if is_nasty(&path) {
            assert!(
                result.is_err(),
                "{}: a nasty input was accepted",
                path.display()
            );
        }
    }
    checked
}

#[test]
fn ply_regressions_return_without_panicking() {
    let n = replay("ply", |bytes, path| {
        Some(
            parse_ply(bytes, path, LengthUnit::Millimetre)
                .map(|_| ())
                .map_err(|e| e.to_string()),
        )
    });
    assert!(n > 0);
}

/// Big-endian PLY is read (it once was rejected): the one-vertex file parses to its vertex,
/// and a truncated big-endian body is an error that says so, not a refusal of the format.
#[test]
fn big_endian_ply_reads_and_its_truncation_is_named() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/ply");
    let path = dir.join("big_endian_one_vertex.ply");
    let mesh = parse_ply(&fs::read(&path).unwrap(), &path, LengthUnit::Millimetre).unwrap();
    assert_eq!(mesh.vertices_m, vec![[0.0; 3]]);
    assert!(mesh.faces.is_empty());
    let path = dir.join("nasty_big_endian_truncated.ply");
    let err = parse_ply(&fs::read(&path).unwrap(), &path, LengthUnit::Millimetre)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("nasty_big_endian_truncated.ply")
            && err.contains("vertex[1].x")
            && err.contains("truncated"),
        "{err}"
    );
    assert!(!err.contains("not supported"), "{err}");
}

#[test]
fn results_csv_regressions_return_without_panicking() {
    let n = replay("results_csv", |bytes, path| {
        // As the fuzz target: only UTF-8 inputs reach the parser.
        let text = std::str::from_utf8(bytes).ok()?;
        Some(
            parse_bop19_csv(text, path)
                .map(|_| ())
                .map_err(|e| e.to_string()),
        )
    });
    assert!(n > 0);
}
