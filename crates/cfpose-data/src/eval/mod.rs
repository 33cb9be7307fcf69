//! Evaluation of pose results against a dataset's ground truth (`cfpose eval`).
//!
//! Two scorings run over the same errors, as the field reports them
//! (`formats_and_metrics.md` §2):
//! - the YCB-Video toolbox's: one record per evaluated GT instance with its ADD and ADD-S
//!   (missed instances +inf), pooled into VOCap AUCs and `<2 cm`;
//! - bop_toolkit's: per (image, object) target, the top `inst_count` estimates by score are
//!   matched greedily to GT instances with error strictly below each threshold, giving the
//!   `ad` (ADD(-S) < 0.1 d), MSSD and MSPD recalls, pooled over targets.
//!
//! Nearest-neighbour searches go through one k-d tree per object model ([`ModelPoints`]),
//! and targets are scored in parallel with rayon.

pub mod bootstrap;
mod plot;
mod report;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use cfpose_geom::metrics::{self, ADD_DIAMETER_FRACTION, AdiDirection};
use cfpose_geom::symmetry::BOP19_MAX_SYM_DISC_STEP;
use cfpose_geom::{ModelPoints, Pose};
use rayon::prelude::*;
use serde::Serialize;

use crate::mesh::load_mesh;
use crate::{DataError, Dataset, Estimate, ObjectInfo, Result, Target};

pub use plot::write_accuracy_curves;
pub use report::{Report, Stats, write_report};

/// BOP19 MSSD thresholds: `0.05:0.05:0.5` times the object diameter.
pub const MSSD_THRESHOLD_START: f64 = 0.05;
/// Step of the MSSD thresholds (fraction of the diameter).
pub const MSSD_THRESHOLD_STEP: f64 = 0.05;
/// BOP19 MSPD thresholds: `5:5:50` pixels at an image width of 640.
pub const MSPD_THRESHOLD_START_PX: f64 = 5.0;
/// Step of the MSPD thresholds, pixels.
pub const MSPD_THRESHOLD_STEP_PX: f64 = 5.0;
/// Number of MSSD and of MSPD thresholds.
pub const BOP_THRESHOLD_COUNT: usize = 10;
/// The image width MSPD thresholds refer to; errors are scaled by `640 / width`.
pub const MSPD_REFERENCE_WIDTH_PX: f64 = 640.0;

/// One error measure `cfpose eval` can compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// ADD (mean corresponding-point distance); its AUC is `add_auc`.
    Add,
    /// ADD-S (mean nearest-neighbour distance); its AUC and `<2 cm`.
    Adi,
    /// BOP maximum symmetry-aware surface distance.
    Mssd,
    /// BOP maximum symmetry-aware projection distance.
    Mspd,
}

impl Metric {
    /// Every metric, the default selection.
    pub const ALL: [Metric; 4] = [Metric::Add, Metric::Adi, Metric::Mssd, Metric::Mspd];
}

impl FromStr for Metric {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "add" | "add-auc" => Ok(Self::Add),
            "adi" | "add-s" | "adds" | "add-s-auc" | "adi-auc" => Ok(Self::Adi),
            "mssd" => Ok(Self::Mssd),
            "mspd" => Ok(Self::Mspd),
            other => Err(format!(
                "unknown metric {other:?}; expected add, adi (add-s, add-s-auc), mssd or mspd"
            )),
        }
    }
}

/// What to compute and how.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// Metrics to compute; `ad` (ADD(-S) < 0.1 d) needs `add` for asymmetric and `adi` for
    /// symmetric objects and is reported when its metric is selected.
    pub metrics: BTreeSet<Metric>,
    /// Nearest-neighbour direction of ADD-S.
    pub adi_direction: AdiDirection,
    /// Discretisation step of continuous symmetries for MSSD/MSPD.
    pub max_sym_disc_step: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            metrics: Metric::ALL.into_iter().collect(),
            adi_direction: AdiDirection::GtToEst,
            max_sym_disc_step: BOP19_MAX_SYM_DISC_STEP,
        }
    }
}

impl EvalConfig {
    fn has(&self, m: Metric) -> bool {
        self.metrics.contains(&m)
    }
}

/// The errors of one estimate against one GT instance (`NaN` for a metric not computed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct PairErrors {
    add_m: f64,
    adi_m: f64,
    /// ADD-S for symmetric objects, ADD otherwise.
    ad_m: f64,
    mssd_m: f64,
    /// Already scaled to the 640-pixel reference width.
    mspd_px: f64,
}

