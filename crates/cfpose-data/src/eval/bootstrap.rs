//! Statistics for comparing trained variants over several seeds (issue 17): per-variant means
//! and spreads over seeds, 95 % bootstrap intervals that resample both the seeds and the test
//! instances, and paired differences against a baseline with a paired test.
//!
//! Every run of the comparison is scored on the same test split, so its instances are matched
//! across runs by (scene, image, object, rank within that object in the image) and the
//! comparison is paired: one bootstrap replicate draws one set of instance indices and one set
//! of seed indices and applies both to every variant. Seed `k` of one variant is paired with
//! seed `k` of the others, since the seed fixes the data order, the initialisation and the
//! augmentation of each.
//!
//! The metrics are those of the report ([`crate::eval::Report`]), recomputed on the resampled
//! instances: the VOCap AUC of ADD(-S) and of ADD-S, `< 2 cm` of both, and ADD(-S) < 0.1 d
//! per instance (equal to the report's bop_toolkit recall when each object appears once per
//! image, as in YCB-Video and in `cfpose synth`'s test splits).
//!
//! The paired test is a sign-flip permutation test on the per-instance differences (each
//! instance's score averaged over the seeds first). Its per-instance score for an AUC is
//! `1 - min(d, 0.1 m) / 0.1 m`, whose mean differs from the toolbox's VOCap sum by at most
//! `1/n` (the sum credits its largest in-range distance in full); for the rates it is the
//! 0/1 indicator, whose mean is the rate exactly.

use std::collections::BTreeMap;

use cfpose_geom::metrics::{self, ADD_DIAMETER_FRACTION, AUC_MAX_DISTANCE_M, YCB_2CM_M};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::eval::Evaluation;

/// Percent, as the reports write their scores.
const PERCENT: f64 = 100.0;

/// The metrics compared, in the order of the tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CompareMetric {
    /// VOCap AUC of ADD(-S) (ADD-S for symmetric objects), the paper's first YCB-Video metric.
    AdAuc,
    /// ADD(-S) < 2 cm.
    #[serde(rename = "ad_lt_2cm")]
    AdLt2cm,
    /// VOCap AUC of ADD-S.
    AdiAuc,
    /// ADD-S < 2 cm.
    #[serde(rename = "adi_lt_2cm")]
    AdiLt2cm,
    /// ADD(-S) below a tenth of the object's diameter.
    #[serde(rename = "ad_lt_0.1d")]
    AdLt01d,
}

impl CompareMetric {
    pub const ALL: [Self; 5] = [
        Self::AdAuc,
        Self::AdLt2cm,
        Self::AdiAuc,
        Self::AdiLt2cm,
        Self::AdLt01d,
    ];

    /// The column heading of the tables.
    pub fn label(self) -> &'static str {
        match self {
            Self::AdAuc => "ADD(-S) AUC",
            Self::AdLt2cm => "ADD(-S)<2cm",
            Self::AdiAuc => "ADD-S AUC",
            Self::AdiLt2cm => "ADD-S<2cm",
            Self::AdLt01d => "ADD(-S)<0.1d",
        }
    }

    /// The key of the report.json field with the same metric.
    pub fn key(self) -> &'static str {
        match self {
            Self::AdAuc => "ad_auc",
            Self::AdLt2cm => "ad_lt_2cm",
            Self::AdiAuc => "adi_auc",
            Self::AdiLt2cm => "adi_lt_2cm",
            Self::AdLt01d => "ad_lt_0.1d",
        }
    }
}

/// An instance's place in the test split: scene, image, object, and its rank among the
/// instances of that object in the image (missed ones last).
pub type InstanceKey = (u32, u32, u32, usize);

/// The per-instance errors of one evaluated run, in metres (+inf for a missed instance).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunErrors {
    pub keys: Vec<InstanceKey>,
    /// ADD(-S): ADD-S for the objects the dataset calls symmetric, ADD for the others.
    pub ad_m: Vec<f64>,
    pub adi_m: Vec<f64>,
    /// A tenth of each instance's object diameter, metres.
    pub ad_limit_m: Vec<f64>,
}

