//! The sample builder and its loader (issue "Sample builder", "Speed"): samples per second
//! over whole epochs of a synthetic 640x480 BOP set, with 1 and 2 worker threads (4 and 8
//! too on machines with 8 and 16 cores), reference crops and `Resize { size: 80 }`, without
//! augmentation (evaluation: every instance) and with the training augmentation (one random
//! object per frame, jitter, occluders from other frames, translation noise). Also the cost
//! of decoding one frame's RGB + depth + mask PNGs alone, which bounds the rest.
//!
//! `cargo bench -p cfpose-data --bench sample` — prints samples per wall second and CPU
//! milliseconds per sample (steadier on a busy machine).

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use cfpose_data::sample::{
    CropMode, FrameImages, Loader, LoaderConfig, SampleConfig, SampleSet, SampleSetConfig,
};
use cfpose_data::synth::{self, OutputMode, SynthConfig, builtin_synth_objects};
use cfpose_data::{Dataset, DatasetFormat, imageio};

const SCENES: u32 = 2;
const FRAMES_PER_SCENE: u32 = 10;
const OBJECTS: usize = 5;
/// N and M of the reference on YCB-Video (the small preset uses fewer).
const NUM_POINTS: usize = 1000;
const NUM_MODEL_POINTS: usize = 500;
const BATCH: usize = 8;
/// Least samples per measurement (whole epochs are run).
const MIN_SAMPLES: usize = 200;

/// Linux reports `/proc` CPU times in USER_HZ ticks, 100 per second on x86.
const USER_HZ: f64 = 100.0;

/// CPU seconds (user + system) of this process, all threads, from `/proc/self/stat`.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / USER_HZ)
}

fn cpu_note(cpu_ms: Option<f64>) -> String {
    cpu_ms.map_or(String::new(), |c| format!(", {c:6.2} CPU ms/sample"))
}

fn run(ds: &Dataset, crop: CropMode, train: bool, workers: usize) {
    let sample = SampleConfig {
        crop,
        ..SampleConfig::reference(NUM_POINTS, NUM_MODEL_POINTS)
    };
    let cfg = SampleSetConfig::reference(DatasetFormat::Bop, sample, train);
    let set = Arc::new(SampleSet::new(ds.clone(), cfg).unwrap());
    let loader = Loader::new(
        set.clone(),
        LoaderConfig {
            batch_size: BATCH,
            workers,
            prefetch_batches: 2 * workers.max(1),
            shuffle: true,
            drop_last: false,
            seed: 1,
        },
    )
    .unwrap();
    let start = Instant::now();
    let cpu0 = cpu_seconds();
    let mut samples = 0usize;
    let mut lost = 0usize;
    let mut epoch = 0;
    while samples + lost < MIN_SAMPLES {
        epoch += 1;
        for b in loader.epoch(epoch) {
            let b = b.unwrap();
            samples += b.len();
            lost += b.lost.len();
            black_box(&b);
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu_ms = cpu0
        .zip(cpu_seconds())
        .map(|(a, b)| 1000.0 * (b - a) / samples.max(1) as f64);
    let crop_name = match crop {
        CropMode::Reference => "reference crops".to_string(),
        CropMode::Resize { size } => format!("resize {size}"),
    };
    println!(
        "{:<16} {:<5} {workers} worker(s): {samples:>4} samples ({lost} lost) in {wall:5.2} s = {:7.1} samples/s{}",
        crop_name,
        if train { "train" } else { "eval" },
        samples as f64 / wall,
        cpu_note(cpu_ms)
    );
}

/// Decoding alone: RGB + depth + one visible mask per item, one thread.
fn decode_only(ds: &Dataset) {
    let start = Instant::now();
    let mut n = 0;
    for f in &ds.frames {
        for inst in &f.instances {
            black_box(FrameImages::load(f).unwrap());
            black_box(imageio::read_mask(inst.mask_visib_path.as_ref().unwrap(), None).unwrap());
            n += 1;
        }
    }
    let ms = 1000.0 * start.elapsed().as_secs_f64() / f64::from(n);
    println!("decode only (rgb + depth + mask PNG), 1 thread: {ms:.2} ms per item");
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let cfg = SynthConfig {
        scenes: SCENES,
        frames_per_scene: FRAMES_PER_SCENE,
        objects_per_frame: (OBJECTS, OBJECTS),
        ..SynthConfig::default()
    };
    synth::generate(
        &root,
        &builtin_synth_objects(),
        &cfg,
        OutputMode::Create,
        &|| {},
    )
    .unwrap();
    let ds = Dataset::open(&root, None, "train", None).unwrap();
    let items: usize = ds.frames.iter().map(|f| f.instances.len()).sum();
    println!(
        "{} frames of {}x{}, {items} instances; N = {NUM_POINTS}, M = {NUM_MODEL_POINTS}, batch {BATCH}; {} CPUs",
        ds.frames.len(),
        cfg.width,
        cfg.height,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    decode_only(&ds);
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    // 1 and 2 always; more where the machine has the cores.
    let worker_counts: Vec<usize> = [1, 2, 4, 8]
        .into_iter()
        .filter(|&w| w <= 2 || w <= cpus / 2)
        .collect();
    for crop in [CropMode::Reference, CropMode::Resize { size: 80 }] {
        for train in [false, true] {
            for &workers in &worker_counts {
                run(&ds, crop, train, workers);
            }
        }
    }
}
