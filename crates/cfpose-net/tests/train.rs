//! End-to-end training on a tiny synthetic dataset: the loss goes down, and a run stopped
//! part-way and resumed ends bit for bit where an uninterrupted run ends.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::Mutex;

mod common;
use common::make_dataset;

use cfpose_data::sample::CropMode;
use cfpose_net::model::{Fusion, ModelConfig};
use cfpose_net::train::{self, DataConfig, LogObserver, Phase, RunConfig, TrainConfig, Trainer};
use tch::Device;

/// libtorch's generator is global: tests that seed it must not interleave.
static TORCH_RNG: Mutex<()> = Mutex::new(());

fn run_config(dataset: &Path, epochs: usize) -> RunConfig {
    let mut model = ModelConfig::small().with_fusion(Fusion::V2);
    model.num_points = 64;
    RunConfig {
        preset: "small".into(),
        model,
        train: TrainConfig {
            epochs,
            batch_size: 2,
            val_samples: 6,
            checkpoint_every: 1_000_000,
            log_every: 1,
            workers: 1,
            threads: 1,
            num_model_points: 100,
            refine_num_model_points: 100,
            // The refiner phase from the second epoch on, so both phases run.
            refine_at_fraction: Some(0.5),
            seed: 7,
            ..TrainConfig::default()
        },
        data: DataConfig {
            dataset: dataset.to_path_buf(),
            format: None,
            train_split: "train".into(),
            val_split: "test".into(),
            crop: CropMode::Resize { size: 48 },
            replace_background: false,
            segment_masks: 0.0,
        },
    }
}

fn weights(dir: &Path) -> Vec<(String, tch::Tensor)> {
    let b = cfpose_net::checkpoint::Bundle::load(dir, Device::Cpu).unwrap();
    let mut v: Vec<_> = b.estimator.vs.variables().into_iter().collect();
    v.extend(
        b.refiner
            .unwrap()
            .vs
            .variables()
            .into_iter()
            .map(|(k, t)| (format!("refiner.{k}"), t)),
    );
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn a_resumed_run_ends_where_an_uninterrupted_one_does() {
    let _rng = TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let cfg = run_config(&data, 2);

    let a = tmp.path().join("a");
    let mut t = Trainer::create(&a, cfg.clone(), Device::Cpu).unwrap();
    let sa = t.run(&mut LogObserver).unwrap();
    assert_eq!(sa.epochs, 2);
    assert_eq!(sa.phase, Phase::Refiner);
    drop(t);

    let b = tmp.path().join("b");
    let mut t = Trainer::create(&b, cfg.clone(), Device::Cpu).unwrap();
    // Stops in the middle of the first epoch (2 batches of 2 frames per epoch).
    t.max_steps = Some(1);
    let partial = t.run(&mut LogObserver).unwrap();
    assert_eq!(partial.stopped_by, train::StopReason::Steps);
    assert!(partial.steps < sa.steps);
    drop(t);
    // A new run in the same folder is refused; resume continues it.
    assert!(Trainer::create(&b, cfg, Device::Cpu).is_err());
    let mut t = Trainer::resume(&b, Device::Cpu).unwrap();
    let sb = t.run(&mut LogObserver).unwrap();
    drop(t);
    assert_eq!(
        (sb.epochs, sb.steps, sb.samples),
        (sa.epochs, sa.steps, sa.samples)
    );

    let (wa, wb) = (weights(&a), weights(&b));
    assert_eq!(wa.len(), wb.len());
    for ((ka, ta), (kb, tb)) in wa.iter().zip(&wb) {
        assert_eq!(ka, kb);
        assert!(ta.equal(tb), "{ka} differs after resume");
    }
    // The log has step and epoch records, and the curves were drawn.
    let epochs = train::read_log(&a, "epoch").unwrap();
    assert_eq!(epochs.len(), 2);
    assert!(epochs[1]["val_dis_m"].as_f64().unwrap().is_finite());
    assert!(a.join(train::CURVES_FILE).is_file());
    assert!(a.join(train::BEST_DIR).join("model.toml").is_file());
}

#[test]
fn slow_the_estimator_learns_on_a_small_set() {
    let _rng = TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let mut cfg = run_config(&data, 6);
    cfg.train.refine_at_fraction = None;
    cfg.train.no_refiner = true;
    // Validate on the training split: a tiny net must at least fit what it sees.
    cfg.data.val_split = "train".into();
    cfg.train.lr = 1e-3;
    let dir = tmp.path().join("run");
    let mut t = Trainer::create(&dir, cfg, Device::Cpu).unwrap();
    t.run(&mut LogObserver).unwrap();
    let h = &t.state().history;
    let (first, last) = (h[0].train_dis_m, h[h.len() - 1].train_dis_m);
    println!("train dis {first:.4} -> {last:.4} m ({:.2})", last / first);
    assert!(last < 0.8 * first, "train dis {first} -> {last}");
}

#[test]
fn a_diverging_run_stops_and_keeps_its_last_good_checkpoint() {
    let _rng = TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let mut cfg = run_config(&data, 20);
    // An absurd learning rate blows the weights up within a few steps.
    cfg.train.lr = 1e30;
    cfg.train.checkpoint_every = 1;
    cfg.train.refine_at_fraction = None;
    let dir = tmp.path().join("run");
    let mut t = Trainer::create(&dir, cfg, Device::Cpu).unwrap();
    let e = t.run(&mut LogObserver).unwrap_err().to_string();
    assert!(
        e.contains("training loss became") && e.contains("checkpoint"),
        "{e}"
    );
    let step = t.state().step;
    drop(t);
    // The checkpoint on disk is from before the bad step and still loads.
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(train::CHECKPOINT_DIR).join("state.json")).unwrap(),
    )
    .unwrap();
    assert!(state["step"].as_u64().unwrap() <= step);
    assert!(
        cfpose_net::checkpoint::Bundle::load(&dir.join(train::CHECKPOINT_DIR), Device::Cpu).is_ok()
    );
}

