//! The segmentation network end to end on a tiny synthetic dataset: a short training run
//! fits its training frames and beats an untrained network and an all-background prediction
//! on held-out frames, its folder round-trips, box masks stay in their boxes, runs are
//! reproducible per seed, and a diverging run stops keeping its last weights.
//!
//! The accuracy bounds hold across CPUs: libtorch picks other kernels on AVX2-only and
//! AVX-512 machines (try `ATEN_CPU_CAPABILITY=default`), and a few dozen steps on a handful of
//! frames end in visibly different networks. Measured over seeds 5–7 with the AVX2 and the
//! default kernels (held-out mIoU 0.30–0.38, best held-out object 0.70–0.79, held-out
//! background 0.38–0.75, training mIoU 0.58–0.75, training background 0.88–0.93, loss ratio
//! 0.13–0.23), each bound keeps a clear margin below the worst run and far above what an
//! untrained network or an all-background prediction scores. Those figures are of the
//! network's own labels; `evaluate` now cleans them with the depth
//! (`cfpose_data::depth_seg`), which raises the held-out mIoU (0.567 for seed 5 with AVX2),
//! so the bounds hold with more room.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::Mutex;

mod common;
use common::{make_dataset, make_dataset_sized};

use cfpose_data::Dataset;
use cfpose_data::masks::{LabelMap, ObjectBox};
use cfpose_data::sample::FrameImages;
use cfpose_net::model::SegNetConfig;
use cfpose_net::seg::{
    self, Confusion, SEG_CARD_FILE, SEG_WEIGHTS_FILE, SegCard, SegDataConfig, SegKeep,
    SegRunConfig, SegTrainConfig, SegTrainer, Segmenter,
};
use cfpose_net::train::{BEST_DIR, LogObserver, read_log};
use tch::Device;

/// The accuracy run's dataset: 160x120 frames (a quarter of the pixels of [`make_dataset`]) so
/// three training scenes and enough steps to converge fit in seconds.
const FIT_SIZE: (u32, u32) = (160, 120);
const FIT_TRAIN_SCENES: u32 = 3;
const FIT_EPOCHS: usize = 40;
/// Held-out mIoU above the untrained network's by at least this much.
const HELD_OUT_MIOU_GAIN: f64 = 0.2;
/// The best held-out object IoU at least this: an object is found, not guessed.
const HELD_OUT_BEST_OBJECT_IOU: f64 = 0.5;
/// Held-out background IoU at least this: objects are not painted over the whole frame
/// (which scores 0). The unseen scene's background is where a net this small errs most.
const HELD_OUT_BACKGROUND_IOU: f64 = 0.25;
/// The training frames are fitted: their mIoU and background IoU at least these.
const TRAIN_MIOU: f64 = 0.45;
const TRAIN_BACKGROUND_IOU: f64 = 0.8;
/// The last epoch's mean training loss below this fraction of the first step's.
const LOSS_RATIO: f64 = 0.5;

/// libtorch's generator is global: tests that seed it must not interleave.
static TORCH_RNG: Mutex<()> = Mutex::new(());

fn run_config(dataset: &Path, epochs: usize) -> SegRunConfig {
    SegRunConfig {
        preset: "small".into(),
        model: SegNetConfig::small(0),
        train: SegTrainConfig {
            epochs,
            batch_size: 2,
            lr: 3e-3,
            anneal_lr_to: Some(0.05),
            val_frames: 0,
            workers: 1,
            threads: 1,
            log_every: 1,
            seed: 5,
            ..SegTrainConfig::default()
        },
        data: SegDataConfig {
            dataset: dataset.to_path_buf(),
            format: None,
            train_split: "train".into(),
            val_split: "test".into(),
        },
    }
}