/// One evaluated target slot: a GT instance scored by its matched estimate, or a miss.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalRecord {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    /// Index of the matched GT instance in the frame, `None` for a target slot no estimate
    /// filled.
    pub gt_index: Option<usize>,
    /// Score of the matched estimate (`None` when missed).
    pub score: Option<f64>,
    /// ADD, metres (+inf when missed; NaN when not computed).
    pub add_m: f64,
    /// ADD-S, metres.
    pub adi_m: f64,
    /// MSSD, metres.
    pub mssd_m: f64,
    /// MSPD at the 640-pixel reference width, pixels.
    pub mspd_px: f64,
}

/// Per-target BOP matching counts: for each threshold, how many GT instances were matched.
#[derive(Debug, Clone, PartialEq)]
struct TargetScores {
    obj_id: u32,
    inst_count: u32,
    ad_matches: u32,
    mssd_matches: [u32; BOP_THRESHOLD_COUNT],
    mspd_matches: [u32; BOP_THRESHOLD_COUNT],
    records: Vec<EvalRecord>,
    /// Target slots with no estimate at all.
    missed: u32,
}

/// Everything an evaluation produced: the per-instance records and the pooled counts.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub config: EvalConfig,
    pub records: Vec<EvalRecord>,
    targets: Vec<TargetScores>,
    /// Objects that appear in the targets, with their info.
    pub objects: BTreeMap<u32, ObjectInfo>,
    /// Estimates that belong to no target (other images or objects), ignored.
    pub ignored_estimates: usize,
}

/// An object's evaluation model and its symmetry transforms, built once.
#[derive(Debug)]
struct ObjectModel {
    info: ObjectInfo,
    points: ModelPoints,
    symmetries: Vec<Pose>,
}

/// Loads the evaluation points of an object (its `eval_model_path`, in metres).
pub fn load_eval_model(info: &ObjectInfo) -> Result<ModelPoints> {
    let mesh = load_mesh(&info.eval_model_path, info.eval_model_unit)?;
    ModelPoints::new(mesh.vertices_m, Some(info.diameter_m)).map_err(|source| DataError::Geometry {
        path: info.eval_model_path.clone(),
        line: None,
        field: "vertices".into(),
        source,
    })
}

/// Estimates made from the ground truth of every target (score 1, time -1): the sanity mode
/// `--gt-as-results`, which must score 100 everywhere.
pub fn gt_as_results(dataset: &Dataset) -> Vec<Estimate> {
    let wanted: BTreeSet<(u32, u32, u32)> = dataset
        .targets
        .iter()
        .map(|t| (t.scene_id, t.im_id, t.obj_id))
        .collect();
    dataset
        .frames
        .iter()
        .flat_map(|f| {
            f.instances.iter().filter_map(|inst| {
                wanted
                    .contains(&(f.scene_id, f.im_id, inst.obj_id))
                    .then_some(Estimate {
                        scene_id: f.scene_id,
                        im_id: f.im_id,
                        obj_id: inst.obj_id,
                        score: 1.0,
                        pose: inst.pose,
                        time_s: -1.0,
                    })
            })
        })
        .collect()
}

