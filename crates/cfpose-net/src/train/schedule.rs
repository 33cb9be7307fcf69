//! The training schedule as pure functions of the config and where the run stands: the
//! cosine annealing (pose and segmentation trainers), the decay and the refiner switch of the
//! pose schedule (§11), the budget clock and why a run stopped, and the divergence check.
//! Nothing here touches a network or a file, so every rule is unit-tested on hand-computed
//! cases.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Phase, TrainConfig};
use crate::{NetError, Result};

/// Seconds in a minute (budgets are configured in minutes).
const SECONDS_PER_MINUTE: f64 = 60.0;

/// Cosine annealing from `lr` at `progress` 0 down to `floor · lr` at `progress` 1
/// (`progress` is clamped to [0, 1]).
pub fn cosine_anneal(lr: f64, floor: f64, progress: f64) -> f64 {
    let p = progress.clamp(0.0, 1.0);
    lr * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

/// Why a run stopped. Serialised (and displayed) as `epochs`, `steps`, `budget` or
/// `interrupted`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StopReason {
    /// Every configured epoch was trained.
    Epochs,
    /// The session's step limit (tests simulate a kill with it).
    Steps,
    /// The wall-clock budget was spent.
    Budget,
    /// The observer asked to stop ([`super::TrainObserver::interrupted`], e.g. Ctrl-C).
    Interrupted,
}

impl StopReason {
    /// The name written in summaries and printed by the binary.
    pub fn name(self) -> &'static str {
        match self {
            Self::Epochs => "epochs",
            Self::Steps => "steps",
            Self::Budget => "budget",
            Self::Interrupted => "interrupted",
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which clock a run's budget (and the budget schedule) counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BudgetClock {
    /// Wall-clock seconds.
    #[default]
    Wall,
    /// CPU seconds of the training process, all its threads (libtorch's and the data
    /// workers'): runs that share a machine with other work get the same compute whatever
    /// the load, so budgets of runs trained side by side stay comparable. Linux only (read
    /// from `/proc/self/stat`).
    Cpu,
}

impl BudgetClock {
    /// The name in configs and on the command line (`wall`, `cpu`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Wall => "wall",
            Self::Cpu => "cpu",
        }
    }
}

impl std::str::FromStr for BudgetClock {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "wall" => Ok(Self::Wall),
            "cpu" => Ok(Self::Cpu),
            _ => Err(format!("unknown budget clock {s:?}; expected wall or cpu")),
        }
    }
}

/// Clock ticks per second of `/proc/<pid>/stat`'s times: Linux's USER_HZ, fixed at 100 for
/// user space on every architecture it supports.
const PROC_TICKS_PER_S: f64 = 100.0;

/// CPU seconds (user + system, every thread) this process has used, from
/// `/proc/self/stat`; 10 ms resolution.
pub fn process_cpu_s() -> Result<f64> {
    let path = Path::new("/proc/self/stat");
    let text = std::fs::read_to_string(path).map_err(|e| NetError::Config {
        field: "train.budget_clock".into(),
        reason: format!(
            "the cpu clock reads {}, which is not readable here ({e}); use the wall clock",
            path.display()
        ),
    })?;
    parse_proc_stat_cpu_s(&text).ok_or_else(|| NetError::Config {
        field: "train.budget_clock".into(),
        reason: format!("{}: no utime/stime fields in {text:?}", path.display()),
    })
}

/// utime + stime of a `/proc/<pid>/stat` line, seconds. The command name (field 2) is in
/// parentheses and may hold spaces, so fields are counted after its closing parenthesis:
/// utime and stime are fields 14 and 15.
fn parse_proc_stat_cpu_s(text: &str) -> Option<f64> {
    let rest = &text[text.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) as f64 / PROC_TICKS_PER_S)
}

/// A running clock of the kind a budget counts, started at a session's start.
#[derive(Debug, Clone, Copy)]
pub struct RunClock {
    kind: BudgetClock,
    wall: std::time::Instant,
    cpu_start_s: f64,
}

impl RunClock {
    /// Starts the clock (reads the process's CPU time for [`BudgetClock::Cpu`]).
    pub fn start(kind: BudgetClock) -> Result<Self> {
        let cpu_start_s = match kind {
            BudgetClock::Wall => 0.0,
            BudgetClock::Cpu => process_cpu_s()?,
        };
        Ok(Self {
            kind,
            wall: std::time::Instant::now(),
            cpu_start_s,
        })
    }