impl RunErrors {
    /// The errors of an evaluation, sorted by instance key. Missed instances count as
    /// failures (+inf), as in the report.
    pub fn from_evaluation(ev: &Evaluation) -> Self {
        let mut rows: Vec<_> = ev
            .records
            .iter()
            .map(|r| {
                let info = ev.objects.get(&r.obj_id);
                let symmetric = info.is_some_and(|o| o.symmetric);
                let ad = if symmetric { r.adi_m } else { r.add_m };
                let limit = info.map_or(f64::NAN, |o| ADD_DIAMETER_FRACTION * o.diameter_m);
                // Missed slots (no GT index) rank after the matched instances.
                let rank = r.gt_index.unwrap_or(usize::MAX);
                ((r.scene_id, r.im_id, r.obj_id, rank), ad, r.adi_m, limit)
            })
            .collect();
        rows.sort_by_key(|r| r.0);
        // Ranks 0.. within each (scene, image, object), so runs that match different GT
        // instances of the same object still line up.
        let mut out = Self {
            keys: Vec::with_capacity(rows.len()),
            ad_m: Vec::with_capacity(rows.len()),
            adi_m: Vec::with_capacity(rows.len()),
            ad_limit_m: Vec::with_capacity(rows.len()),
        };
        for (i, (key, ad, adi, limit)) in rows.iter().enumerate() {
            let prev = i.checked_sub(1).map(|j| rows[j].0);
            let rank = if prev.is_some_and(|p| (p.0, p.1, p.2) == (key.0, key.1, key.2)) {
                out.keys[i - 1].3 + 1
            } else {
                0
            };
            out.keys.push((key.0, key.1, key.2, rank));
            out.ad_m.push(nan_as_failure(*ad));
            out.adi_m.push(nan_as_failure(*adi));
            out.ad_limit_m.push(*limit);
        }
        out
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The metric on the instances `idx` (repeats allowed), percent.
    pub fn metric(&self, m: CompareMetric, idx: &[usize]) -> f64 {
        let pick = |v: &[f64]| idx.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        let value = match m {
            CompareMetric::AdAuc => metrics::vocap_auc(&pick(&self.ad_m)),
            CompareMetric::AdiAuc => metrics::vocap_auc(&pick(&self.adi_m)),
            CompareMetric::AdLt2cm => metrics::rate_below(&pick(&self.ad_m), YCB_2CM_M),
            CompareMetric::AdiLt2cm => metrics::rate_below(&pick(&self.adi_m), YCB_2CM_M),
            CompareMetric::AdLt01d => {
                if idx.is_empty() {
                    f64::NAN
                } else {
                    idx.iter()
                        .filter(|&&i| self.ad_m[i] < self.ad_limit_m[i])
                        .count() as f64
                        / idx.len() as f64
                }
            }
        };
        value * PERCENT
    }

    /// The metric on every instance, percent.
    pub fn metric_all(&self, m: CompareMetric) -> f64 {
        let idx: Vec<usize> = (0..self.len()).collect();
        self.metric(m, &idx)
    }

    /// The per-instance score of the paired test, in [0, 1] (see the module notes).
    fn instance_score(&self, m: CompareMetric, i: usize) -> f64 {
        let auc = |d: f64| {
            if d.is_finite() {
                1.0 - d.min(AUC_MAX_DISTANCE_M) / AUC_MAX_DISTANCE_M
            } else {
                0.0
            }
        };
        let below = |ok: bool| if ok { 1.0 } else { 0.0 };
        match m {
            CompareMetric::AdAuc => auc(self.ad_m[i]),
            CompareMetric::AdiAuc => auc(self.adi_m[i]),
            CompareMetric::AdLt2cm => below(self.ad_m[i] < YCB_2CM_M),
            CompareMetric::AdiLt2cm => below(self.adi_m[i] < YCB_2CM_M),
            CompareMetric::AdLt01d => below(self.ad_m[i] < self.ad_limit_m[i]),
        }
    }
}

/// A NaN error (not computed) counts as a failure, like a miss.
fn nan_as_failure(d: f64) -> f64 {
    if d.is_nan() { f64::INFINITY } else { d }
}

/// How the bootstrap runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BootstrapConfig {
    /// Bootstrap replicates.
    pub replicates: usize,
    /// Random sign flips of the permutation test.
    pub permutations: usize,
    /// Coverage of the intervals (0.95).
    pub level: f64,
    /// Seed of the resampling; the same seed gives the same intervals.
    pub seed: u64,
}

impl Default for BootstrapConfig {
    fn default() -> Self {
        Self {
            replicates: 2000,
            permutations: 10_000,
            level: 0.95,
            seed: 1,
        }
    }
}

/// A point estimate with its bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

impl Interval {
    /// Whether the interval holds `x`.
    pub fn covers(&self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }
}

/// One variant's metric over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VariantStat {
    /// The metric of each seed on all test instances, percent.
    pub per_seed: Vec<f64>,
    pub mean: f64,
    /// Sample standard deviation over the seeds (0 for one seed).
    pub sd: f64,
    /// The mean with its bootstrap interval.
    pub interval: Interval,
}

