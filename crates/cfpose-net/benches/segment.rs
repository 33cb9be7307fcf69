//! `Segmenter::segment` per frame (normalisation, SegNet forward, argmax, object ids) at
//! 320x240 and 640x480, on 1 and 2 threads, for the `small` preset (or
//! `CFPOSE_BENCH_PRESET=reference`) with the 8 built-in objects. The weights are random: the
//! time does not depend on them.
//!
//! `cargo bench -p cfpose-net --bench segment [-- FILTER]` (criterion: the time per frame of
//! each frame size and thread count, `segment/PRESET/WxH/T threads`).

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use cfpose_data::sample::FrameImages;
use cfpose_net::model::SegNetConfig;
use cfpose_net::seg::{SegCard, Segmenter};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use image::RgbImage;
use tch::Device;

/// The built-in object set of `cfpose synth`.
const OBJECTS: u32 = 8;
/// Frames timed per thread count and size.
const SAMPLES: usize = 20;

fn segment(c: &mut Criterion) {
    let preset = std::env::var("CFPOSE_BENCH_PRESET").unwrap_or_else(|_| "small".into());
    tch::manual_seed(0);
    let objects: Vec<(u32, String)> = (1..=OBJECTS).map(|i| (i, format!("obj{i}"))).collect();
    let card = SegCard::new(
        SegNetConfig::preset(&preset, 0).unwrap(),
        &objects,
        "bench".into(),
    )
    .unwrap();
    let seg = Segmenter::new(card, Device::Cpu).unwrap();
    let mut group = c.benchmark_group(format!("segment/{preset}"));
    group.sample_size(SAMPLES);
    for (w, h) in [(320u32, 240u32), (640, 480)] {
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([
                (x * 7 % 256) as u8,
                (y * 5 % 256) as u8,
                ((x + y) % 256) as u8,
            ])
        });
        let frame = FrameImages::new(rgb, vec![1.0; (w * h) as usize]).unwrap();
        for threads in [1, 2] {
            let id = BenchmarkId::new(format!("{w}x{h}"), format!("{threads} threads"));
            group.bench_with_input(id, &frame, |b, frame| {
                tch::set_num_threads(threads);
                b.iter(|| seg.segment(frame).unwrap());
            });
        }
    }
    group.finish();
}

criterion_group!(benches, segment);
criterion_main!(benches);
