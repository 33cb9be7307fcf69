//! The schedule of the short CPU runs (`cfpose demo`, `cfpose ablate`): the reference's
//! margins, but a higher learning rate annealed within each phase, the refiner from a fixed
//! share of the budget at the latest, fewer model points and validation items.

use super::config::TrainConfig;

/// Adam's learning rate of a budget run (twenty times the reference's: minutes, not days).
pub const BUDGET_LR: f64 = 2e-3;
/// Mini-batch size of a budget run.
pub const BUDGET_BATCH_SIZE: usize = 8;
/// lr is cosine-annealed to this fraction of it within each phase.
pub const BUDGET_ANNEAL_LR_TO: f64 = 0.05;
/// The refiner phase starts at this fraction of the budget at the latest.
pub const BUDGET_REFINE_AT_FRACTION: f64 = 0.6;
/// Validation items per epoch.
pub const BUDGET_VAL_SAMPLES: usize = 200;
/// M in both phases (the nearest-neighbour matching of symmetric objects dominates a CPU
/// step at the reference's M = 500).
pub const BUDGET_NUM_MODEL_POINTS: usize = 200;

impl TrainConfig {
    /// The budget schedule for `minutes` of wall-clock training with `seed`; every other
    /// field is the reference's ([`TrainConfig::default`]).
    pub fn budget(minutes: f64, seed: u64) -> Self {
        Self {
            budget_minutes: Some(minutes),
            batch_size: BUDGET_BATCH_SIZE,
            lr: BUDGET_LR,
            anneal_lr_to: Some(BUDGET_ANNEAL_LR_TO),
            refine_at_fraction: Some(BUDGET_REFINE_AT_FRACTION),
            val_samples: BUDGET_VAL_SAMPLES,
            num_model_points: BUDGET_NUM_MODEL_POINTS,
            refine_num_model_points: BUDGET_NUM_MODEL_POINTS,
            seed,
            ..Self::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_schedule_keeps_the_reference_margins() {
        let c = TrainConfig::budget(7.5, 3);
        assert_eq!(c.budget_minutes, Some(7.5));
        assert_eq!((c.seed, c.batch_size, c.lr), (3, 8, 2e-3));
        assert_eq!(
            (c.anneal_lr_to, c.refine_at_fraction),
            (Some(0.05), Some(0.6))
        );
        assert_eq!(
            (c.val_samples, c.num_model_points, c.refine_num_model_points),
            (200, 200, 200)
        );
        let r = TrainConfig::default();
        assert_eq!(
            (c.decay_margin_m, c.refine_margin_m),
            (r.decay_margin_m, r.refine_margin_m)
        );
        assert_eq!(
            (c.epochs, c.workers, c.threads),
            (r.epochs, r.workers, r.threads)
        );
    }
}
