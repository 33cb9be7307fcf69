//! `Segmenter::segment` per frame at 320x240 and 640x480, on 1 and 2 threads, for the
//! `segments` preset (depth segments, crops, classifier, painting; or `CFPOSE_BENCH_PRESET=
//! unet|small|reference`: normalisation, forward, argmax, the depth clean-up) with the 9
//! built-in objects, on a rendered frame of 5 of them (`cfpose_data::synth::example_frame`).
//! The weights are random: the time does not depend on them (for `segments` a little: how
//! many segments there are does, not what they are called).
//!
//! `cargo bench -p cfpose-net --bench segment [-- FILTER]` (criterion: the time per frame of
//! each frame size and thread count, `segment/PRESET/WxH/T threads`).

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use cfpose_net::model::SegNetConfig;
use cfpose_net::seg::{SegCard, Segmenter};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use tch::Device;

/// The built-in object set of `cfpose synth`.
const OBJECTS: u32 = 9;
/// Objects in view.
const IN_VIEW: usize = 5;
/// Frames timed per thread count and size.
const SAMPLES: usize = 20;

fn segment(c: &mut Criterion) {
    let preset = std::env::var("CFPOSE_BENCH_PRESET").unwrap_or_else(|_| "segments".into());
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
        let frame = cfpose_data::synth::example_frame(w, h, IN_VIEW, 1)
            .unwrap()
            .frame;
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