/// A variant against the baseline: the paired difference (variant − baseline, points).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedDiff {
    pub diff: Interval,
    /// Two-sided p-value of the sign-flip permutation test.
    pub p_value: f64,
}

/// Everything [`compare`] found, per variant and metric.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub config: BootstrapConfig,
    pub variants: Vec<String>,
    pub baseline: usize,
    pub seeds: usize,
    pub instances: usize,
    /// `stats[variant][metric]`.
    pub stats: Vec<BTreeMap<CompareMetric, VariantStat>>,
    /// `diffs[variant][metric]`; empty for the baseline itself.
    pub diffs: Vec<BTreeMap<CompareMetric, PairedDiff>>,
}

/// Why runs cannot be compared.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CompareError {
    #[error("nothing to compare: {0}")]
    Empty(String),
    #[error("variant {variant}: {got} seeds, while {first} has {want}")]
    SeedCount {
        variant: String,
        got: usize,
        first: String,
        want: usize,
    },
    #[error(
        "variant {variant}, seed {seed}: its test instances differ from those of {first} \
         (runs must be scored on the same test split)"
    )]
    Instances {
        variant: String,
        seed: usize,
        first: String,
    },
    #[error("baseline index {0} is not one of the variants")]
    Baseline(usize),
}

/// Compares `runs[variant][seed]` (every variant with the same number of seeds, every run on
/// the same test instances) against `runs[baseline]`.
pub fn compare(
    names: &[String],
    runs: &[Vec<RunErrors>],
    baseline: usize,
    cfg: &BootstrapConfig,
) -> Result<Comparison, CompareError> {
    let first = runs
        .first()
        .and_then(|r| r.first())
        .ok_or_else(|| CompareError::Empty("no runs".into()))?;
    if names.len() != runs.len() {
        return Err(CompareError::Empty(format!(
            "{} names for {} variants",
            names.len(),
            runs.len()
        )));
    }
    if baseline >= runs.len() {
        return Err(CompareError::Baseline(baseline));
    }
    if first.is_empty() {
        return Err(CompareError::Empty(format!(
            "{} has no test instances",
            names[0]
        )));
    }
    let seeds = runs[0].len();
    for (v, seed_runs) in runs.iter().enumerate() {
        if seed_runs.len() != seeds {
            return Err(CompareError::SeedCount {
                variant: names[v].clone(),
                got: seed_runs.len(),
                first: names[0].clone(),
                want: seeds,
            });
        }
        for (s, r) in seed_runs.iter().enumerate() {
            if r.keys != first.keys {
                return Err(CompareError::Instances {
                    variant: names[v].clone(),
                    seed: s,
                    first: names[0].clone(),
                });
            }
        }
    }
    let n = first.len();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    // One draw of instances and seeds per replicate, shared by all variants and metrics.
    let draws: Vec<(Vec<usize>, Vec<usize>)> = (0..cfg.replicates)
        .map(|_| {
            let idx = (0..n).map(|_| rng.random_range(0..n)).collect();
            let ss = (0..seeds).map(|_| rng.random_range(0..seeds)).collect();
            (idx, ss)
        })
        .collect();
    let alpha = (1.0 - cfg.level) / 2.0;
    let mut stats = vec![BTreeMap::new(); runs.len()];
    let mut diffs = vec![BTreeMap::new(); runs.len()];
    for m in CompareMetric::ALL {
        // replicate values[variant][b]
        let reps: Vec<Vec<f64>> = runs
            .iter()
            .map(|seed_runs| {
                draws
                    .iter()
                    .map(|(idx, ss)| {
                        ss.iter().map(|&s| seed_runs[s].metric(m, idx)).sum::<f64>()
                            / ss.len() as f64
                    })
                    .collect()
            })
            .collect();
        for (v, seed_runs) in runs.iter().enumerate() {
            let per_seed: Vec<f64> = seed_runs.iter().map(|r| r.metric_all(m)).collect();
            let mean = per_seed.iter().sum::<f64>() / seeds as f64;
            let sd = if seeds > 1 {
                (per_seed.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (seeds - 1) as f64)
                    .sqrt()
            } else {
                0.0
            };
            let (lo, hi) = percentile_interval(&reps[v], alpha);
            stats[v].insert(
                m,
                VariantStat {
                    per_seed,
                    mean,
                    sd,
                    interval: Interval {
                        value: mean,
                        lo,
                        hi,
                    },
                },
            );
        }
        for v in 0..runs.len() {
            if v == baseline {
                continue;
            }
            let d: Vec<f64> = reps[v]
                .iter()
                .zip(&reps[baseline])
                .map(|(a, b)| a - b)
                .collect();
            let (lo, hi) = percentile_interval(&d, alpha);
            let value = stats[v][&m].mean - stats[baseline][&m].mean;
            let p_value = sign_flip_p(&runs[v], &runs[baseline], m, cfg, &mut rng);
            diffs[v].insert(
                m,
                PairedDiff {
                    diff: Interval { value, lo, hi },
                    p_value,
                },
            );
        }
    }
    Ok(Comparison {
        config: *cfg,
        variants: names.to_vec(),
        baseline,
        seeds,
        instances: n,
        stats,
        diffs,
    })
}