fn lock() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn slow_a_trained_segnet_beats_untrained_and_background_and_round_trips() {
    let _rng = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset_sized(&data, FIT_SIZE.0, FIT_SIZE.1, FIT_TRAIN_SCENES);
    let train = Dataset::open(&data, None, "train", None).unwrap();
    let test = Dataset::open(&data, None, "test", None).unwrap();

    // The baselines: an all-background prediction, and the untrained network of the run.
    let mut all_bg = Confusion::new(&[0]);
    for f in &test.frames {
        let gt = seg::gt_label_map(f).unwrap();
        let bg = LabelMap::new(gt.width, gt.height, vec![0; gt.labels.len()]).unwrap();
        all_bg.add(&gt, &bg).unwrap();
    }
    let (bg_miou, objects) = all_bg.miou();
    assert_eq!(
        (bg_miou, objects),
        (Some(0.0), 3),
        "three objects, none found"
    );
    let bg_accuracy = all_bg.pixel_accuracy();

    let dir = tmp.path().join("run");
    let mut trainer = SegTrainer::create(&dir, run_config(&data, FIT_EPOCHS), Device::Cpu).unwrap();
    let untrained = seg::evaluate(trainer.segmenter(), &test).unwrap();
    let summary = trainer.run(&mut LogObserver).unwrap();
    assert_eq!(
        (summary.epochs, summary.stopped_by.name()),
        (FIT_EPOCHS, "epochs")
    );
    let weights = trainer.class_weights().unwrap();
    assert!(weights[1..].iter().all(|&w| w > weights[0]), "{weights:?}");
    drop(trainer);

    // The best weights, as a fresh process would load them.
    let segm = Segmenter::load(&dir, Device::Cpu).unwrap();
    let report = seg::evaluate(&segm, &test).unwrap();
    let (m, m0) = (report.miou.unwrap(), untrained.miou.unwrap());
    println!(
        "test mIoU: trained {m:.3}, untrained {m0:.3}, all background 0; pixel accuracy \
         {:.3} vs {bg_accuracy:.3} for all background",
        report.pixel_accuracy
    );
    // Twelve training frames, tested on another scene: far from perfect, but far from the
    // baselines' 0.
    assert!(m > m0 + HELD_OUT_MIOU_GAIN, "mIoU {m} vs untrained {m0}");
    // Not by painting everything: some background stays background and an object is found
    // well (the untrained network, like an all-background guess, finds none).
    assert!(
        report.background_iou().unwrap() > HELD_OUT_BACKGROUND_IOU,
        "{report:?}"
    );
    let best_object = report.classes[1..]
        .iter()
        .filter_map(|c| c.iou)
        .fold(0.0, f64::max);
    assert!(best_object > HELD_OUT_BEST_OBJECT_IOU, "{report:?}");
    assert_eq!(report.miou_classes, 3);
    // The frames it trained on are fitted, background included.
    let fit = seg::evaluate(&segm, &train).unwrap();
    println!(
        "train mIoU {:.3}, background IoU {:.3}",
        fit.miou.unwrap(),
        fit.background_iou().unwrap()
    );
    assert!(fit.miou.unwrap() > TRAIN_MIOU, "{fit:?}");
    assert!(
        fit.background_iou().unwrap() > TRAIN_BACKGROUND_IOU,
        "{fit:?}"
    );
    // The best epoch's validation (same split, every frame) is this evaluation.
    let best: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(BEST_DIR).join("best.json")).unwrap(),
    )
    .unwrap();
    assert!((best["val_miou"].as_f64().unwrap() - m).abs() < 1e-9);
    assert_eq!(summary.best_miou, Some(m));
    let epochs = read_log(&dir, "epoch").unwrap();
    assert_eq!(epochs.len(), FIT_EPOCHS);
    let steps = read_log(&dir, "step").unwrap();
    let first = steps[0]["loss"].as_f64().unwrap();
    let last = epochs[FIT_EPOCHS - 1]["train_loss"].as_f64().unwrap();
    println!("training loss {first:.3} -> {last:.3}");
    assert!(last < LOSS_RATIO * first, "loss {first} -> {last}");

    // The folder round-trips: saving the loaded network and loading it again segments alike.
    let copy = tmp.path().join("copy");
    segm.save(&copy).unwrap();
    for f in [SEG_CARD_FILE, SEG_WEIGHTS_FILE] {
        assert!(copy.join(f).is_file(), "{f}");
    }
    let again = Segmenter::load(&copy, Device::Cpu).unwrap();
    assert_eq!(again.card, segm.card);
    let frame = FrameImages::load(&test.frames[0]).unwrap();
    let labels = segm.segment(&frame).unwrap();
    assert_eq!(labels, again.segment(&frame).unwrap());

    // Box masks stay inside their boxes, on pixels with depth, and find the objects.
    let boxes: Vec<ObjectBox> = test.frames[0]
        .instances
        .iter()
        .map(|i| ObjectBox {
            obj_id: i.obj_id,
            bbox: i.bbox_visib.unwrap(),
        })
        .collect();
    let masks = segm.segment_boxes(&frame, &boxes, 20).unwrap();
    assert_eq!(masks.len(), boxes.len());
    let w = frame.width() as usize;
    let mut found = 0;
    for (b, m) in boxes.iter().zip(&masks) {
        assert_eq!(m.obj_id, b.obj_id);
        for (i, &on) in m.mask.iter().enumerate() {
            if on {
                assert!(b.contains((i % w) as u32, (i / w) as u32), "outside {b:?}");
                assert!(frame.depth_valid(i));
            }
        }
        found += usize::from(m.pixel_count() >= 20);
    }
    println!("{found} of {} boxes found", boxes.len());
    assert!(found >= 2, "{found} of {} boxes found", boxes.len());
    let instances = segm.instances(&frame, 20).unwrap();
    assert!(!instances.is_empty());
    assert!(
        instances
            .iter()
            .all(|i| segm.card.class_index(i.obj_id).is_some())
    );
}

