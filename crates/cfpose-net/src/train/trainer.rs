//! The pose training loop: a [`Trainer`] bound to its run folder, from a new or resumed run to
//! its summary (the module docs of [`crate::train`] describe the run and its schedule).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cfpose_data::Dataset;
use cfpose_data::sample::{
    Loader, LoaderConfig, SampleConfig, SampleSet, SampleSetConfig, augment::Background,
    set::SyntheticFrames,
};
use tch::{Device, Kind, Tensor};

use super::run_dir::{
    self, BEST_DIR, BEST_RECORD_FILE, CHECKPOINT_DIR, CONFIG_FILE, OPTIMISER_FILE, RunLog,
    STATE_FILE, checkpoint_dir, io_err, read_json, write_json,
};
use super::schedule::{self, Budget, RunClock, ScheduleState, StopReason, spread};
use super::{
    BatchTensors, DataConfig, EpochRecord, Phase, RunConfig, StepRecord, TrainEvent, TrainObserver,
    TrainState, TrainSummary, batch, stack,
};
use crate::checkpoint::{self, Bundle, ModelCard, ObjectEntry};
use crate::loss;
use crate::optim::Adam;
use crate::{NetError, Result};

/// A training run bound to its directory.
pub struct Trainer {
    dir: PathBuf,
    cfg: RunConfig,
    device: Device,
    bundle: Bundle,
    state: TrainState,
    opt: Adam,
    train_set: Arc<SampleSet>,
    val_set: SampleSet,
    val_items: Vec<usize>,
    /// Stop after this many optimiser steps in this session (tests simulate a kill).
    pub max_steps: Option<u64>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("dir", &self.dir)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

/// What [`Trainer::status`] finds in a run folder.
#[derive(Debug, Clone)]
pub struct RunStatus {
    /// The config the run was started with.
    pub config: RunConfig,
    /// A checkpoint exists, so [`Trainer::resume`] can continue the run.
    pub resumable: bool,
    /// The last checkpoint says the run is done.
    pub finished: bool,
}

impl Trainer {
    /// Starts a new run in `dir` (created; an existing run there is an error, so nothing is
    /// overwritten). The model's object table is the training split's objects in ascending
    /// id order, and `num_objects` is set to their count.
    pub fn create(dir: &Path, mut cfg: RunConfig, device: Device) -> Result<Self> {
        if dir.join(CONFIG_FILE).exists() || dir.join(CHECKPOINT_DIR).exists() {
            return Err(NetError::RunDir {
                path: dir.to_path_buf(),
                reason: "already holds a run; pass --resume to continue it or choose another \
                         --out"
                    .into(),
            });
        }
        let train_ds = open_split(&cfg.data, &cfg.data.train_split)?;
        let objects: Vec<ObjectEntry> = train_ds
            .objects
            .values()
            .map(ObjectEntry::from_info)
            .collect();
        cfg.model.num_objects = objects.len() as i64;
        cfg.validate()?;
        let card = ModelCard::new(
            cfg.model.clone(),
            objects,
            format!("cfpose train on {}", cfg.data.dataset.display()),
        )?;
        crate::engine::manual_seed(cfg.train.seed);
        let bundle = Bundle::new(card, device)?;
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        cfpose_data::io::write_atomic(&dir.join(CONFIG_FILE), cfg.to_toml()?.as_bytes())?;
        checkpoint::save_object_samples(
            dir,
            &checkpoint::object_surface_samples(&train_ds.objects)?,
        )?;
        let state = TrainState {
            epoch: 0,
            batch_in_epoch: 0,
            step: 0,
            samples: 0,
            phase: Phase::Estimator,
            decayed: false,
            lr: cfg.train.lr,
            w: cfg.train.w,
            best_dis: None,
            best_epoch: None,
            elapsed_s: 0.0,
            adam_step: 0,
            history: Vec::new(),
            finished: false,
            phase_start: 0.0,
        };
        let opt = Adam::new(&bundle.estimator.vs, state.lr);
        Self::assemble(dir, cfg, device, bundle, state, opt, train_ds)
    }

