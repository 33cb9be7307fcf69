//! Worker threads that build batches ahead of the consumer, handed out in a fixed order.
//!
//! An epoch's item order is a shuffle seeded from (loader seed, epoch), cut into batches.
//! Workers claim batch numbers in turn, at most `prefetch_batches` ahead of the consumer,
//! and the consumer gets them back in order, so the output depends only on the seeds, never
//! on the number of workers or their timing.

use std::collections::BTreeMap;
use std::panic::AssertUnwindSafe;
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::set::{Batch, SampleSet};
use crate::{DataError, Result, seed};

/// How a [`Loader`] batches and schedules.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoaderConfig {
    pub batch_size: usize,
    /// Worker threads; 0 builds each batch on the consumer's thread when it is asked for.
    pub workers: usize,
    /// Batches built ahead of the consumer (at least 1).
    pub prefetch_batches: usize,
    /// Shuffle the items every epoch (training); off = the set's order (evaluation).
    pub shuffle: bool,
    /// Drop a last batch smaller than `batch_size`.
    pub drop_last: bool,
    /// Seed of the epoch shuffles (the samples' own randomness is the set's seed).
    pub seed: u64,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            batch_size: 1,
            workers: 2,
            prefetch_batches: 4,
            shuffle: true,
            drop_last: false,
            seed: 0,
        }
    }
}

/// Builds the batches of a [`SampleSet`], epoch by epoch.
#[derive(Debug, Clone)]
pub struct Loader {
    set: Arc<SampleSet>,
    cfg: LoaderConfig,
}

impl Loader {
    /// A loader over `set`. Errors on a zero batch size.
    pub fn new(set: Arc<SampleSet>, cfg: LoaderConfig) -> Result<Self> {
        if cfg.batch_size == 0 {
            return Err(DataError::Config {
                field: "batch_size".into(),
                reason: "must be at least 1".into(),
            });
        }
        Ok(Self { set, cfg })
    }

    pub fn set(&self) -> &SampleSet {
        &self.set
    }

    pub fn config(&self) -> &LoaderConfig {
        &self.cfg
    }

    /// The item order of `epoch`.
    pub fn epoch_order(&self, epoch: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.set.len()).collect();
        if self.cfg.shuffle {
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed::mix(&[
                self.cfg.seed,
                epoch,
            ])));
        }
        order
    }

    /// The item indices of each batch of `epoch`.
    pub fn epoch_batches(&self, epoch: u64) -> Vec<Vec<usize>> {
        let mut batches: Vec<Vec<usize>> = self
            .epoch_order(epoch)
            .chunks(self.cfg.batch_size)
            .map(<[usize]>::to_vec)
            .collect();
        if self.cfg.drop_last
            && batches
                .last()
                .is_some_and(|b| b.len() < self.cfg.batch_size)
        {
            batches.pop();
        }
        batches
    }

    /// Batches per epoch.
    pub fn num_batches(&self) -> usize {
        let n = self.set.len();
        if self.cfg.drop_last {
            n / self.cfg.batch_size
        } else {
            n.div_ceil(self.cfg.batch_size)
        }
    }

    /// Starts the workers on `epoch`; the returned iterator yields its batches in order and
    /// stops the workers when dropped.
    pub fn epoch(&self, epoch: u64) -> EpochBatches {
        self.epoch_from(epoch, 0)
    }

    /// As [`Self::epoch`], starting at batch `start` (a resumed run): the same batches as
    /// the full epoch from there on, the skipped ones never built.
    pub fn epoch_from(&self, epoch: u64, start: usize) -> EpochBatches {
        let all = self.epoch_batches(epoch);
        let batches = Arc::new(all.into_iter().skip(start).collect::<Vec<_>>());
        let total = batches.len();
        let schedule = Arc::new(Schedule {
            state: Mutex::new(ScheduleState {
                next: 0,
                consumed: 0,
                stop: false,
            }),
            wake: Condvar::new(),
            window: self.cfg.prefetch_batches.max(1),
        });
        let (tx, rx) = channel();
        let workers = (0..self.cfg.workers)
            .map(|_| {
                let (set, batches, schedule, tx) = (
                    self.set.clone(),
                    batches.clone(),
                    schedule.clone(),
                    tx.clone(),
                );
                std::thread::spawn(move || {
                    while let Some(k) = schedule.claim(batches.len()) {
                        // A panic becomes this batch's error: a worker that died silently
                        // would leave the others waiting on a batch never consumed.
                        let out = std::panic::catch_unwind(AssertUnwindSafe(|| {
                            set.get_batch(&batches[k], epoch)
                        }))
                        .unwrap_or_else(|_| {
                            Err(DataError::Config {
                                field: "loader".into(),
                                reason: format!("a worker panicked building batch {k}"),
                            })
                        });
                        if tx.send((k, out)).is_err() {
                            break;
                        }
                    }
                })
            })
            .collect();
        EpochBatches {
            set: self.set.clone(),
            batches,
            epoch,
            next: 0,
            total,
            rx,
            pending: BTreeMap::new(),
            schedule,
            workers,
        }
    }
}

