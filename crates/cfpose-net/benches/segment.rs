//! `Segmenter::segment` per frame (normalisation, SegNet forward, argmax, object ids) at
//! 320x240 and 640x480, on 1 and 2 threads, for the `small` preset (or `--preset reference`)
//! with the 8 built-in objects. The weights are random: the time does not depend on them.
//!
//! `cargo bench -p cfpose-net --bench segment [-- --preset small --reps R]`
//! Prints the median ms per frame.

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::time::Instant;

use cfpose_data::sample::FrameImages;
use cfpose_net::model::SegNetConfig;
use cfpose_net::seg::{SegCard, Segmenter};
use image::RgbImage;
use tch::Device;

/// The built-in object set of `cfpose synth`.
const OBJECTS: u32 = 8;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

fn main() {
    let preset = arg("--preset").unwrap_or_else(|| "small".into());
    let reps: usize = arg("--reps").and_then(|v| v.parse().ok()).unwrap_or(20);
    tch::manual_seed(0);
    let objects: Vec<(u32, String)> = (1..=OBJECTS).map(|i| (i, format!("obj{i}"))).collect();
    let card = SegCard::new(
        SegNetConfig::preset(&preset, 0).unwrap(),
        &objects,
        "bench".into(),
    )
    .unwrap();
    let seg = Segmenter::new(card, Device::Cpu).unwrap();
    println!("Segmenter::segment, preset {preset}, median of {reps} (after 2 warm-up frames)");
    println!("| frame | 1 thread | 2 threads |");
    println!("| --- | ---: | ---: |");
    for (w, h) in [(320u32, 240u32), (640, 480)] {
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([
                (x * 7 % 256) as u8,
                (y * 5 % 256) as u8,
                ((x + y) % 256) as u8,
            ])
        });
        let frame = FrameImages::new(rgb, vec![1.0; (w * h) as usize]).unwrap();
        let mut cells = Vec::new();
        for threads in [1, 2] {
            tch::set_num_threads(threads);
            for _ in 0..2 {
                seg.segment(&frame).unwrap();
            }
            let times: Vec<f64> = (0..reps)
                .map(|_| {
                    let t0 = Instant::now();
                    let labels = seg.segment(&frame).unwrap();
                    std::hint::black_box(labels);
                    t0.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            cells.push(format!("{:.1} ms", median(times)));
        }
        println!("| {w}x{h} | {} | {} |", cells[0], cells[1]);
    }
}
