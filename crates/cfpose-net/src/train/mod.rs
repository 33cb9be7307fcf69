//! Training: the estimator, then the refiner, on a dataset split (`reference_spec.md` §11).
//!
//! A run lives in one directory:
//!
//! ```text
//! runs/NAME/
//!   config.toml        RunConfig (model, schedule, data) as started
//!   model.toml, estimator.safetensors, refiner.safetensors   latest weights (a Bundle)
//!   best/              the Bundle with the best validation dis so far, and best.json
//!   checkpoint/        resume state: weights, optimiser moments, state.json
//!   log.jsonl          one record per `log_every` steps and per epoch
//!   curves.png         training and validation dis per epoch
//! ```
//!
//! The schedule is the reference's: Adam at lr 1e-4 on the summed loss of each batch (the
//! reference's gradient accumulation of single samples); lr and w times 0.3 once, with a new
//! optimiser, when the best validation dis falls under the decay margin; the refiner phase
//! when it falls under the refine margin (the estimator frozen, a new Adam on the refiner,
//! `refine_iterations` steps per sample with a backward after each). Everything random is
//! derived from the seed, the epoch and the step, so `--resume` after a kill continues with
//! the same weights, optimiser state, schedule phase and data order as a run that was never
//! stopped. A non-finite loss stops the run and keeps the last good checkpoint.
//!
//! The module by job: [`run_dir`] (the folder's files, the log, the checkpoint swap),
//! [`schedule`] (the decay, the refiner switch, the annealing and the budget as pure
//! functions, shared with the segmentation trainer where the rules are the same), [`config`],
//! [`batch`], and [`trainer`] (the loop). This file holds the records and events they share.

pub mod batch;
pub mod budget;
pub mod config;
pub mod run_dir;
pub mod schedule;
pub mod trainer;

use serde::{Deserialize, Serialize};

pub use batch::{BatchTensors, stack};
pub use config::{DataConfig, RunConfig, TrainConfig};
pub use run_dir::{
    BEST_DIR, BEST_RECORD_FILE, CHECKPOINT_DIR, CONFIG_FILE, CURVES_FILE, LOG_FILE, RunLog,
    read_log,
};
pub use schedule::{Budget, BudgetClock, RunClock, StopReason};
pub use trainer::{RunStatus, Trainer};

/// Which network is being trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Estimator,
    Refiner,
}

impl Phase {
    /// The phase's name, as serialised.
    pub fn name(self) -> &'static str {
        match self {
            Self::Estimator => "estimator",
            Self::Refiner => "refiner",
        }
    }
}

/// Where the run stands; written with every checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// The epoch being trained (0-based).
    pub epoch: usize,
    /// Batches of `epoch` already trained.
    pub batch_in_epoch: usize,
    /// Optimiser steps so far (all phases).
    pub step: u64,
    /// Training samples seen so far.
    pub samples: u64,
    pub phase: Phase,
    pub decayed: bool,
    pub lr: f64,
    pub w: f64,
    /// Best validation dis so far (metres), and its epoch.
    pub best_dis: Option<f64>,
    pub best_epoch: Option<usize>,
    /// Training seconds before this session (for budgets and samples/s).
    pub elapsed_s: f64,
    /// The optimiser's step count.
    pub adam_step: u64,
    /// Per-epoch history (for the curves).
    pub history: Vec<EpochRecord>,
    /// Set when the run ended (epochs or budget spent, or stopped by a bad loss).
    pub finished: bool,
    /// Where the current phase began on the annealing clock (seconds with a budget,
    /// epochs without one).
    #[serde(default)]
    pub phase_start: f64,
}

/// The record of one finished epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub phase: Phase,
    /// Mean training loss and dis over the epoch's batches.
    pub train_loss: f64,
    pub train_dis_m: f64,
    /// Mean validation dis (after refinement in the refiner phase), metres.
    pub val_dis_m: f64,
    /// Mean validation dis of the estimator alone, metres.
    pub val_dis_estimator_m: f64,
    pub val_samples: usize,
    pub lr: f64,
    pub w: f64,
    pub samples_per_s: f64,
    /// Share of the epoch's wall time the trainer waited for data.
    pub data_wait_share: f64,
    pub elapsed_s: f64,
}

impl EpochRecord {
    /// The one-line summary progress displays print at the end of an epoch (`cfpose train`'s
    /// bars, the Python package's stderr).
    pub fn summary_line(&self) -> String {
        format!(
            "epoch {:>3} {:<9} train dis {:6.2} cm | val dis {:6.2} cm (estimator {:6.2}) | \
             {:5.1} samples/s, {:>4.1}% waiting for data",
            self.epoch + 1,
            self.phase.name(),
            self.train_dis_m * 100.0,
            self.val_dis_m * 100.0,
            self.val_dis_estimator_m * 100.0,
            self.samples_per_s,
            self.data_wait_share * 100.0
        )
    }
}

/// One step's figures, as reported to an observer and logged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub epoch: usize,
    pub batch: usize,
    pub batches: usize,
    pub step: u64,
    pub phase: Phase,
    pub loss: f64,
    pub dis_m: f64,
    pub lr: f64,
    pub w: f64,
    pub samples_per_s: f64,
    pub elapsed_s: f64,
}

/// What a trainer tells whoever watches it (the binary draws progress bars from this).
#[derive(Debug)]
pub enum TrainEvent<'a> {
    EpochStart {
        epoch: usize,
        batches: usize,
        phase: Phase,
    },
    Step(&'a StepRecord),
    Validating {
        samples: usize,
    },
    Epoch(&'a EpochRecord),
    /// A schedule change or another fact worth a line.
    Note(String),
}

/// Receives [`TrainEvent`]s.
pub trait TrainObserver {
    fn event(&mut self, event: TrainEvent<'_>);

    /// Asked after every step: `true` stops the run there (the trainer writes a checkpoint
    /// first, so `Trainer::resume` continues from that step) with
    /// [`StopReason::Interrupted`]. A Ctrl-C handler (the Python package's) answers here; the
    /// default never stops.
    fn interrupted(&mut self) -> bool {
        false
    }
}

/// An observer that logs through `tracing`.
#[derive(Debug, Default)]
pub struct LogObserver;

impl TrainObserver for LogObserver {
    fn event(&mut self, event: TrainEvent<'_>) {
        match event {
            TrainEvent::Epoch(r) => tracing::info!(
                epoch = r.epoch,
                phase = ?r.phase,
                train_dis_m = r.train_dis_m,
                val_dis_m = r.val_dis_m,
                samples_per_s = r.samples_per_s,
                "epoch"
            ),
            TrainEvent::Note(s) => tracing::info!("{s}"),
            _ => {}
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    pub epochs: usize,
    pub steps: u64,
    pub samples: u64,
    pub best_dis_m: Option<f64>,
    pub best_epoch: Option<usize>,
    pub phase: Phase,
    pub elapsed_s: f64,
    /// Why it stopped (a test's step limit, `steps`, included).
    pub stopped_by: StopReason,
}
