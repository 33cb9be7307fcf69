//! The whole `synth` pipeline at 640x480 with 5 annotated objects on the table: scene
//! sampling, rendering (scene + one solo render per object), the sensor model, the bop19
//! visibility test, PNG writing (rgb, 16-bit depth, two masks per object) and the BOP JSON.
//! Reported single-threaded (one rayon thread) and multi-threaded (frames in parallel), with
//! the fast PNG setting the generator uses and with the `png` crate's default for comparison;
//! plus the scene render alone. Then the cost of each sim-to-real element of issue 13: the
//! plain configuration (the look before it), everything on (the default), and everything on
//! but one, interleaved over a few rounds (median frames/s, ratios against plain measured in
//! the same run, so other load on the machine cancels out).
//!
//! `cargo bench -p cfpose-data --bench synth` — target: >= 25 frames/s on 2 cores.
//!
//! `cargo bench -p cfpose-data --bench synth -- profile plain|all|no-specular|no-lights FRAMES` runs one
//! configuration once on one thread (one scene of FRAMES frames) and nothing else: the run to
//! put under `valgrind --tool=callgrind`, whose instruction counts do not depend on the
//! machine's load.

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::time::Instant;

use cfpose_data::render::{Camera, Light, RenderObject, RenderOptions, render};
use cfpose_data::synth::{
    self, OutputMode, PngCompression, SensorConfig, SynthConfig, builtin_synth_objects, rng_for,
};

const SCENES: u32 = 4;
const FRAMES_PER_SCENE: u32 = 10;
const OBJECTS: usize = 5;
const RENDER_REPEATS: u32 = 40;
/// Interleaved rounds of the realism ablation.
const ABLATION_ROUNDS: usize = 3;

fn config(compression: PngCompression, parallel: bool) -> SynthConfig {
    SynthConfig {
        scenes: SCENES,
        frames_per_scene: FRAMES_PER_SCENE,
        objects_per_frame: (OBJECTS, OBJECTS),
        distractors: (0, 0),
        parallel_frames: parallel,
        png_compression: compression,
        ..SynthConfig::default()
    }
}

/// Frames per second of one generator run on `threads` threads.
fn fps(threads: usize, cfg: &SynthConfig) -> f64 {
    generate_once(threads, cfg).frames_per_second()
}

/// One generator run of the built-in objects on `threads` threads into a temporary folder.
fn generate_once(threads: usize, cfg: &SynthConfig) -> synth::SynthSummary {
    let objects = builtin_synth_objects();
    let dir = tempfile::tempdir().unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let out = dir.path().join("ds");
    pool.install(|| synth::generate(&out, &objects, cfg, OutputMode::Create, &|| {}))
        .unwrap()
}

