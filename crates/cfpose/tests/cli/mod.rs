//! Running the `cfpose` binary from the CLI tests: its combined output, success or failure
//! asserted with the output in the message, and a tiny synthetic dataset.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

/// Runs `cfpose ARGS`; returns whether it succeeded and stdout + stderr.
pub fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cfpose"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Runs `cfpose ARGS`, which must succeed; returns its output.
pub fn ok(args: &[&str]) -> String {
    let (success, text) = run(args);
    assert!(success, "cfpose {args:?} failed:\n{text}");
    text
}

/// Runs `cfpose ARGS`, which must fail; returns its output.
pub fn fails(args: &[&str]) -> String {
    let (success, text) = run(args);
    assert!(!success, "cfpose {args:?} should have failed:\n{text}");
    text
}

/// `cfpose synth` of one 320x240 scene of the built-in objects into `data`'s `split`, in the
/// plain look (no domain randomisation) the tests' margins were set on.
pub fn synth(data: &Path, split: &str, frames: &str, seed: &str, append: bool) {
    let mut a = vec![
        "synth",
        "--out",
        data.to_str().unwrap(),
        "--split",
        split,
        "--scenes",
        "1",
        "--frames",
        frames,
        "--size",
        "320x240",
        "--seed",
        seed,
        "--plain",
    ];
    if append {
        a.push("--append");
    }
    ok(&a);
}