/// The weights `dir` loads ([`Segmenter::load`]: its `best/` when there is one), by name.
fn weights(dir: &Path) -> Vec<(String, tch::Tensor)> {
    let mut v: Vec<_> = Segmenter::load(dir, Device::Cpu)
        .unwrap()
        .vs
        .variables()
        .into_iter()
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn runs_are_reproducible_per_seed() {
    let _rng = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let train = |name: &str, seed: u64| {
        let mut cfg = run_config(&data, 2);
        cfg.train.seed = seed;
        let dir = tmp.path().join(name);
        SegTrainer::create(&dir, cfg, Device::Cpu)
            .unwrap()
            .run(&mut LogObserver)
            .unwrap();
        weights(&dir)
    };
    let (a, b, c) = (train("a", 5), train("b", 5), train("c", 6));
    assert_eq!(a.len(), b.len());
    for ((ka, ta), (_, tb)) in a.iter().zip(&b) {
        assert!(ta.equal(tb), "{ka} differs between two runs with one seed");
    }
    assert!(a.iter().zip(&c).any(|((_, ta), (_, tc))| !ta.equal(tc)));
    // A folder that holds a run is not overwritten.
    let e = SegTrainer::create(&tmp.path().join("a"), run_config(&data, 1), Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("already holds"), "{e}");
}

#[test]
fn best_holds_the_best_validated_epoch_or_the_last_as_the_config_says() {
    let _rng = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let train = |name: &str, keep: SegKeep| {
        let mut cfg = run_config(&data, 3);
        cfg.train.keep = keep;
        let dir = tmp.path().join(name);
        let summary = SegTrainer::create(&dir, cfg, Device::Cpu)
            .unwrap()
            .run(&mut LogObserver)
            .unwrap();
        let record: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(BEST_DIR).join("best.json")).unwrap(),
        )
        .unwrap();
        let epochs = read_log(&dir, "epoch").unwrap();
        // By mIoU, then pixel accuracy, as the trainer ranks them.
        let val: Vec<(f64, f64)> = epochs
            .iter()
            .map(|e| {
                (
                    e["val_miou"].as_f64().unwrap_or(-1.0),
                    e["val_pixel_accuracy"].as_f64().unwrap(),
                )
            })
            .collect();
        (
            dir,
            summary,
            record["epoch"].as_u64().unwrap() as usize,
            val,
        )
    };
    let (dir, summary, epoch, val) = train("last", SegKeep::Last);
    assert_eq!((val.len(), epoch, summary.best_epoch), (3, 2, Some(2)));
    // best/ (what a run folder loads) holds the latest weights.
    let latest = tmp.path().join("latest");
    std::fs::create_dir_all(&latest).unwrap();
    for f in [SEG_CARD_FILE, SEG_WEIGHTS_FILE] {
        std::fs::copy(dir.join(f), latest.join(f)).unwrap();
    }
    for ((k, a), (_, b)) in weights(&dir).iter().zip(&weights(&latest)) {
        assert!(a.equal(b), "{k}");
    }
    // (Here the three epochs of this tiny run score alike, so the first is the best and the
    // two choices differ; where they do not, each is still checked against the log.)
    let (_, summary, epoch, val) = train("best", SegKeep::BestValidation);
    // The first of the best.
    let top = (1..val.len()).fold(0, |t, e| if val[e] > val[t] { e } else { t });
    assert_eq!((epoch, summary.best_epoch), (top, Some(top)), "{val:?}");
}

#[test]
fn a_diverging_run_stops_and_keeps_its_last_weights() {
    let _rng = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let mut cfg = run_config(&data, 5);
    // One batch per epoch; an absurd learning rate makes the second step's loss non-finite.
    cfg.train.batch_size = 4;
    cfg.train.lr = 1e30;
    let dir = tmp.path().join("run");
    let mut t = SegTrainer::create(&dir, cfg, Device::Cpu).unwrap();
    let e = t.run(&mut LogObserver).unwrap_err().to_string();
    assert!(
        e.contains("loss became") && e.contains("last good weights"),
        "{e}"
    );
    drop(t);
    let epochs = read_log(&dir, "epoch").unwrap();
    assert!(
        !epochs.is_empty() && epochs.len() < 5,
        "{} epochs",
        epochs.len()
    );
    // The weights of the last finished epoch are on disk and load.
    let card = SegCard::read(&dir).unwrap();
    assert_eq!(card.classes.len(), 4);
    Segmenter::load(&dir, Device::Cpu).unwrap();
}
