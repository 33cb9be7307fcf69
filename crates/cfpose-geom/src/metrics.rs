//! Pose-error metrics, named as in bop_toolkit (`pose_error.py`), and the YCB-Video toolbox's
//! VOCap AUC (`formats_and_metrics.md` §2).
//!
//! All distances are in metres, all point sets in the model frame; poses map model -> camera.

use serde::{Deserialize, Serialize};

use crate::kdtree::KdTree;
use crate::pose::{re, te};
use crate::{Intrinsics, ModelPoints, Pose, Vec3};

/// The YCB-Video toolbox's AUC range: distances above this become infinite, the integral
/// runs over [0, 0.1 m].
pub const AUC_MAX_DISTANCE_M: f64 = 0.1;
/// The `<2 cm` threshold of the YCB-Video tables (strict `<`).
pub const YCB_2CM_M: f64 = 0.02;
/// LineMOD / BOP `ad`-type correctness: error strictly below this fraction of the diameter.
pub const ADD_DIAMETER_FRACTION: f64 = 0.1;

/// Largest `max |R^T R - I|` for which [`adi`] treats a rotation as exact and searches the
/// model-frame k-d tree; beyond it a tree over the posed points is built for that pose.
pub const EXACT_ROTATION_TOLERANCE: f64 = 1e-9;

/// Which way ADD-S (`adi`) looks for nearest neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AdiDirection {
    /// For every GT-posed point, the nearest estimate-posed point: bop_toolkit and the YCB
    /// toolbox (the default).
    #[default]
    GtToEst,
    /// For every estimate-posed point, the nearest GT-posed point: DenseFusion's
    /// `eval_linemod.py`.
    EstToGt,
}

impl AdiDirection {
    /// The name written in reports (`"gt_to_est"` / `"est_to_gt"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::GtToEst => "gt_to_est",
            Self::EstToGt => "est_to_gt",
        }
    }
}

#[inline]
fn dist_sq(a: &Vec3, b: &Vec3) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// ADD: mean distance between corresponding model points under the two poses.
pub fn add(est: &Pose, gt: &Pose, points: &[Vec3]) -> f64 {
    if points.is_empty() {
        return f64::NAN;
    }
    // `R_e p + t_e - (R_g p + t_g) = (R_e - R_g) p + (t_e - t_g)`: one matrix per pose pair.
    let d = Pose::new(est.r - gt.r, est.t - gt.t);
    let sum: f64 = points
        .iter()
        .map(|p| {
            let v = d.transform(p);
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
        })
        .sum();
    sum / points.len() as f64
}

/// ADD-S (bop_toolkit `adi`): mean nearest-neighbour distance between the model under the
/// two poses, in the given direction, through the model's k-d tree.
pub fn adi(est: &Pose, gt: &Pose, model: &ModelPoints, direction: AdiDirection) -> f64 {
    // GT -> est: query the GT-posed points against the est-posed model, i.e. query
    // `est^-1 gt p` against the model frame tree.
    let (from, to) = match direction {
        AdiDirection::GtToEst => (gt, est),
        AdiDirection::EstToGt => (est, gt),
    };
    let points = model.points();
    if to.orthonormality_error() > EXACT_ROTATION_TOLERANCE {
        // The model-frame tree needs a distance-preserving `to`; real annotations can be a few
        // per mille off (LM-O GT), so search among the posed points themselves, as bop_toolkit
        // does for every pose.
        let tree = KdTree::new(&to.transform_all(points));
        let sum: f64 = from
            .transform_all(points)
            .iter()
            .map(|q| tree.nearest_sq(q).sqrt())
            .sum();
        return sum / points.len() as f64;
    }
    let rel = to.inverse().compose(from);
    let sum: f64 = points
        .iter()
        .map(|p| model.nearest_sq(&rel.transform(p)).sqrt())
        .sum();
    sum / points.len() as f64
}