struct ScheduleState {
    /// Next batch number to claim.
    next: usize,
    /// Batches handed to the consumer.
    consumed: usize,
    stop: bool,
}

struct Schedule {
    state: Mutex<ScheduleState>,
    wake: Condvar,
    window: usize,
}

impl Schedule {
    /// The next batch number for a worker, waiting while it is too far ahead; `None` when
    /// the epoch is done or stopped.
    fn claim(&self, total: usize) -> Option<usize> {
        let mut s = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            if s.stop || s.next >= total {
                return None;
            }
            if s.next < s.consumed + self.window {
                s.next += 1;
                return Some(s.next - 1);
            }
            s = self.wake.wait(s).unwrap_or_else(PoisonError::into_inner);
        }
    }

    fn update(&self, f: impl FnOnce(&mut ScheduleState)) {
        f(&mut self.state.lock().unwrap_or_else(PoisonError::into_inner));
        self.wake.notify_all();
    }
}

/// The batches of one epoch, in order (see [`Loader::epoch`]).
pub struct EpochBatches {
    set: Arc<SampleSet>,
    batches: Arc<Vec<Vec<usize>>>,
    epoch: u64,
    next: usize,
    total: usize,
    rx: Receiver<(usize, Result<Batch>)>,
    pending: BTreeMap<usize, Result<Batch>>,
    schedule: Arc<Schedule>,
    workers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for EpochBatches {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpochBatches")
            .field("epoch", &self.epoch)
            .field("next", &self.next)
            .field("total", &self.total)
            .field("workers", &self.workers.len())
            .finish()
    }
}

impl EpochBatches {
    /// Batches in this epoch.
    pub fn total(&self) -> usize {
        self.total
    }
}

impl Iterator for EpochBatches {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Result<Batch>> {
        if self.next >= self.total {
            return None;
        }
        let k = self.next;
        let out = if self.workers.is_empty() {
            self.set.get_batch(&self.batches[k], self.epoch)
        } else {
            loop {
                if let Some(b) = self.pending.remove(&k) {
                    break b;
                }
                match self.rx.recv() {
                    Ok((j, b)) => {
                        self.pending.insert(j, b);
                    }
                    // Every worker is gone without sending batch k (cannot happen while
                    // panics are caught; kept as an error rather than a hang).
                    Err(_) => {
                        break Err(DataError::Config {
                            field: "loader".into(),
                            reason: format!("worker threads stopped before batch {k}"),
                        });
                    }
                }
            }
        };
        self.next += 1;
        self.schedule.update(|s| s.consumed = self.next);
        Some(out)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.total - self.next;
        (left, Some(left))
    }
}

impl Drop for EpochBatches {
    fn drop(&mut self) {
        self.schedule.update(|s| s.stop = true);
        for w in self.workers.drain(..) {
            // A worker that panicked has nothing left to clean up.
            let _ = w.join();
        }
    }
}
