//! The segment classifier (the `segments` preset, `cfpose train-seg`'s default) end to end on
//! a tiny synthetic dataset: depth segments named by a crop classifier. libtorch picks other
//! kernels on other CPUs (AVX2 or AVX-512), so the assertions are wide margins against the
//! untrained network and an all-background prediction, not thresholds tuned on one CPU.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::make_dataset;

use cfpose_data::Dataset;
use cfpose_data::sample::FrameImages;
use cfpose_net::model::SegArch;
use cfpose_net::seg::preset::SegPreset;
use cfpose_net::seg::{self, SegDataConfig, SegRunConfig, SegTrainConfig, SegTrainer, Segmenter};
use cfpose_net::train::LogObserver;
use tch::Device;

fn config(data: &std::path::Path, seed: u64) -> SegRunConfig {
    SegRunConfig {
        preset: SegPreset::Segments.as_str().into(),
        model: SegPreset::Segments.model_config(0),
        // The preset's schedule on batches of 2 frames (the split has 4).
        train: SegTrainConfig {
            epochs: 60,
            batch_size: 2,
            val_frames: 0,
            threads: 1,
            seed,
            ..SegPreset::Segments.train_config()
        },
        data: SegDataConfig {
            dataset: data.to_path_buf(),
            format: None,
            train_split: "train".into(),
            val_split: "test".into(),
        },
    }
}

#[test]
fn a_trained_segment_classifier_beats_untrained_by_wide_margins() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let test = Dataset::open(&data, None, "test", None).unwrap();
    let dir = tmp.path().join("run");
    let mut trainer = SegTrainer::create(&dir, config(&data, 5), Device::Cpu).unwrap();
    let untrained = seg::evaluate(trainer.segmenter(), &test).unwrap();
    let summary = trainer.run(&mut LogObserver).unwrap();
    drop(trainer);
    assert_eq!(summary.epochs, 60);

    let segm = Segmenter::load(&dir, Device::Cpu).unwrap();
    assert_eq!(segm.card.config.arch, SegArch::Segments);
    assert_eq!(segm.card.config.crop_px, 32);
    let report = seg::evaluate(&segm, &test).unwrap();
    assert!(report.depth_refined);
    let (m, m0) = (report.miou.unwrap(), untrained.miou.unwrap());
    println!("test mIoU: trained {m:.3}, untrained {m0:.3}");
    // Three objects on a table, no distractors: the depth segments are the objects, so
    // naming them right gives almost the GT (0.944), and the untrained network names at
    // most one class (0.11-0.18). Over seeds 5-9: 0.944 but for seed 7 (0.710, one object
    // misnamed in a frame), the same with libtorch's AVX2 and its default kernels
    // (ATEN_CPU_CAPABILITY=default): the bound fails only with two objects misnamed.
    assert!(m > 0.6 && m > m0 + 0.3, "mIoU {m} vs untrained {m0}");

    // Without depth the classifier cannot run, and says so.
    let frame = FrameImages::load(&test.frames[0]).unwrap();
    let e = segm.segment_rgb(&frame.rgb).unwrap_err().to_string();
    assert!(e.contains("depth"), "{e}");
    let instances = segm.instances(&frame, 20).unwrap();
    assert!(!instances.is_empty());
}

#[test]
fn the_segment_classifier_refuses_pixel_losses() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let mut cfg = config(&data, 1);
    cfg.train.dice_weight = 0.5;
    let e = SegTrainer::create(&tmp.path().join("a"), cfg, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("train.dice_weight"), "{e}");
    let mut cfg = config(&data, 1);
    cfg.train.class_weighting = seg::ClassWeighting::InverseSqrtFrequency;
    let e = SegTrainer::create(&tmp.path().join("b"), cfg, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("train.class_weighting"), "{e}");
    let mut cfg = config(&data, 1);
    cfg.model.crop_px = 8;
    let e = SegTrainer::create(&tmp.path().join("c"), cfg, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("crop_px") && e.contains("16"), "{e}");
}

#[test]
fn prepared_frames_are_cached_within_the_limit_and_label_segments_by_majority() {
    use cfpose_data::depth_seg::DepthRefineConfig;
    use cfpose_net::seg::segments::{SegmentCache, SegmentFrame};
    use rand::SeedableRng;
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let train = Dataset::open(&data, None, "train", None).unwrap();
    let ids: Vec<u32> = std::iter::once(0)
        .chain(train.objects.keys().copied())
        .collect();
    let cfg = DepthRefineConfig::default();
    let direct = SegmentFrame::load(&train.frames[0], &ids, &cfg).unwrap();
    // Three objects stand on the table, no distractors: every object is one segment of its
    // own class (indices 1-3), whatever else the depth finds is background (index 0).
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let item = direct.item(None, &mut rng, 32);
    let mut objects: Vec<i64> = item.target.iter().copied().filter(|&t| t > 0).collect();
    objects.sort_unstable();
    assert_eq!(objects, [1, 2, 3], "{:?}", item.target);
    assert_eq!(item.image.len(), item.target.len() * 5 * 32 * 32);

    let cache = SegmentCache::new(train.frames.len(), direct.bytes());
    let a = cache.get(&train, 0, &ids, &cfg).unwrap();
    assert_eq!(*a, direct);
    let b = cache.get(&train, 0, &ids, &cfg).unwrap();
    assert!(
        std::sync::Arc::ptr_eq(&a, &b),
        "the first frame fits and is kept"
    );
    let c = cache.get(&train, 1, &ids, &cfg).unwrap();
    let d = cache.get(&train, 1, &ids, &cfg).unwrap();
    assert!(
        !std::sync::Arc::ptr_eq(&c, &d),
        "the second is over the limit: read again"
    );
    assert_eq!(*c, *d);
    assert!(cache.get(&train, 99, &ids, &cfg).is_err());
}