    /// Seconds since the start on this clock. A CPU clock whose file became unreadable
    /// falls back to the wall clock rather than stopping a run.
    pub fn elapsed_s(&self) -> f64 {
        match self.kind {
            BudgetClock::Wall => self.wall.elapsed().as_secs_f64(),
            BudgetClock::Cpu => process_cpu_s()
                .map(|now| now - self.cpu_start_s)
                .unwrap_or_else(|_| self.wall.elapsed().as_secs_f64()),
        }
    }
}

/// A run's budget (on its [`BudgetClock`]): `None` = unlimited.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// The budget in seconds.
    pub limit_s: Option<f64>,
}

impl Budget {
    /// The budget of a config's `budget_minutes`.
    pub fn from_minutes(minutes: Option<f64>) -> Self {
        Self {
            limit_s: minutes.map(|m| m * SECONDS_PER_MINUTE),
        }
    }

    /// Whether `elapsed_s` of training spend the budget.
    pub fn spent(self, elapsed_s: f64) -> bool {
        self.limit_s.is_some_and(|b| elapsed_s >= b)
    }

    /// The share of the budget `elapsed_s` spent (unclamped); `None` without a budget.
    pub fn fraction(self, elapsed_s: f64) -> Option<f64> {
        self.limit_s.map(|b| elapsed_s / b)
    }
}

/// `Ok` for a finite loss; otherwise the [`NetError::Diverged`] that stops the run, naming
/// where it happened and `kept`, the folder holding the last good weights.
pub fn check_finite(loss: f64, phase: &str, epoch: usize, step: u64, kept: &Path) -> Result<()> {
    if loss.is_finite() {
        return Ok(());
    }
    Err(NetError::Diverged {
        phase: phase.to_string(),
        epoch,
        step,
        loss,
        kept: kept.to_path_buf(),
    })
}

/// Checks the schedule numbers both trainers have (fields under `train.`): at least one
/// epoch and one item per batch, a positive finite lr, a positive budget, an annealing floor
/// in [0, 1].
pub fn check_schedule(
    epochs: usize,
    batch_size: usize,
    lr: f64,
    budget_minutes: Option<f64>,
    anneal_lr_to: Option<f64>,
) -> Result<()> {
    let bad = |field: &str, reason: &str| Err(NetError::config(format!("train.{field}"), reason));
    if epochs == 0 {
        return bad("epochs", "must be at least 1");
    }
    if batch_size == 0 {
        return bad("batch_size", "must be at least 1");
    }
    if !(lr > 0.0 && lr.is_finite()) {
        return bad("lr", "must be a positive number");
    }
    if budget_minutes.is_some_and(|m| m.is_nan() || m <= 0.0) {
        return bad("budget_minutes", "must be positive");
    }
    if anneal_lr_to.is_some_and(|f| !(0.0..=1.0).contains(&f)) {
        return bad("anneal_lr_to", "must lie in [0, 1]");
    }
    Ok(())
}

/// `want` indices spread evenly over `0..len` (all of them when `want` is 0 or ≥ len): the
/// validation items (or frames) of an epoch.
pub fn spread(len: usize, want: usize) -> Vec<usize> {
    if want == 0 || want >= len {
        return (0..len).collect();
    }
    (0..want).map(|i| i * len / want).collect()
}

/// Where the pose schedule stands: what the decay, the refiner switch and the annealing read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduleState {
    pub phase: Phase,
    /// Whether lr and w have already decayed.
    pub decayed: bool,
    /// The epochs finished so far.
    pub epoch: usize,
    /// Training seconds so far.
    pub elapsed_s: f64,
    /// Where the current phase began on the annealing clock ([`annealing_clock`]).
    pub phase_start: f64,
}

/// The annealing clock of the pose schedule: `(now, total)` in budget seconds when a budget
/// is set, otherwise in epochs (`epoch_position` = epochs trained, fractional within one).
pub fn annealing_clock(t: &TrainConfig, elapsed_s: f64, epoch_position: f64) -> (f64, f64) {
    match t.budget_minutes {
        Some(m) => (elapsed_s, m * SECONDS_PER_MINUTE),
        None => (epoch_position, t.epochs as f64),
    }
}