    /// What a run folder holds, without loading its networks: `None` when it holds no run;
    /// otherwise the config it was started with and how far it got.
    pub fn status(dir: &Path) -> Result<Option<RunStatus>> {
        let path = dir.join(CONFIG_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
        let config = RunConfig::from_toml(&text, &path)?;
        let (resumable, finished) = match checkpoint_dir(dir) {
            Some(ck) => (
                true,
                read_json::<TrainState>(&ck.join(STATE_FILE))?.finished,
            ),
            None => (false, false),
        };
        Ok(Some(RunStatus {
            config,
            resumable,
            finished,
        }))
    }

    /// Continues the run in `dir` from its last checkpoint.
    pub fn resume(dir: &Path, device: Device) -> Result<Self> {
        let path = dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
        let cfg = RunConfig::from_toml(&text, &path)?;
        let ck = checkpoint_dir(dir).ok_or_else(|| NetError::RunDir {
            path: dir.to_path_buf(),
            reason: format!(
                "no checkpoint to resume from (it is written every {} samples and at each \
                 epoch end)",
                cfg.train.checkpoint_every
            ),
        })?;
        let state: TrainState = read_json(&ck.join(STATE_FILE))?;
        let mut bundle = Bundle::load(&ck, device)?;
        let vs = match state.phase {
            Phase::Estimator => &bundle.estimator.vs,
            Phase::Refiner => &refiner_of(&bundle)?.vs,
        };
        let mut opt = Adam::new(vs, state.lr);
        let opath = ck.join(OPTIMISER_FILE);
        let moments = checkpoint::read_safetensors(&opath)?;
        opt.load_state(&moments, state.adam_step)?;
        if state.phase == Phase::Refiner {
            bundle.estimator.vs.freeze();
        }
        let train_ds = open_split(&cfg.data, &cfg.data.train_split)?;
        tracing::info!(
            dir = %dir.display(),
            epoch = state.epoch,
            batch = state.batch_in_epoch,
            step = state.step,
            phase = ?state.phase,
            "resuming"
        );
        Self::assemble(dir, cfg, device, bundle, state, opt, train_ds)
    }

    fn assemble(
        dir: &Path,
        cfg: RunConfig,
        device: Device,
        bundle: Bundle,
        state: TrainState,
        opt: Adam,
        train_ds: Dataset,
    ) -> Result<Self> {
        crate::engine::set_threads(cfg.train.threads);
        let classes: Vec<u32> = bundle.card.objects.iter().map(|o| o.obj_id).collect();
        let m = match state.phase {
            Phase::Estimator => cfg.train.num_model_points,
            Phase::Refiner => cfg.train.refine_num_model_points,
        };
        let train_set = Arc::new(sample_set(&cfg, train_ds, &classes, m, true)?);
        let val_ds = open_split(&cfg.data, &cfg.data.val_split)?;
        let val_set = sample_set(&cfg, val_ds, &classes, m, false)?;
        let val_items = spread(val_set.len(), cfg.train.val_samples);
        Ok(Self {
            dir: dir.to_path_buf(),
            cfg,
            device,
            bundle,
            state,
            opt,
            train_set,
            val_set,
            val_items,
            max_steps: None,
        })
    }

    /// Where the run stands.
    pub fn state(&self) -> &TrainState {
        &self.state
    }

    /// The networks being trained.
    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// The run's config.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }

    fn loader(&self) -> Result<Loader> {
        Ok(Loader::new(
            self.train_set.clone(),
            LoaderConfig {
                batch_size: self.cfg.train.batch_size,
                workers: self.cfg.train.workers,
                prefetch_batches: 2 * self.cfg.train.workers.max(1),
                shuffle: true,
                drop_last: false,
                seed: self.cfg.train.seed,
            },
        )?)
    }

    /// Trains until the epochs or the budget are spent (or `max_steps` in this session).
    pub fn run(&mut self, obs: &mut dyn TrainObserver) -> Result<TrainSummary> {
        let clock = RunClock::start(self.cfg.train.budget_clock)?;
        let elapsed_before = self.state.elapsed_s;
        let budget = Budget::from_minutes(self.cfg.train.budget_minutes);
        let mut steps_this_session = 0u64;
        let mut stopped_by = StopReason::Epochs;
        let mut log = RunLog::open(&self.dir)?;
        'epochs: while self.state.epoch < self.cfg.train.epochs && !self.state.finished {
            let loader = self.loader()?;
            let epoch = self.state.epoch;
            let batches = loader.num_batches();
            obs.event(TrainEvent::EpochStart {
                epoch,
                batches,
                phase: self.state.phase,
            });
            let epoch_start = Instant::now();
            let (mut wait, mut loss_sum, mut dis_sum, mut count, mut epoch_samples) =
                (Duration::ZERO, 0.0, 0.0, 0usize, 0usize);
            let skip = self.state.batch_in_epoch;
            let mut it = loader.epoch_from(epoch as u64, skip);
            let mut since_ckpt = 0usize;
            for k in skip..batches {
                let t0 = Instant::now();
                let Some(batch) = it.next() else { break };
                let batch = batch?;
                wait += t0.elapsed();
                if batch.samples.is_empty() {
                    self.state.batch_in_epoch = k + 1;
                    continue;
                }
                crate::engine::manual_seed(step_seed(self.cfg.train.seed, self.state.step));
                self.opt.lr = self.annealed_lr(
                    elapsed_before + clock.elapsed_s(),
                    k as f64 / batches.max(1) as f64,
                );
                let tensors = stack(&batch.samples, self.device)?;
                let (loss, dis) = match self.state.phase {
                    Phase::Estimator => self.estimator_step(&tensors)?,
                    Phase::Refiner => self.refiner_step(&tensors)?,
                };
                // A non-finite dis with a finite loss diverges too (reported as NaN).
                let bad = if dis.is_finite() { loss } else { f64::NAN };
                if let Err(e) = schedule::check_finite(
                    bad,
                    self.state.phase.name(),
                    epoch,
                    self.state.step,
                    &self.dir.join(CHECKPOINT_DIR),
                ) {
                    self.state.finished = true;
                    return Err(e);
                }
                self.state.step += 1;
                self.state.adam_step = self.opt.step;
                self.state.samples += batch.samples.len() as u64;
                self.state.batch_in_epoch = k + 1;
                steps_this_session += 1;
                let b = batch.samples.len();
                epoch_samples += b;
                since_ckpt += b;
                loss_sum += loss;
                dis_sum += dis;
                count += 1;
                let elapsed = elapsed_before + clock.elapsed_s();
                let rec = StepRecord {
                    epoch,
                    batch: k + 1,
                    batches,
                    step: self.state.step,
                    phase: self.state.phase,
                    loss: loss / b as f64,
                    dis_m: dis / b as f64,
                    lr: self.opt.lr,
                    w: self.state.w,
                    samples_per_s: epoch_samples as f64 / epoch_start.elapsed().as_secs_f64(),
                    elapsed_s: elapsed,
                };
                obs.event(TrainEvent::Step(&rec));
                if self.cfg.train.log_every > 0
                    && self
                        .state
                        .step
                        .is_multiple_of(self.cfg.train.log_every as u64)
                {
                    log.record("step", &rec)?;
                }
                self.state.elapsed_s = elapsed;
                if since_ckpt >= self.cfg.train.checkpoint_every {
                    self.write_checkpoint()?;
                    since_ckpt = 0;
                }
                if self.max_steps.is_some_and(|m| steps_this_session >= m) {
                    self.write_checkpoint()?;
                    stopped_by = StopReason::Steps;
                    break 'epochs;
                }
                if obs.interrupted() {
                    self.write_checkpoint()?;
                    stopped_by = StopReason::Interrupted;
                    break 'epochs;
                }
                if budget.spent(elapsed) {
                    stopped_by = StopReason::Budget;
                    break;
                }
            }
            drop(it);
            // Epoch end (or budget end): validate, schedule, checkpoint.
            let wall = epoch_start.elapsed().as_secs_f64();
            obs.event(TrainEvent::Validating {
                samples: self.val_items.len(),
            });
            let (val_est, val_ref) = self.validate()?;
            let val = val_ref.unwrap_or(val_est);
            let record = EpochRecord {
                epoch,
                phase: self.state.phase,
                train_loss: loss_sum / count.max(1) as f64 / self.cfg.train.batch_size as f64,
                train_dis_m: dis_sum / epoch_samples.max(1) as f64,
                val_dis_m: val,
                val_dis_estimator_m: val_est,
                val_samples: self.val_items.len(),
                lr: self.opt.lr,
                w: self.state.w,
                samples_per_s: epoch_samples as f64 / wall.max(1e-9),
                data_wait_share: wait.as_secs_f64() / wall.max(1e-9),
                elapsed_s: elapsed_before + clock.elapsed_s(),
            };
            log.record("epoch", &record)?;
            obs.event(TrainEvent::Epoch(&record));
            self.state.history.push(record);
            if self.state.best_dis.is_none_or(|b| val < b) {
                self.state.best_dis = Some(val);
                self.state.best_epoch = Some(epoch);
                self.write_best(val)?;
            }
            self.state.epoch += 1;
            self.state.batch_in_epoch = 0;
            self.state.elapsed_s = elapsed_before + clock.elapsed_s();
            self.schedule(obs, budget)?;
            let out_of_time = budget.spent(self.state.elapsed_s);
            if out_of_time || self.state.epoch >= self.cfg.train.epochs {
                self.state.finished = true;
                if out_of_time {
                    stopped_by = StopReason::Budget;
                }
            }
            self.write_checkpoint()?;
            run_dir::write_curves(&self.dir, &self.state.history)?;
        }
        Ok(TrainSummary {
            epochs: self.state.epoch,
            steps: self.state.step,
            samples: self.state.samples,
            best_dis_m: self.state.best_dis,
            best_epoch: self.state.best_epoch,
            phase: self.state.phase,
            elapsed_s: self.state.elapsed_s,
            stopped_by,
        })
    }

