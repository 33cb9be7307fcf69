//! Shared by the integration tests: a tiny synthetic BOP dataset.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;

use cfpose_data::synth::{self, OutputMode, SynthConfig, builtin_synth_objects};

/// Three built-in objects at 320x240: `train` (4 frames) and `test` (2 frames), every object
/// in every frame, no distractors.
pub fn make_dataset(dir: &Path) {
    let objects: Vec<_> = builtin_synth_objects().into_iter().take(3).collect();
    for (split, frames, seed) in [("train", 4, 1), ("test", 2, 2)] {
        let cfg = SynthConfig {
            width: 320,
            height: 240,
            intrinsics: synth::default_intrinsics(320, 240),
            frames_per_scene: frames,
            split: split.into(),
            seed,
            objects_per_frame: (3, 3),
            distractors: (0, 0),
            distance_m: (0.4, 0.5),
            ..SynthConfig::default()
        };
        let mode = if split == "train" {
            OutputMode::Create
        } else {
            OutputMode::Append
        };
        synth::generate(dir, &objects, &cfg, mode, &|| {}).unwrap();
    }
}