/// The lr of the next pose step: the phase's `lr`, cosine-annealed over the phase's planned
/// span when `anneal_lr_to` is set. The estimator phase is planned to end at the refiner
/// start (`refine_at_fraction` of the run, all of it without one or without a refiner); the
/// refiner phase at the end of the run. `now` is on the clock of [`annealing_clock`].
pub fn pose_lr(t: &TrainConfig, lr: f64, phase: Phase, phase_start: f64, now: f64) -> f64 {
    let Some(floor) = t.anneal_lr_to else {
        return lr;
    };
    let (_, total) = annealing_clock(t, 0.0, 0.0);
    let end = match phase {
        Phase::Estimator if !t.no_refiner => t.refine_at_fraction.unwrap_or(1.0) * total,
        _ => total,
    };
    let span = end - phase_start;
    let p = if span > 0.0 {
        (now - phase_start) / span
    } else {
        1.0
    };
    cosine_anneal(lr, floor, p)
}

/// Whether lr and w decay now (once, when the best validation dis falls under the decay
/// margin, §11).
pub fn decay_due(t: &TrainConfig, s: &ScheduleState, best_dis_m: f64) -> bool {
    !s.decayed && best_dis_m < t.decay_margin_m
}

/// Why the refiner phase starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RefineCause {
    /// The best validation dis fell under the refine margin (§11).
    Margin { best_dis_m: f64, margin_m: f64 },
    /// `refine_at_fraction` of the budget (or of the epochs) is spent.
    Fraction,
}

impl std::fmt::Display for RefineCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Margin {
                best_dis_m,
                margin_m,
            } => write!(
                f,
                "best dis {best_dis_m:.4} m < refine margin {margin_m:.4} m"
            ),
            Self::Fraction => f.write_str("the configured fraction of the run is spent"),
        }
    }
}

/// Whether the refiner phase starts now, after an epoch's validation, and why: in the
/// estimator phase of a run with a refiner, when the best dis is under the refine margin or
/// `refine_at_fraction` of the budget (or of the epochs) is spent.
pub fn refine_due(
    t: &TrainConfig,
    s: &ScheduleState,
    best_dis_m: f64,
    budget: Budget,
) -> Option<RefineCause> {
    if s.phase != Phase::Estimator || t.no_refiner {
        return None;
    }
    if best_dis_m < t.refine_margin_m {
        return Some(RefineCause::Margin {
            best_dis_m,
            margin_m: t.refine_margin_m,
        });
    }
    let fraction_reached = t.refine_at_fraction.is_some_and(|f| match budget.limit_s {
        Some(b) => s.elapsed_s >= f * b,
        None => s.epoch as f64 >= f * t.epochs as f64,
    });
    fraction_reached.then_some(RefineCause::Fraction)
}