/// Plain, all on, and all on but one element, interleaved; prints a Markdown table.
fn realism_ablation(threads: usize) {
    let all = config(PngCompression::Fast, true);
    let plain = all.clone().without_randomisation();
    let no_sensor_colour = SensorConfig {
        white_balance: 0.0,
        exposure_jitter_ev: 0.0,
        gamma_jitter: 0.0,
        ..all.sensor
    };
    let no_holes = SensorConfig {
        hole_dropout: 0.0,
        ..all.sensor
    };
    let configs: Vec<(&str, SynthConfig)> = vec![
        (
            "plain (`without_randomisation`, the look before #13)",
            plain,
        ),
        ("all on (the default)", all.clone()),
        (
            "all on but random lights (`lights: None`)",
            SynthConfig {
                lights: None,
                ..all.clone()
            },
        ),
        (
            "all on but highlights (`specular: None`)",
            SynthConfig {
                specular: None,
                ..all.clone()
            },
        ),
        (
            "all on but procedural backgrounds",
            SynthConfig {
                procedural_background: false,
                ..all.clone()
            },
        ),
        (
            "all on but intrinsics jitter",
            SynthConfig {
                intrinsics_jitter: None,
                ..all.clone()
            },
        ),
        (
            "all on but white balance / exposure / gamma",
            SynthConfig {
                sensor: no_sensor_colour,
                ..all.clone()
            },
        ),
        (
            "all on but dark / specular depth holes",
            SynthConfig {
                sensor: no_holes,
                ..all.clone()
            },
        ),
        (
            "all on but stable resting poses (box faces)",
            SynthConfig {
                placement: synth::Placement::Table,
                ..all.clone()
            },
        ),
    ];
    let mut runs: Vec<Vec<f64>> = vec![Vec::new(); configs.len()];
    for _ in 0..ABLATION_ROUNDS {
        for (r, (_, cfg)) in runs.iter_mut().zip(&configs) {
            r.push(fps(threads, cfg));
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let medians: Vec<f64> = runs.iter_mut().map(median).collect();
    println!(
        "\nrealism ablation, {threads} thread(s), median of {ABLATION_ROUNDS} interleaved rounds:"
    );
    println!("| configuration | frames/s | vs plain |");
    println!("| --- | ---: | ---: |");
    for ((label, _), m) in configs.iter().zip(&medians) {
        println!("| {label} | {m:.1} | {:.2} |", m / medians[0]);
    }
}

fn run(label: &str, threads: usize, cfg: &SynthConfig) {
    let s = generate_once(threads, cfg);
    println!(
        "{label:<44} {threads} thread(s): {:>3} frames in {:6.2} s = {:6.1} frames/s (mean visib {:.2})",
        s.frames,
        s.seconds,
        s.frames_per_second(),
        s.mean_visib_fract
    );
}

fn render_only() {
    let objects = builtin_synth_objects();
    let cfg = config(PngCompression::Fast, false);
    let mut rng = rng_for(cfg.seed, 0, None);
    let resting = synth::scene::resting_poses_of(&objects, &cfg);
    let scene = synth::scene::sample_scene(&mut rng, &objects, &resting, &cfg);
    let view = synth::scene::sample_view(&mut rng, &scene, &cfg);
    let camera = Camera {
        intrinsics: cfg.intrinsics,
        width: cfg.width,
        height: cfg.height,
    };
    let list: Vec<RenderObject> = scene
        .objects
        .iter()
        .enumerate()
        .map(|(i, p)| RenderObject {
            mesh: &objects[p.index].mesh,
            pose: view.camera_from_world.compose(&p.world_from_model),
            shading: objects[p.index].shading(),
            instance_id: i as u16 + 1,
        })
        .collect();
    let triangles: usize = list.iter().map(|o| o.mesh.faces.len()).sum();
    for parallel in [false, true] {
        let opts = RenderOptions {
            parallel,
            ..RenderOptions::default()
        };
        let t = Instant::now();
        for _ in 0..RENDER_REPEATS {
            std::hint::black_box(render(&camera, &list, &Light::default(), &opts));
        }
        let s = t.elapsed().as_secs_f64() / f64::from(RENDER_REPEATS);
        println!(
            "scene render alone ({} objects, {triangles} triangles, colour, parallel {parallel}): {:.2} ms",
            list.len(),
            s * 1e3
        );
    }
}

/// `profile plain|all FRAMES`: one configuration, one thread, one scene.
fn profile(which: &str, frames: u32) {
    let all = SynthConfig {
        scenes: 1,
        frames_per_scene: frames,
        ..config(PngCompression::Fast, false)
    };
    let cfg = match which {
        "plain" => all.without_randomisation(),
        "no-specular" => SynthConfig {
            specular: None,
            ..all
        },
        "no-lights" => SynthConfig {
            lights: None,
            ..all
        },
        _ => all,
    };
    run(&format!("profile {which}"), 1, &cfg);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "profile") {
        let which = args.get(i + 1).map_or("all", String::as_str);
        let frames = args.get(i + 2).and_then(|f| f.parse().ok()).unwrap_or(4);
        profile(which, frames);
        return;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "synth pipeline, 640x480, {OBJECTS} objects, {SCENES} scenes x {FRAMES_PER_SCENE} frames, {cores} cores"
    );
    render_only();
    run(
        "whole pipeline, PNG fast",
        1,
        &config(PngCompression::Fast, false),
    );
    run(
        "whole pipeline, PNG fast",
        cores,
        &config(PngCompression::Fast, true),
    );
    run(
        "whole pipeline, PNG balanced (png default)",
        cores,
        &config(PngCompression::Balanced, true),
    );
    realism_ablation(cores);
}