    /// The lr of the next step ([`schedule::pose_lr`]). `elapsed_s` is the run's training
    /// time so far and `epoch_fraction` the share of the current epoch already trained.
    fn annealed_lr(&self, elapsed_s: f64, epoch_fraction: f64) -> f64 {
        let t = &self.cfg.train;
        let epoch_position = self.state.epoch as f64 + epoch_fraction;
        let (now, _) = schedule::annealing_clock(t, elapsed_s, epoch_position);
        schedule::pose_lr(
            t,
            self.state.lr,
            self.state.phase,
            self.state.phase_start,
            now,
        )
    }

    /// The schedule's view of the run.
    fn schedule_state(&self) -> ScheduleState {
        ScheduleState {
            phase: self.state.phase,
            decayed: self.state.decayed,
            epoch: self.state.epoch,
            elapsed_s: self.state.elapsed_s,
            phase_start: self.state.phase_start,
        }
    }

    /// One estimator update; returns the batch's summed loss and summed dis.
    fn estimator_step(&mut self, t: &BatchTensors) -> Result<(f64, f64)> {
        let est = &self.bundle.estimator.net;
        let (_, l) = estimator_pass(est, t, self.state.w, true, false)?;
        let total = l.loss.sum(Kind::Float);
        let value = total.double_value(&[]);
        if !value.is_finite() {
            return Ok((value, f64::NAN));
        }
        self.opt.zero_grad();
        total.backward();
        self.opt.step();
        Ok((value, l.dis.sum(Kind::Float).double_value(&[])))
    }

