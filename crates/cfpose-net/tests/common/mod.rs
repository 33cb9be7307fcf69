//! Shared by the integration tests (cfpose-net's and the binary's): a tiny synthetic BOP
//! dataset, the project's Python and the reference cases it writes.
#![allow(dead_code, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use cfpose_data::synth::{self, OutputMode, SynthConfig, builtin_synth_objects};
use tch::{Kind, Tensor};

/// Three built-in objects at 320x240: `train` (4 frames) and `test` (2 frames), every object
/// in every frame, no distractors.
pub fn make_dataset(dir: &Path) {
    make_dataset_sized(dir, 320, 240, 1);
}

/// [`make_dataset`] at `width` x `height` with `train_scenes` training scenes of 4 frames
/// each (the `test` split stays one scene of 2 frames).
pub fn make_dataset_sized(dir: &Path, width: u32, height: u32, train_scenes: u32) {
    let objects: Vec<_> = builtin_synth_objects().into_iter().take(3).collect();
    for (split, scenes, frames, seed) in [("train", train_scenes, 4, 1), ("test", 1, 2, 2)] {
        let cfg = SynthConfig {
            width,
            height,
            intrinsics: synth::default_intrinsics(width, height),
            scenes,
            frames_per_scene: frames,
            split: split.into(),
            seed,
            objects_per_frame: (3, 3),
            distractors: (0, 0),
            distance_m: (0.4, 0.5),
            // The plain look (no domain randomisation) the tests' margins were set on.
            ..SynthConfig::plain()
        };
        let mode = if split == "train" {
            OutputMode::Create
        } else {
            OutputMode::Append
        };
        synth::generate(dir, &objects, &cfg, mode, &|| {}).unwrap();
    }
}

/// The project's Python with torch (the virtualenv of `scripts/setup.sh`), or `None` after
/// printing why the caller's test skips (a panic under CI: `cfpose_testkit::require_or_skip`).
pub fn python() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let candidates = [
        std::env::var_os("VIRTUAL_ENV").map(|v| PathBuf::from(v).join("bin/python")),
        Some(root.join(".venv/bin/python")),
    ];
    let found = candidates.into_iter().flatten().find(|c| {
        Command::new(c)
            .args(["-c", "import torch"])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    cfpose_testkit::require_or_skip(found, "a python with torch", "run scripts/setup.sh")
}

/// The tensors of a reference case (`case.json` + raw little-endian `.bin` files written by
/// `tools/reference`): float32, float64 or int64.
pub fn read_case(dir: &Path) -> BTreeMap<String, Tensor> {
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("case.json")).unwrap()).unwrap();
    let mut out = BTreeMap::new();
    for (name, t) in json["tensors"].as_object().unwrap() {
        let bytes = std::fs::read(dir.join(t["file"].as_str().unwrap())).unwrap();
        let shape: Vec<i64> = t["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        let tensor = match t["dtype"].as_str().unwrap() {
            "float32" => Tensor::from_slice(
                &bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect::<Vec<_>>(),
            ),
            "float64" => Tensor::from_slice(
                &bytes
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                    .collect::<Vec<_>>(),
            ),
            "int64" => Tensor::from_slice(
                &bytes
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                    .collect::<Vec<_>>(),
            ),
            other => panic!("dtype {other}"),
        };
        out.insert(name.clone(), tensor.reshape(shape.as_slice()));
    }
    out
}

/// max |a - b| <= 1e-4 * max(1e-3, max |b|): 1e-4 relative to the tensor's scale.
pub fn assert_close(name: &str, a: &Tensor, b: &Tensor) {
    assert_eq!(a.size(), b.size(), "{name}: shapes");
    let a = a.to_kind(Kind::Double);
    let b = b.to_kind(Kind::Double);
    let diff = (&a - &b).abs().max().double_value(&[]);
    let scale = b.abs().max().double_value(&[]).max(1e-3);
    assert!(
        diff <= 1e-4 * scale,
        "{name}: max |diff| {diff:e} vs scale {scale:e}"
    );
}