/// Stops the run after `after` steps, as a Ctrl-C handler would.
struct InterruptAfter {
    after: u64,
    seen: u64,
}

impl train::TrainObserver for InterruptAfter {
    fn event(&mut self, event: train::TrainEvent<'_>) {
        if let train::TrainEvent::Step(_) = event {
            self.seen += 1;
        }
    }

    fn interrupted(&mut self) -> bool {
        self.seen >= self.after
    }
}

#[test]
fn an_interrupted_run_keeps_its_checkpoint_and_resumes() {
    let _rng = TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_dataset(&data);
    let cfg = run_config(&data, 1);
    let dir = tmp.path().join("run");
    let mut t = Trainer::create(&dir, cfg, Device::Cpu).unwrap();
    let mut obs = InterruptAfter { after: 1, seen: 0 };
    let s = t.run(&mut obs).unwrap();
    drop(t);
    assert_eq!(s.stopped_by, train::StopReason::Interrupted);
    assert_eq!((s.steps, s.epochs), (1, 0));
    // Stopped in the estimator phase: the weights users get have no (untrained) refiner,
    // while the checkpoint keeps it for the resume.
    let users = cfpose_net::checkpoint::Bundle::load(&dir, Device::Cpu).unwrap();
    assert!(users.refiner.is_none() && !users.card.has_refiner);
    assert!(!dir.join(cfpose_net::checkpoint::REFINER_FILE).exists());
    let ck = cfpose_net::checkpoint::Bundle::load(&dir.join(train::CHECKPOINT_DIR), Device::Cpu);
    assert!(ck.unwrap().refiner.is_some());
    // The checkpoint holds the interrupted step: the resumed run starts after it.
    let mut t = Trainer::resume(&dir, Device::Cpu).unwrap();
    assert_eq!(t.state().step, 1);
    let done = t.run(&mut LogObserver).unwrap();
    assert_eq!(done.stopped_by, train::StopReason::Epochs);
    assert_eq!(done.epochs, 1);
    assert!(done.steps > 1);
}