    /// One refiner update (estimator frozen); returns the summed loss of the last iteration
    /// and its summed dis.
    fn refiner_step(&mut self, t: &BatchTensors) -> Result<(f64, f64)> {
        let est = &self.bundle.estimator.net;
        let (mut points, mut target, emb) = tch::no_grad(|| -> Result<_> {
            let (out, l) = estimator_pass(est, t, self.state.w, false, true)?;
            Ok((l.new_points, l.new_target, out.emb))
        })?;
        let refiner = &refiner_of(&self.bundle)?.net;
        self.opt.zero_grad();
        let mut last = 0.0;
        for _ in 0..self.cfg.train.refine_iterations {
            let delta = refiner.forward(&points, &emb, &t.obj)?;
            let l = loss::refiner_loss(&delta, &points, &t.model_points, &target, &t.symmetric)?;
            let total = l.dis.sum(Kind::Float);
            last = total.double_value(&[]);
            if !last.is_finite() {
                return Ok((last, f64::NAN));
            }
            total.backward();
            points = l.new_points;
            target = l.new_target;
        }
        self.opt.step();
        Ok((last, last))
    }

    /// Mean validation dis of the estimator and, in the refiner phase, after refinement.
    fn validate(&self) -> Result<(f64, Option<f64>)> {
        let est = &self.bundle.estimator.net;
        let refiner = match self.state.phase {
            Phase::Refiner => Some(&refiner_of(&self.bundle)?.net),
            Phase::Estimator => None,
        };
        let (mut sum_est, mut sum_ref, mut n) = (0.0, 0.0, 0usize);
        for chunk in self.val_items.chunks(self.cfg.train.batch_size) {
            let batch = self.val_set.get_batch(chunk, 0)?;
            for group in batch::group_by_crop(&batch.samples) {
                let samples: Vec<_> = group.iter().map(|&i| batch.samples[i].clone()).collect();
                let t = stack(&samples, self.device)?;
                tch::no_grad(|| -> Result<()> {
                    let (out, l) = estimator_pass(est, &t, self.state.w, false, false)?;
                    sum_est += l.dis.sum(Kind::Float).double_value(&[]);
                    if let Some(r) = refiner {
                        let (mut points, mut target) = (l.new_points, l.new_target);
                        let mut dis = l.dis;
                        for _ in 0..self.cfg.train.refine_iterations {
                            let delta = r.forward(&points, &out.emb, &t.obj)?;
                            let rl = loss::refiner_loss(
                                &delta,
                                &points,
                                &t.model_points,
                                &target,
                                &t.symmetric,
                            )?;
                            dis = rl.dis;
                            points = rl.new_points;
                            target = rl.new_target;
                        }
                        sum_ref += dis.sum(Kind::Float).double_value(&[]);
                    }
                    Ok(())
                })?;
                n += samples.len();
            }
        }
        if n == 0 {
            return Err(NetError::config(
                "data.val_split",
                format!(
                    "{:?} gave no validation sample (every object lost)",
                    self.cfg.data.val_split
                ),
            ));
        }
        let n = n as f64;
        Ok((sum_est / n, refiner.map(|_| sum_ref / n)))
    }

