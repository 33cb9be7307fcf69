//! Fuzz target: `parse_bop19_csv` on arbitrary UTF-8 must return (Ok or Err), never panic.
//! Run via `scripts/fuzz.sh`.
#![no_main]

use std::path::Path;

use cfpose_data::results::parse_bop19_csv;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_bop19_csv(text, Path::new("fuzz.csv"));
    }
});