/// Scores `estimates` against the targets of `dataset`. `results_path` only names the
/// results file in errors (an estimate for an object the dataset does not define).
pub fn evaluate(
    dataset: &Dataset,
    estimates: &[Estimate],
    results_path: &Path,
    config: &EvalConfig,
) -> Result<Evaluation> {
    for e in estimates {
        if !dataset.objects.contains_key(&e.obj_id) {
            return Err(DataError::UnknownObject {
                path: results_path.to_path_buf(),
                line: None,
                obj_id: e.obj_id,
            });
        }
    }
    let target_objects: BTreeSet<u32> = dataset.targets.iter().map(|t| t.obj_id).collect();
    let models: BTreeMap<u32, ObjectModel> = target_objects
        .par_iter()
        .map(|&obj_id| {
            let info = dataset
                .objects
                .get(&obj_id)
                .ok_or_else(|| DataError::UnknownObject {
                    path: dataset.root.clone(),
                    line: None,
                    obj_id,
                })?;
            let points = load_eval_model(info)?;
            let symmetries = info.symmetries.transformations(config.max_sym_disc_step);
            Ok((
                obj_id,
                ObjectModel {
                    info: info.clone(),
                    points,
                    symmetries,
                },
            ))
        })
        .collect::<Result<_>>()?;

    let frames: HashMap<(u32, u32), usize> = dataset
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| ((f.scene_id, f.im_id), i))
        .collect();
    let mut by_target: HashMap<(u32, u32, u32), Vec<&Estimate>> = HashMap::new();
    for e in estimates {
        by_target
            .entry((e.scene_id, e.im_id, e.obj_id))
            .or_default()
            .push(e);
    }
    let target_keys: BTreeSet<(u32, u32, u32)> = dataset
        .targets
        .iter()
        .map(|t| (t.scene_id, t.im_id, t.obj_id))
        .collect();
    let ignored_estimates = estimates
        .iter()
        .filter(|e| !target_keys.contains(&(e.scene_id, e.im_id, e.obj_id)))
        .count();
    if ignored_estimates > 0 {
        tracing::warn!(
            "{}: {ignored_estimates} estimates belong to no target and are ignored",
            results_path.display()
        );
    }

    let targets: Vec<TargetScores> = dataset
        .targets
        .par_iter()
        .map(|target| {
            let frame_idx = frames
                .get(&(target.scene_id, target.im_id))
                .copied()
                .ok_or_else(|| {
                    DataError::invalid(
                        &dataset.root,
                        "targets",
                        format!(
                            "target scene {} image {} has no frame in split {:?}",
                            target.scene_id, target.im_id, dataset.split
                        ),
                    )
                })?;
            let model = models
                .get(&target.obj_id)
                .ok_or_else(|| DataError::UnknownObject {
                    path: dataset.root.clone(),
                    line: None,
                    obj_id: target.obj_id,
                })?;
            let ests = by_target
                .get(&(target.scene_id, target.im_id, target.obj_id))
                .map(Vec::as_slice)
                .unwrap_or(&[]);
            Ok(score_target(
                target,
                &dataset.frames[frame_idx],
                ests,
                model,
                config,
            ))
        })
        .collect::<Result<_>>()?;

    let records = targets
        .iter()
        .flat_map(|t| t.records.iter().cloned())
        .collect();
    let objects = models.into_iter().map(|(id, m)| (id, m.info)).collect();
    Ok(Evaluation {
        config: config.clone(),
        records,
        targets,
        objects,
        ignored_estimates,
    })
}

/// The errors of every (estimate, GT instance) pair of one target, and both matchings.
fn score_target(
    target: &Target,
    frame: &crate::FrameInfo,
    estimates: &[&Estimate],
    model: &ObjectModel,
    config: &EvalConfig,
) -> TargetScores {
    let mut ests: Vec<&Estimate> = estimates.to_vec();
    // Decreasing score; ties keep file order (a stable sort), as bop_toolkit's sort does.
    ests.sort_by(|a, b| b.score.total_cmp(&a.score));
    ests.truncate(target.inst_count as usize);
    let gts: Vec<(usize, &Pose)> = frame
        .instances
        .iter()
        .filter(|g| g.obj_id == target.obj_id)
        .map(|g| (g.gt_index, &g.pose))
        .collect();

    let diameter = model.info.diameter_m;
    let mspd_scale = MSPD_REFERENCE_WIDTH_PX / f64::from(frame.width.max(1));
    let errors: Vec<Vec<PairErrors>> = ests
        .iter()
        .map(|e| {
            gts.iter()
                .map(|(_, gt)| pair_errors(&e.pose, gt, model, frame, mspd_scale, config))
                .collect()
        })
        .collect();

    // YCB-toolbox records: each estimate (by score) takes the unmatched GT instance with the
    // lowest `ad` error; every slot left is a miss at +inf.
    let mut records = Vec::with_capacity(target.inst_count as usize);
    let mut taken = vec![false; gts.len()];
    for (ei, e) in ests.iter().enumerate() {
        let best = (0..gts.len())
            .filter(|&gi| !taken[gi])
            .min_by(|&a, &b| ad_key(&errors[ei][a]).total_cmp(&ad_key(&errors[ei][b])));
        if let Some(gi) = best {
            taken[gi] = true;
            let pe = &errors[ei][gi];
            records.push(EvalRecord {
                scene_id: target.scene_id,
                im_id: target.im_id,
                obj_id: target.obj_id,
                gt_index: Some(gts[gi].0),
                score: Some(e.score),
                add_m: pe.add_m,
                adi_m: pe.adi_m,
                mssd_m: pe.mssd_m,
                mspd_px: pe.mspd_px,
            });
        }
    }
    let miss_value = |m: Metric| {
        if config.has(m) {
            f64::INFINITY
        } else {
            f64::NAN
        }
    };
    while records.len() < target.inst_count as usize {
        records.push(EvalRecord {
            scene_id: target.scene_id,
            im_id: target.im_id,
            obj_id: target.obj_id,
            gt_index: None,
            score: None,
            add_m: miss_value(Metric::Add),
            adi_m: miss_value(Metric::Adi),
            mssd_m: miss_value(Metric::Mssd),
            mspd_px: miss_value(Metric::Mspd),
        });
    }

    let ad_threshold = ADD_DIAMETER_FRACTION * diameter;
    let ad_matches = bop_match(&errors, gts.len(), |p| p.ad_m, ad_threshold);
    let mut mssd_matches = [0; BOP_THRESHOLD_COUNT];
    let mut mspd_matches = [0; BOP_THRESHOLD_COUNT];
    let mssd_th = metrics::arange_thresholds(
        MSSD_THRESHOLD_START,
        MSSD_THRESHOLD_STEP,
        BOP_THRESHOLD_COUNT,
    );
    let mspd_th = metrics::arange_thresholds(
        MSPD_THRESHOLD_START_PX,
        MSPD_THRESHOLD_STEP_PX,
        BOP_THRESHOLD_COUNT,
    );
    for i in 0..BOP_THRESHOLD_COUNT {
        // bop_toolkit divides MSSD by the diameter before comparing with the fraction.
        mssd_matches[i] = bop_match(&errors, gts.len(), |p| p.mssd_m / diameter, mssd_th[i]);
        mspd_matches[i] = bop_match(&errors, gts.len(), |p| p.mspd_px, mspd_th[i]);
    }
    TargetScores {
        obj_id: target.obj_id,
        inst_count: target.inst_count,
        ad_matches,
        mssd_matches,
        mspd_matches,
        missed: target.inst_count.saturating_sub(ests.len() as u32),
        records,
    }
}