    /// The decay and the refiner phase (§11), after an epoch's validation.
    fn schedule(&mut self, obs: &mut dyn TrainObserver, budget: Budget) -> Result<()> {
        let t = &self.cfg.train;
        let Some(best) = self.state.best_dis else {
            return Ok(());
        };
        if schedule::decay_due(t, &self.schedule_state(), best) {
            self.state.decayed = true;
            self.state.lr *= t.decay_rate;
            self.state.w *= t.decay_rate;
            let vs = match self.state.phase {
                Phase::Estimator => &self.bundle.estimator.vs,
                Phase::Refiner => &refiner_of(&self.bundle)?.vs,
            };
            self.opt = Adam::new(vs, self.state.lr);
            obs.event(TrainEvent::Note(format!(
                "best validation dis {:.4} m < decay margin {:.4} m: lr {:.2e}, w {:.2e}, new \
                 optimiser",
                best, t.decay_margin_m, self.state.lr, self.state.w
            )));
        }
        if let Some(cause) = schedule::refine_due(t, &self.schedule_state(), best, budget) {
            self.state.phase = Phase::Refiner;
            self.state.phase_start = schedule::phase_start(t, &self.schedule_state());
            self.bundle.estimator.vs.freeze();
            self.opt = Adam::new(&refiner_of(&self.bundle)?.vs, self.state.lr);
            // New model points count for the refiner phase.
            let classes: Vec<u32> = self.bundle.card.objects.iter().map(|o| o.obj_id).collect();
            let m = t.refine_num_model_points;
            let cfg = self.cfg.clone();
            self.train_set = Arc::new(sample_set(
                &cfg,
                self.train_set.dataset().clone(),
                &classes,
                m,
                true,
            )?);
            self.val_set = sample_set(&cfg, self.val_set.dataset().clone(), &classes, m, false)?;
            // The estimator's best is the estimator's; the refined dis starts a new race.
            self.state.best_dis = None;
            obs.event(TrainEvent::Note(format!(
                "refiner phase from epoch {}: {cause} (estimator frozen, new optimiser)",
                self.state.epoch,
            )));
        }
        Ok(())
    }