/// ADD-S by brute force (exact, O(n^2)); the test oracle for [`adi`].
pub fn adi_brute_force(est: &Pose, gt: &Pose, points: &[Vec3], direction: AdiDirection) -> f64 {
    let e = est.transform_all(points);
    let g = gt.transform_all(points);
    let (queries, targets) = match direction {
        AdiDirection::GtToEst => (&g, &e),
        AdiDirection::EstToGt => (&e, &g),
    };
    let sum: f64 = queries
        .iter()
        .map(|q| {
            targets
                .iter()
                .map(|t| dist_sq(q, t))
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .sum();
    sum / points.len() as f64
}

/// bop_toolkit `proj`: mean 2D distance (pixels) between the projections of the model under the
/// two poses.
pub fn proj(est: &Pose, gt: &Pose, points: &[Vec3], k: &Intrinsics) -> f64 {
    let sum: f64 = points
        .iter()
        .map(|p| {
            let a = k.project_unchecked(&est.transform(p));
            let b = k.project_unchecked(&gt.transform(p));
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum();
    sum / points.len() as f64
}

/// bop_toolkit `mssd`: over the symmetry transforms `S`, the minimum of the maximum distance
/// between the estimate-posed points and the points under `gt ∘ S`, metres.
pub fn mssd(est: &Pose, gt: &Pose, points: &[Vec3], syms: &[Pose]) -> f64 {
    let e = est.transform_all(points);
    syms.iter()
        .map(|s| {
            let g = gt.compose(s);
            e.iter()
                .zip(points)
                .map(|(pe, p)| dist_sq(pe, &g.transform(p)))
                .fold(0.0, f64::max)
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

/// bop_toolkit `mspd`: as [`mssd`] with 2D projection distances, pixels.
pub fn mspd(est: &Pose, gt: &Pose, points: &[Vec3], k: &Intrinsics, syms: &[Pose]) -> f64 {
    let e: Vec<[f64; 2]> = points
        .iter()
        .map(|p| k.project_unchecked(&est.transform(p)))
        .collect();
    syms.iter()
        .map(|s| {
            let g = gt.compose(s);
            e.iter()
                .zip(points)
                .map(|(pe, p)| {
                    let pg = k.project_unchecked(&g.transform(p));
                    (pe[0] - pg[0]).powi(2) + (pe[1] - pg[1]).powi(2)
                })
                .fold(0.0, f64::max)
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

/// Rotation (radians) and translation (metres) errors together.
pub fn re_te(est: &Pose, gt: &Pose) -> (f64, f64) {
    (re(&est.r, &gt.r), te(&est.t, &gt.t))
}

/// VOCap AUC of the YCB-Video toolbox (`plot_accuracy_keyframe.m`), as a fraction in [0, 1].
///
/// Distances above [`AUC_MAX_DISTANCE_M`] (and non-finite ones, e.g. missed detections) count
/// in the denominator as failures; exactly 0.1 stays finite. The integral is the toolbox's
/// right-endpoint sum: each interval `(d_{k-1}, d_k]` is credited with the accuracy reached at
/// `d_k`, ties with the accuracy of the first tied entry, and the last interval up to 0.1 with
/// the final accuracy. Returns 0 when no distance is within range (MATLAB errors there) and NaN
/// for an empty list.
pub fn vocap_auc(distances: &[f64]) -> f64 {
    let n = distances.len();
    if n == 0 {
        return f64::NAN;
    }
    let mut finite: Vec<f64> = distances
        .iter()
        .copied()
        .filter(|d| d.is_finite() && *d <= AUC_MAX_DISTANCE_M)
        .collect();
    if finite.is_empty() {
        return 0.0;
    }
    finite.sort_by(f64::total_cmp);
    let m = finite.len();
    // mrec = [0, d_1..d_m, 0.1], mpre = [0, 1/n..m/n, m/n]
    let acc = |k: usize| k as f64 / n as f64; // accuracy of the k-th (1-based) entry
    let mut sum = 0.0;
    let mut prev = 0.0;
    for (idx, &d) in finite.iter().enumerate() {
        if d != prev {
            sum += (d - prev) * acc(idx + 1);
        }
        prev = d;
    }
    if AUC_MAX_DISTANCE_M != prev {
        sum += (AUC_MAX_DISTANCE_M - prev) * acc(m);
    }
    sum / AUC_MAX_DISTANCE_M
}

/// Fraction of `values` strictly below `threshold`; non-finite values count as failures.
pub fn rate_below(values: &[f64], threshold: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().filter(|v| **v < threshold).count() as f64 / values.len() as f64
}

/// `start + i * step` for i in 0..count: numpy-`arange`-identical thresholds (0.15 is
/// `0.15000000000000002`, as bop_toolkit compares with).
pub fn arange_thresholds(start: f64, step: f64, count: usize) -> Vec<f64> {
    (0..count).map(|i| start + i as f64 * step).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::axis_angle;
    use nalgebra::Vector3;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    /// The worked examples of formats_and_metrics.md §2.4.
    #[test]
    fn vocap_worked_examples() {
        assert!(close(vocap_auc(&[0.05]), 1.0, 1e-12));
        assert!(close(vocap_auc(&[0.02, 0.04, 0.06, 0.08]), 0.7, 1e-12));
        let d = [
            0.001,
            0.005,
            0.005,
            0.012,
            0.019,
            0.02,
            0.03,
            0.05,
            0.0999,
            0.1,
            0.15,
            f64::INFINITY,
        ];
        assert!(close(vocap_auc(&d), 0.63175, 1e-12), "{}", vocap_auc(&d));
        assert!(close(rate_below(&d, YCB_2CM_M), 5.0 / 12.0, 1e-15));
        assert!(close(vocap_auc(&[0.0, 0.0, 0.0]), 1.0, 1e-12));
        assert!(close(rate_below(&[0.0, 0.0, 0.0], YCB_2CM_M), 1.0, 1e-15));
        assert!(close(vocap_auc(&[0.1, 0.1]), 0.5, 1e-12));
        assert_eq!(vocap_auc(&[0.2, 0.3, f64::INFINITY]), 0.0);
        assert!(vocap_auc(&[]).is_nan());
    }

    /// 1000 exponential(0.015) draws, seed 7: the table gives 0.8541588 and <2 cm 0.743 for
    /// numpy's generator; ours differs, so check the rule's known bound instead: VOCap exceeds
    /// the exact step area by at most 1/n.
    #[test]
    fn vocap_upper_sum_bound() {
        let n = 1000;
        let d: Vec<f64> = (0..n)
            .map(|i| -0.015 * (1.0 - (i as f64 + 0.5) / n as f64).ln())
            .collect();
        let auc = vocap_auc(&d);
        // Exact area under the empirical step CDF on [0, 0.1].
        let mut s = d.clone();
        s.sort_by(f64::total_cmp);
        let mut exact = 0.0;
        for (k, &x) in s.iter().enumerate() {
            let next = s
                .get(k + 1)
                .copied()
                .unwrap_or(AUC_MAX_DISTANCE_M)
                .min(AUC_MAX_DISTANCE_M);
            if x < AUC_MAX_DISTANCE_M {
                exact += (next - x) * (k + 1) as f64 / n as f64;
            }
        }
        exact /= AUC_MAX_DISTANCE_M;
        assert!(
            auc >= exact && auc - exact <= 1.0 / n as f64 + 1e-12,
            "{auc} vs {exact}"
        );
    }

    fn cloud() -> Vec<Vec3> {
        (0..400)
            .map(|i| {
                let f = i as f64;
                [
                    (f * 0.731).sin() * 0.05,
                    (f * 1.37).cos() * 0.03,
                    (f * 0.19).sin() * 0.04,
                ]
            })
            .collect()
    }

    #[test]
    fn add_of_a_pure_translation_is_its_length() {
        let pts = cloud();
        let gt = Pose::new(
            axis_angle([0.1, 0.2, 0.3], 0.4),
            Vector3::new(0.0, 0.0, 0.7),
        );
        let est = Pose::new(gt.r, gt.t + Vector3::new(0.003, 0.004, 0.0));
        assert!(close(add(&est, &gt, &pts), 0.005, 1e-15));
        assert!(close(add(&gt, &gt, &pts), 0.0, 0.0));
    }

    #[test]
    fn adi_tree_equals_brute_force_in_both_directions() {
        let pts = cloud();
        let model = ModelPoints::new(pts.clone(), None).unwrap();
        let gt = Pose::new(
            axis_angle([0.1, 0.2, 0.3], 0.4),
            Vector3::new(0.0, 0.0, 0.7),
        );
        for (i, angle) in [0.0, 0.05, 0.3, 1.5, 3.0].iter().enumerate() {
            let est = Pose::new(
                axis_angle([1.0, -0.5, 0.2], *angle) * gt.r,
                gt.t + Vector3::new(0.002 * i as f64, -0.01, 0.004),
            );
            for dir in [AdiDirection::GtToEst, AdiDirection::EstToGt] {
                let tree = adi(&est, &gt, &model, dir);
                let brute = adi_brute_force(&est, &gt, &pts, dir);
                assert!(
                    close(tree, brute, 1e-12),
                    "angle {angle} {dir:?}: {tree} vs {brute}"
                );
            }
            // ADD-S never exceeds ADD.
            assert!(adi(&est, &gt, &model, AdiDirection::GtToEst) <= add(&est, &gt, &pts) + 1e-15);
        }
    }

    /// A rotation scaled by 1.0029 (as one LM-O GT object is): the model-frame tree would
    /// report 0.2 mm for the GT against itself; the posed-point search gives bop_toolkit's 0.
    #[test]
    fn adi_is_exact_for_slightly_non_orthonormal_rotations() {
        let pts = cloud();
        let model = ModelPoints::new(pts.clone(), None).unwrap();
        let r = axis_angle([0.1, 0.2, 0.3], 0.4) * 1.0029;
        let gt = Pose::new(r, Vector3::new(0.0, 0.0, 0.7));
        assert_eq!(adi(&gt, &gt, &model, AdiDirection::GtToEst), 0.0);
        let est = Pose::new(axis_angle([1.0, 0.0, 0.0], 0.2) * r, gt.t);
        for dir in [AdiDirection::GtToEst, AdiDirection::EstToGt] {
            let tree = adi(&est, &gt, &model, dir);
            let brute = adi_brute_force(&est, &gt, &pts, dir);
            assert!(close(tree, brute, 1e-12), "{dir:?}: {tree} vs {brute}");
        }
    }

    #[test]
    fn adi_directions_differ_on_uneven_points() {
        // Three collinear points, the estimate shifted 3 cm along the line (hand-computed).
        let pts: Vec<Vec3> = vec![[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [0.05, 0.0, 0.0]];
        let model = ModelPoints::new(pts.clone(), None).unwrap();
        let gt = Pose::identity();
        let est = Pose::new(gt.r, Vector3::new(0.03, 0.0, 0.0)); // {0.03, 0.031, 0.08}
        // GT->est: 0->0.03 (0.03), 0.001->0.03 (0.029), 0.05->0.031 (0.019).
        let a = adi(&est, &gt, &model, AdiDirection::GtToEst);
        assert!(close(a, (0.03 + 0.029 + 0.019) / 3.0, 1e-15), "{a}");
        // est->GT: 0.03->0.05 (0.02), 0.031->0.05 (0.019), 0.08->0.05 (0.03).
        let b = adi(&est, &gt, &model, AdiDirection::EstToGt);
        assert!(close(b, (0.02 + 0.019 + 0.03) / 3.0, 1e-15), "{b}");
        assert_eq!(adi(&gt, &gt, &model, AdiDirection::GtToEst), 0.0);
    }

    #[test]
    fn mssd_sees_through_a_discrete_symmetry() {
        let pts: Vec<Vec3> = vec![
            [0.05, 0.0, 0.0],
            [-0.05, 0.0, 0.0],
            [0.0, 0.02, 0.01],
            [0.0, -0.02, 0.01],
        ];
        let flip = Pose::new(
            axis_angle([0.0, 0.0, 1.0], std::f64::consts::PI),
            Vector3::zeros(),
        );
        let gt = Pose::new(
            axis_angle([0.3, 0.1, 0.0], 0.5),
            Vector3::new(0.0, 0.0, 0.6),
        );
        let est = gt.compose(&flip);
        let none = [Pose::identity()];
        let with = [Pose::identity(), flip];
        // Without the symmetry, the farthest point moved by a full 0.1 m.
        assert!(close(mssd(&est, &gt, &pts, &none), 0.1, 1e-12));
        assert!(close(mssd(&est, &gt, &pts, &with), 0.0, 1e-12));
        let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0).unwrap();
        assert!(mspd(&est, &gt, &pts, &k, &none) > 50.0);
        assert!(close(mspd(&est, &gt, &pts, &k, &with), 0.0, 1e-9));
    }

    #[test]
    fn proj_of_a_lateral_shift() {
        let pts = cloud();
        let k = Intrinsics::new(500.0, 500.0, 320.0, 240.0).unwrap();
        let gt = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
        // A rigid shift along x at fixed depth moves every point's image by fx * dx / z only
        // for points at z = 1; points at other depths move by fx * dx / z.
        let est = Pose::new(gt.r, Vector3::new(0.01, 0.0, 1.0));
        let expect: f64 =
            pts.iter().map(|p| 500.0 * 0.01 / (1.0 + p[2])).sum::<f64>() / pts.len() as f64;
        assert!(close(proj(&est, &gt, &pts, &k), expect, 1e-9));
    }

    #[test]
    fn arange_matches_numpy_edge_values() {
        let t = arange_thresholds(0.05, 0.05, 10);
        assert_eq!(t[2], 0.15000000000000002);
        assert_eq!(t[6], 0.35000000000000003);
        assert_eq!(t.len(), 10);
    }

    #[test]
    fn rate_below_is_strict() {
        assert_eq!(
            rate_below(&[0.02, 0.019_999, f64::INFINITY, f64::NAN], 0.02),
            0.25
        );
    }
}