/// The `alpha` and `1 - alpha` percentiles (linear interpolation) of `values`.
fn percentile_interval(values: &[f64], alpha: f64) -> (f64, f64) {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let pos = q * (v.len() - 1) as f64;
        let (i, frac) = (pos.floor() as usize, pos - pos.floor());
        let j = (i + 1).min(v.len() - 1);
        v[i] + frac * (v[j] - v[i])
    };
    (at(alpha), at(1.0 - alpha))
}

/// Two-sided p-value of the sign-flip test on the per-instance differences of the seed-mean
/// scores of `a` and `b`. With no difference at all it is 1.
fn sign_flip_p(
    a: &[RunErrors],
    b: &[RunErrors],
    m: CompareMetric,
    cfg: &BootstrapConfig,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let n = a[0].len();
    let seed_mean = |runs: &[RunErrors], i: usize| {
        runs.iter().map(|r| r.instance_score(m, i)).sum::<f64>() / runs.len() as f64
    };
    let d: Vec<f64> = (0..n).map(|i| seed_mean(a, i) - seed_mean(b, i)).collect();
    let observed = d.iter().sum::<f64>().abs();
    if observed == 0.0 {
        return 1.0;
    }
    // Tolerance for ties of the flipped sums with the observed one.
    let tol = 1e-9 * d.iter().map(|x| x.abs()).sum::<f64>();
    let mut at_least = 0usize;
    for _ in 0..cfg.permutations {
        let s: f64 = d
            .iter()
            .map(|&x| if rng.random::<bool>() { x } else { -x })
            .sum();
        if s.abs() >= observed - tol {
            at_least += 1;
        }
    }
    // The observed assignment counts as one of the permutations.
    (at_least + 1) as f64 / (cfg.permutations + 1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run of `n` instances with ADD(-S) = ADD-S errors drawn around `centre_m`.
    fn run(n: usize, centre_m: f64, spread_m: f64, seed: u64) -> RunErrors {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let errs: Vec<f64> = (0..n)
            .map(|_| (centre_m + spread_m * (rng.random::<f64>() - 0.5)).max(0.0))
            .collect();
        RunErrors {
            keys: (0..n).map(|i| (0, i as u32, 1, 0)).collect(),
            ad_m: errs.clone(),
            adi_m: errs,
            ad_limit_m: vec![0.02; n],
        }
    }

    fn cfg() -> BootstrapConfig {
        BootstrapConfig {
            replicates: 500,
            permutations: 2000,
            level: 0.95,
            seed: 7,
        }
    }

    #[test]
    fn a_known_gap_is_found_and_identical_variants_cover_zero() {
        // Variant 1 errs 1 cm less than the baseline on every instance (AUC +10 points);
        // variant 2 is the baseline itself.
        let n = 200;
        let base: Vec<RunErrors> = (0..3).map(|s| run(n, 0.04, 0.03, s)).collect();
        let better: Vec<RunErrors> = base
            .iter()
            .map(|r| RunErrors {
                ad_m: r.ad_m.iter().map(|d| (d - 0.01).max(0.0)).collect(),
                adi_m: r.adi_m.iter().map(|d| (d - 0.01).max(0.0)).collect(),
                ..r.clone()
            })
            .collect();
        let names: Vec<String> = ["base", "better", "same"].map(String::from).to_vec();
        let c = compare(&names, &[base.clone(), better, base], 0, &cfg()).unwrap();
        let gap = &c.diffs[1][&CompareMetric::AdAuc];
        assert!((gap.diff.value - 10.0).abs() < 1.0, "{gap:?}");
        assert!(
            gap.diff.lo > 5.0 && gap.diff.covers(gap.diff.value),
            "{gap:?}"
        );
        assert!(gap.p_value < 0.01, "{gap:?}");
        for m in CompareMetric::ALL {
            let same = &c.diffs[2][&m];
            assert_eq!(same.diff.value, 0.0);
            assert!(same.diff.covers(0.0), "{m:?}: {same:?}");
            assert_eq!(same.p_value, 1.0, "{m:?}");
        }
        assert!(c.diffs[0].is_empty());
        assert_eq!((c.seeds, c.instances), (3, n));
    }

    #[test]
    fn a_variant_that_differs_only_by_noise_is_not_called_better() {
        // Two variants with the same error distribution, independent draws: the difference's
        // interval covers 0 and the test does not reject (seeded, so deterministic).
        let n = 300;
        let a: Vec<RunErrors> = (0..3).map(|s| run(n, 0.03, 0.04, s)).collect();
        let b: Vec<RunErrors> = (0..3).map(|s| run(n, 0.03, 0.04, 100 + s)).collect();
        let names: Vec<String> = ["a", "b"].map(String::from).to_vec();
        let c = compare(&names, &[a, b], 0, &cfg()).unwrap();
        let d = &c.diffs[1][&CompareMetric::AdiAuc];
        assert!(d.diff.covers(0.0), "{d:?}");
        assert!(d.p_value > 0.05, "{d:?}");
    }

    #[test]
    fn intervals_follow_the_seed_and_widen_with_seed_spread() {
        let n = 150;
        let a: Vec<RunErrors> = (0..3).map(|s| run(n, 0.03, 0.02, s)).collect();
        // Seeds far apart: one good, one bad, one middling run.
        let spread: Vec<RunErrors> = [0.01, 0.05, 0.03]
            .iter()
            .enumerate()
            .map(|(s, &c)| run(n, c, 0.02, s as u64))
            .collect();
        let names: Vec<String> = ["a", "spread"].map(String::from).to_vec();
        let runs = [a, spread];
        let c1 = compare(&names, &runs, 0, &cfg()).unwrap();
        let c2 = compare(&names, &runs, 0, &cfg()).unwrap();
        assert_eq!(c1, c2, "same seed, same intervals");
        let m = CompareMetric::AdAuc;
        let (sa, ss) = (&c1.stats[0][&m], &c1.stats[1][&m]);
        assert!(ss.sd > 5.0 * sa.sd, "{sa:?} {ss:?}");
        let width = |s: &VariantStat| s.interval.hi - s.interval.lo;
        assert!(width(ss) > 2.0 * width(sa), "{sa:?} {ss:?}");
        assert!(sa.interval.covers(sa.mean) && ss.interval.covers(ss.mean));
        let other = compare(&names, &runs, 0, &BootstrapConfig { seed: 8, ..cfg() }).unwrap();
        assert_ne!(
            other.stats[1][&m].interval, ss.interval,
            "another seed resamples"
        );
    }

    #[test]
    fn serde_names_are_the_report_keys() {
        for m in CompareMetric::ALL {
            assert_eq!(serde_json::to_value(m).unwrap(), m.key(), "{m:?}");
        }
    }

    #[test]
    fn metrics_match_the_toolbox_functions() {
        let r = run(50, 0.03, 0.04, 3);
        let all: Vec<usize> = (0..50).collect();
        assert_eq!(
            r.metric(CompareMetric::AdAuc, &all),
            metrics::vocap_auc(&r.ad_m) * 100.0
        );
        assert_eq!(
            r.metric(CompareMetric::AdiLt2cm, &all),
            metrics::rate_below(&r.adi_m, YCB_2CM_M) * 100.0
        );
        let below = r.ad_m.iter().filter(|d| **d < 0.02).count() as f64 * 2.0;
        assert_eq!(r.metric(CompareMetric::AdLt01d, &all), below);
        // The permutation test's additive AUC score is within 1/n of the VOCap sum.
        let additive: f64 = (0..50)
            .map(|i| r.instance_score(CompareMetric::AdAuc, i))
            .sum::<f64>()
            / 50.0
            * 100.0;
        assert!((additive - r.metric(CompareMetric::AdAuc, &all)).abs() <= 100.0 / 50.0);
    }

    #[test]
    fn mismatched_runs_are_refused_with_the_variant_named() {
        let names: Vec<String> = ["a", "b"].map(String::from).to_vec();
        let a = vec![run(10, 0.03, 0.01, 1)];
        let mut other = run(10, 0.03, 0.01, 2);
        other.keys[3].1 = 99;
        let e = compare(&names, &[a.clone(), vec![other]], 0, &cfg()).unwrap_err();
        assert!(e.to_string().contains("variant b, seed 0"), "{e}");
        let e = compare(&names, &[a.clone(), vec![]], 0, &cfg()).unwrap_err();
        assert!(e.to_string().contains("variant b: 0 seeds"), "{e}");
        let e = compare(&names, &[a.clone(), a], 5, &cfg()).unwrap_err();
        assert!(matches!(e, CompareError::Baseline(5)), "{e}");
    }
}