    /// Writes the resume state (weights, optimiser, state.json) as one folder swapped in
    /// atomically ([`run_dir::swap_in_checkpoint`]), and the latest weights at the run's top
    /// level.
    fn write_checkpoint(&self) -> Result<()> {
        run_dir::swap_in_checkpoint(&self.dir, |tmp| {
            self.bundle.save(tmp)?;
            let moments: Vec<(String, Tensor)> = self.opt.state_tensors();
            checkpoint::write_safetensors(&tmp.join(OPTIMISER_FILE), &moments)?;
            write_json(&tmp.join(STATE_FILE), &self.state)
        })?;
        // The latest weights where users (and Bundle::load(run_dir)) look for them.
        self.save_for_users(&self.dir)
    }

    /// The weights users load: with the refiner only once it has taken a step (the phase
    /// may switch at the very end of a run; the refiner phase starts a new optimiser). The
    /// checkpoint keeps it either way, for a bit-exact resume.
    fn save_for_users(&self, dir: &Path) -> Result<()> {
        if self.state.phase == Phase::Refiner && self.opt.step > 0 {
            self.bundle.save(dir)
        } else {
            self.bundle.save_estimator_only(dir)
        }
    }

    fn write_best(&self, dis: f64) -> Result<()> {
        let best = self.dir.join(BEST_DIR);
        self.save_for_users(&best)?;
        let info = serde_json::json!({
            "epoch": self.state.epoch,
            "phase": self.state.phase,
            "val_dis_m": dis,
            "step": self.state.step,
        });
        write_json(&best.join(BEST_RECORD_FILE), &info)
    }
}

/// The estimator's forward pass on a batch and its loss: `train` switches dropout on,
/// `refine` also moves the points and target into the estimate's frame (the refiner's input).
fn estimator_pass(
    est: &crate::model::PoseNet,
    t: &BatchTensors,
    w: f64,
    train: bool,
    refine: bool,
) -> Result<(crate::model::PoseNetOutput, loss::EstimatorLoss)> {
    let out = est.forward(&t.img, &t.points, &t.choose, &t.obj, train)?;
    let l = loss::estimator_loss(
        &out,
        &t.points,
        &t.model_points,
        &t.target,
        &t.symmetric,
        w,
        refine,
    )?;
    Ok((out, l))
}

fn refiner_of(bundle: &Bundle) -> Result<&checkpoint::Network<crate::model::PoseRefineNet>> {
    bundle
        .refiner
        .as_ref()
        .ok_or_else(|| NetError::config("train.no_refiner", "the run's bundle has no refiner"))
}

fn open_split(data: &DataConfig, split: &str) -> Result<Dataset> {
    Ok(Dataset::open(&data.dataset, data.format, split, None)?)
}

fn sample_set(
    cfg: &RunConfig,
    dataset: Dataset,
    classes: &[u32],
    num_model_points: usize,
    train: bool,
) -> Result<SampleSet> {
    let sample = SampleConfig {
        num_points: cfg.model.num_points as usize,
        num_model_points,
        crop: cfg.data.crop,
        min_valid_pixels: 1,
        depth_view: false,
    };
    let mut sc = SampleSetConfig::reference(dataset.format, sample, train);
    sc.classes = Some(classes.to_vec());
    sc.seed = cfg.train.seed ^ if train { 0 } else { 0x005E_ED0F_7E57 };
    if let Some(aug) = sc.augment.as_mut() {
        aug.segment_masks = cfg.data.segment_masks;
    }
    if let (true, Some(aug)) = (cfg.data.replace_background, sc.augment.as_mut()) {
        aug.background = Background::Procedural;
        sc.synthetic = SyntheticFrames::All;
    }
    Ok(SampleSet::new(dataset, sc)?)
}

/// The libtorch seed of optimiser step `step` (dropout masks), so a resumed run draws the
/// same masks as an uninterrupted one.
fn step_seed(seed: u64, step: u64) -> u64 {
    use cfpose_data::seed::{SPLITMIX64_GAMMA, finalise};
    finalise(seed ^ step.wrapping_mul(SPLITMIX64_GAMMA))
}