/// Where a phase starting now begins on the annealing clock: the training seconds with a
/// budget, the epochs finished without one.
pub fn phase_start(t: &TrainConfig, s: &ScheduleState) -> f64 {
    annealing_clock(t, s.elapsed_s, s.epoch as f64).0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1e-300)
    }

    #[test]
    fn cosine_anneal_runs_from_lr_to_the_floor() {
        // cos(0) = 1: lr; cos(π/2) = 0: the midpoint (1 + 0.1) / 2 = 0.55; cos(π) = −1: floor.
        assert!(close(cosine_anneal(1e-3, 0.1, 0.0), 1e-3));
        assert!(close(cosine_anneal(1e-3, 0.1, 0.5), 0.55e-3));
        assert!(close(cosine_anneal(1e-3, 0.1, 1.0), 1e-4));
        // A quarter: 0.1 + 0.9 · 0.5 · (1 + cos(π/4)) = 0.1 + 0.45 · 1.7071… = 0.868198…
        let quarter = 0.1 + 0.45 * (1.0 + std::f64::consts::FRAC_1_SQRT_2);
        assert!(close(cosine_anneal(1.0, 0.1, 0.25), quarter));
        // Outside [0, 1] the progress is clamped.
        assert_eq!(cosine_anneal(2.0, 0.5, -3.0), 2.0);
        assert!(close(cosine_anneal(2.0, 0.5, 7.0), 1.0));
    }

    #[test]
    fn stop_reasons_keep_their_names() {
        for (r, name) in [
            (StopReason::Epochs, "epochs"),
            (StopReason::Steps, "steps"),
            (StopReason::Budget, "budget"),
            (StopReason::Interrupted, "interrupted"),
        ] {
            assert_eq!(r.to_string(), name);
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{name}\""));
            let back: StopReason = serde_json::from_str(&format!("\"{name}\"")).unwrap();
            assert_eq!(back, r);
        }
    }

    #[test]
    fn the_cpu_clock_reads_utime_and_stime_after_the_command_name() {
        // A command name with spaces and a parenthesis; utime 250 and stime 50 ticks.
        let line = "1234 (cf (pose) x) R 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 3 0 100";
        assert_eq!(parse_proc_stat_cpu_s(line), Some(3.0));
        assert_eq!(parse_proc_stat_cpu_s("1234 (short) R 1 2"), None);
        assert_eq!(parse_proc_stat_cpu_s("no parenthesis"), None);
    }

    #[test]
    fn the_budget_clock_counts_minutes() {
        let b = Budget::from_minutes(Some(1.5));
        assert_eq!(b.limit_s, Some(90.0));
        assert!(!b.spent(89.9) && b.spent(90.0));
        assert_eq!(b.fraction(45.0), Some(0.5));
        let none = Budget::from_minutes(None);
        assert!(!none.spent(1e12) && none.fraction(1.0).is_none());
    }

    #[test]
    fn a_non_finite_loss_is_a_divergence_naming_what_was_kept() {
        let kept = Path::new("runs/x/checkpoint");
        assert!(check_finite(0.5, "estimator", 1, 2, kept).is_ok());
        let e = check_finite(f64::NAN, "refiner", 3, 41, kept).unwrap_err();
        assert!(
            matches!(&e, NetError::Diverged { phase, epoch: 3, step: 41, .. } if phase == "refiner"),
            "{e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("refiner training loss became NaN at epoch 3, step 41")
                && msg.contains("runs/x/checkpoint"),
            "{msg}"
        );
        assert!(check_finite(f64::INFINITY, "segmentation", 0, 0, kept).is_err());
    }

    #[test]
    fn bad_schedule_numbers_name_their_field() {
        assert!(check_schedule(1, 1, 1e-4, None, None).is_ok());
        let field = |r: Result<()>| match r {
            Err(NetError::Config { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            field(check_schedule(0, 1, 1e-4, None, None)),
            "train.epochs"
        );
        assert_eq!(
            field(check_schedule(1, 0, 1e-4, None, None)),
            "train.batch_size"
        );
        assert_eq!(
            field(check_schedule(1, 1, f64::NAN, None, None)),
            "train.lr"
        );
        assert_eq!(
            field(check_schedule(1, 1, 1e-4, Some(0.0), None)),
            "train.budget_minutes"
        );
        assert_eq!(
            field(check_schedule(1, 1, 1e-4, None, Some(1.5))),
            "train.anneal_lr_to"
        );
    }

    #[test]
    fn spread_picks_evenly_spaced_indices() {
        assert_eq!(spread(10, 3), [0, 3, 6]);
        assert_eq!(spread(2, 0), [0, 1]);
        assert_eq!(spread(4, 9), [0, 1, 2, 3]);
    }

    fn annealed(budget_minutes: Option<f64>) -> TrainConfig {
        TrainConfig {
            epochs: 10,
            budget_minutes,
            lr: 1e-3,
            anneal_lr_to: Some(0.1),
            refine_at_fraction: Some(0.6),
            ..TrainConfig::default()
        }
    }

    #[test]
    fn pose_lr_anneals_within_each_phase() {
        // Without a budget the clock is in epochs: the estimator phase spans 0..6 epochs
        // (refine_at_fraction 0.6 of 10), the refiner phase from its start to 10.
        let t = annealed(None);
        assert_eq!(annealing_clock(&t, 123.0, 2.5), (2.5, 10.0));
        assert!(close(pose_lr(&t, 1e-3, Phase::Estimator, 0.0, 0.0), 1e-3));
        assert!(close(
            pose_lr(&t, 1e-3, Phase::Estimator, 0.0, 3.0),
            0.55e-3
        ));
        assert!(close(pose_lr(&t, 1e-3, Phase::Estimator, 0.0, 6.0), 1e-4));
        // The refiner started at epoch 4 (by the margin): 4..10, midpoint 7.
        assert!(close(
            pose_lr(&t, 3e-4, Phase::Refiner, 4.0, 7.0),
            0.55 * 3e-4
        ));
        assert!(close(pose_lr(&t, 3e-4, Phase::Refiner, 4.0, 10.0), 3e-5));
        // Without a refiner the estimator phase spans the whole run.
        let solo = TrainConfig {
            no_refiner: true,
            ..annealed(None)
        };
        assert!(close(
            pose_lr(&solo, 1e-3, Phase::Estimator, 0.0, 5.0),
            0.55e-3
        ));
        // With a budget the clock is in seconds: 10 minutes, the estimator phase 0..360 s.
        let b = annealed(Some(10.0));
        assert_eq!(annealing_clock(&b, 123.0, 2.5), (123.0, 600.0));
        assert!(close(
            pose_lr(&b, 1e-3, Phase::Estimator, 0.0, 180.0),
            0.55e-3
        ));
        // A phase that starts at or after its planned end runs at the floor.
        assert!(close(
            pose_lr(&b, 1e-3, Phase::Estimator, 400.0, 400.0),
            1e-4
        ));
        // Without annealing the phase's lr stays.
        let flat = TrainConfig::default();
        assert_eq!(pose_lr(&flat, 3e-5, Phase::Refiner, 2.0, 9.0), 3e-5);
    }

    fn state(phase: Phase, decayed: bool, epoch: usize, elapsed_s: f64) -> ScheduleState {
        ScheduleState {
            phase,
            decayed,
            epoch,
            elapsed_s,
            phase_start: 0.0,
        }
    }

    #[test]
    fn the_decay_happens_once_under_its_margin() {
        let t = TrainConfig::default(); // decay margin 0.016 m
        let s = state(Phase::Estimator, false, 3, 0.0);
        assert!(decay_due(&t, &s, 0.0159));
        assert!(!decay_due(&t, &s, 0.016));
        let done = state(Phase::Estimator, true, 3, 0.0);
        assert!(!decay_due(&t, &done, 0.001));
    }

    #[test]
    fn the_refiner_starts_at_its_margin_or_at_the_fraction() {
        let t = TrainConfig {
            epochs: 10,
            refine_at_fraction: Some(0.6),
            ..TrainConfig::default()
        }; // refine margin 0.013 m
        let no_budget = Budget::from_minutes(None);
        let early = state(Phase::Estimator, false, 2, 0.0);
        assert_eq!(
            refine_due(&t, &early, 0.012, no_budget),
            Some(RefineCause::Margin {
                best_dis_m: 0.012,
                margin_m: 0.013
            })
        );
        assert_eq!(refine_due(&t, &early, 0.02, no_budget), None);
        // 6 of 10 epochs is the fraction 0.6.
        let late = state(Phase::Estimator, false, 6, 0.0);
        assert_eq!(
            refine_due(&t, &late, 0.02, no_budget),
            Some(RefineCause::Fraction)
        );
        // With a budget the fraction is of the seconds: 0.6 · 600 s = 360 s.
        let budget = Budget::from_minutes(Some(10.0));
        let s = state(Phase::Estimator, false, 9, 359.0);
        assert_eq!(refine_due(&t, &s, 0.02, budget), None);
        let s = state(Phase::Estimator, false, 1, 360.0);
        assert_eq!(
            refine_due(&t, &s, 0.02, budget),
            Some(RefineCause::Fraction)
        );
        // Once in the refiner phase, or without a refiner, never.
        let refining = state(Phase::Refiner, false, 9, 0.0);
        assert_eq!(refine_due(&t, &refining, 0.001, no_budget), None);
        let solo = TrainConfig {
            no_refiner: true,
            ..t.clone()
        };
        assert_eq!(refine_due(&solo, &early, 0.001, no_budget), None);
        // The phase starts at the seconds with a budget, the epochs without.
        assert_eq!(phase_start(&t, &late), 6.0);
        let b = TrainConfig {
            budget_minutes: Some(10.0),
            ..t
        };
        assert_eq!(
            phase_start(&b, &state(Phase::Estimator, false, 1, 360.0)),
            360.0
        );
    }
}