/// The error that decides which GT instance an estimate belongs to: `ad` when computed,
/// else any computed one.
fn ad_key(p: &PairErrors) -> f64 {
    [p.ad_m, p.mssd_m, p.mspd_px]
        .into_iter()
        .find(|v| !v.is_nan())
        .unwrap_or(f64::INFINITY)
}

/// bop_toolkit `pose_matching.match_poses`: estimates in score order, each matched to the
/// unmatched GT instance with the lowest error strictly below `threshold`. Returns the number
/// of matched GT instances. NaN errors (metric not computed) never match.
fn bop_match(
    errors: &[Vec<PairErrors>],
    gt_count: usize,
    error: impl Fn(&PairErrors) -> f64,
    threshold: f64,
) -> u32 {
    let mut taken = vec![false; gt_count];
    let mut matches = 0;
    for row in errors {
        let mut best: Option<(usize, f64)> = None;
        for (gi, pe) in row.iter().enumerate() {
            let e = error(pe);
            // NaN (not computed) never matches; strict `<` as bop_toolkit.
            if taken[gi] || e.is_nan() || e >= threshold {
                continue;
            }
            if best.is_none_or(|(_, b)| e < b) {
                best = Some((gi, e));
            }
        }
        if let Some((gi, _)) = best {
            taken[gi] = true;
            matches += 1;
        }
    }
    matches
}

fn pair_errors(
    est: &Pose,
    gt: &Pose,
    model: &ObjectModel,
    frame: &crate::FrameInfo,
    mspd_scale: f64,
    config: &EvalConfig,
) -> PairErrors {
    let pts = model.points.points();
    let add_m = if config.has(Metric::Add) {
        metrics::add(est, gt, pts)
    } else {
        f64::NAN
    };
    let adi_m = if config.has(Metric::Adi) {
        metrics::adi(est, gt, &model.points, config.adi_direction)
    } else {
        f64::NAN
    };
    let ad_m = if model.info.symmetric { adi_m } else { add_m };
    // bop_toolkit skips the symmetry search when the centres are a diameter or more apart:
    // the error can only exceed every threshold (the largest is half a diameter).
    let far = (est.t - gt.t).norm() >= model.info.diameter_m;
    let mssd_m = if !config.has(Metric::Mssd) {
        f64::NAN
    } else if far {
        f64::INFINITY
    } else {
        metrics::mssd(est, gt, pts, &model.symmetries)
    };
    let mspd_px = if config.has(Metric::Mspd) {
        metrics::mspd(est, gt, pts, &frame.intrinsics, &model.symmetries) * mspd_scale
    } else {
        f64::NAN
    };
    PairErrors {
        add_m,
        adi_m,
        ad_m,
        mssd_m,
        mspd_px,
    }
}

/// Where `cfpose eval` writes its outputs inside `--out`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportPaths {
    pub json: PathBuf,
    pub markdown: PathBuf,
    pub curves_png: PathBuf,
    pub records_csv: PathBuf,
}

impl ReportPaths {
    /// The standard file names under `dir`.
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            json: dir.join("report.json"),
            markdown: dir.join("report.md"),
            curves_png: dir.join("accuracy_curves.png"),
            records_csv: dir.join("records.csv"),
        }
    }
}

#[cfg(test)]
mod tests;
