//! The U-Net segmenter (the `unet` preset, `cfpose train-seg`'s default) end to end on a tiny
//! synthetic dataset. libtorch picks other kernels on other CPUs (AVX2 or AVX-512), so the
//! training run's figures differ from machine to machine: the assertions are wide relative
//! margins against the untrained network and an all-background prediction, not thresholds
//! tuned on one CPU.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::make_dataset;

use cfpose_data::Dataset;
use cfpose_data::masks::{InstanceSplit, LabelMap};
use cfpose_data::sample::FrameImages;
use cfpose_net::model::SegArch;
use cfpose_net::seg::preset::SegPreset;
use cfpose_net::seg::{
    self, Confusion, SegDataConfig, SegRunConfig, SegTrainConfig, SegTrainer, Segmenter,
};
use cfpose_net::train::LogObserver;
use tch::Device;

#[test]
fn a_trained_unet_beats_untrained_and_background_by_wide_margins() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let test = Dataset::open(&data, None, "test", None).unwrap();
    let mut all_bg = Confusion::new(&[0]);
    for f in &test.frames {
        let gt = seg::gt_label_map(f).unwrap();
        let bg = LabelMap::new(gt.width, gt.height, vec![0; gt.labels.len()]).unwrap();
        all_bg.add(&gt, &bg).unwrap();
    }
    assert_eq!(all_bg.miou(), (Some(0.0), 3));

    let cfg = SegRunConfig {
        preset: SegPreset::Unet.as_str().into(),
        model: SegPreset::Unet.model_config(0),
        // The `unet` preset's schedule of `cfpose train-seg`, on batches of 2 (4 frames).
        train: SegTrainConfig {
            epochs: 40,
            batch_size: 2,
            val_frames: 0,
            threads: 1,
            seed: 5,
            ..SegPreset::Unet.train_config()
        },
        data: SegDataConfig {
            dataset: data.clone(),
            format: None,
            train_split: "train".into(),
            val_split: "test".into(),
        },
    };
    let dir = tmp.path().join("run");
    let mut trainer = SegTrainer::create(&dir, cfg, Device::Cpu).unwrap();
    let untrained = seg::evaluate(trainer.segmenter(), &test).unwrap();
    trainer.run(&mut LogObserver).unwrap();
    drop(trainer);

    let segm = Segmenter::load(&dir, Device::Cpu).unwrap();
    assert_eq!(segm.card.config.arch, SegArch::UNet);
    let report = seg::evaluate(&segm, &test).unwrap();
    let (m, m0) = (report.miou.unwrap(), untrained.miou.unwrap());
    let bg = report.background_iou().unwrap();
    println!(
        "test mIoU: trained {m:.3}, untrained {m0:.3}, all background 0; background IoU {bg:.3}"
    );
    // Four training frames of one scene, tested on another scene (a new table texture):
    // 0.364–0.388 over seeds 5–7 with libtorch's AVX2 and its default (non-vector) kernels
    // (ATEN_CPU_CAPABILITY=default) on the network's own labels, 0.687 (seed 5, AVX2) since
    // `evaluate` cleans them with the depth, so the bound leaves a third for other kernels
    // even without the clean-up. The
    // background IoU is no test: trained on one table, the net still labels much of a new
    // one as objects.
    assert!(
        m > 0.25 && m > 3.0 * m0 && m > m0 + 0.2,
        "mIoU {m} vs untrained {m0}"
    );

    // The segmenter's own output splits into components; the GT labels give one instance
    // per object of the frame (one object per class here).
    let frame = FrameImages::load(&test.frames[0]).unwrap();
    let instances = segm.instances(&frame, 20).unwrap();
    assert!(!instances.is_empty());
    let gt = seg::gt_label_map(&test.frames[0]).unwrap();
    let per_class = gt.split_instances(InstanceSplit::Class, 1, None).masks;
    let mut ids: Vec<u32> = per_class.iter().map(|m| m.obj_id).collect();
    ids.sort_unstable();
    ids.dedup();
    assert!(
        !per_class.is_empty() && ids.len() == per_class.len(),
        "{ids:?}"
    );
}
