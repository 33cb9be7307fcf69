//! Fuzz target: `parse_ply` on arbitrary bytes must return (Ok or Err), never panic, hang or
//! allocate what the input cannot hold. Run via `scripts/fuzz.sh`.
#![no_main]

use std::path::Path;

use cfpose_data::mesh::{LengthUnit, parse_ply};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The unit only scales the result; one is enough.
    let _ = parse_ply(data, Path::new("fuzz.ply"), LengthUnit::Millimetre);
});
