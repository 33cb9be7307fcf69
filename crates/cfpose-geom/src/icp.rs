//! Depth refinement of a pose by ICP: the observed points of an object (its masked depth,
//! camera frame) are matched to the nearest point of its model surface, and the small rigid
//! motion that best puts each observed point on the tangent plane of its match (point-to-plane,
//! linearised about the observed centroid) updates the pose, until it stops moving. The
//! tangent planes come from the model's own points ([`IcpModel::new`]: the principal axes of
//! each point's nearest neighbours), so a model needs no normals. Point-to-plane converges in
//! a few iterations where point-to-point creeps along flat faces.
//!
//! Matching runs from the observed points to the model, so only the visible side of the
//! model is ever matched and occlusion needs no special care. The model must be a dense
//! sampling of the surface (a few thousand points, see `cfpose_data::mesh::Mesh::surface_points`):
//! against a box's eight corners every observed point would match a corner. Outliers (a
//! segmentation mask that leaks onto the table or a neighbour) are handled twice: pairs farther
//! than a gate are dropped, and of the rest only the nearest [`IcpConfig::trim_fraction`] are
//! kept. The gate starts at [`IcpConfig::max_correspondence_m`] and shrinks with the residual.
//!
//! ICP is local: it corrects the few millimetres and degrees a network leaves, and a result
//! that moved farther than the network could plausibly have been off, or that fits the depth
//! worse than the start, is refused ([`IcpOutcome::accepted`]) and the start pose is kept.

use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Vector3, Vector6};

use crate::Pose;
use crate::Vec3;
use crate::kdtree::KdTree;
use crate::pose::{axis_angle, re};

/// Weight of the point-to-point distance beside the point-to-plane one in each step: small,
/// so the planes drive the fit, but enough that a direction no plane fixes (sliding along
/// the one face of a box in view) follows the nearest points instead of the noise.
const POINT_WEIGHT: f64 = 0.1;

/// Neighbours whose principal axes give a model point's normal.
const NORMAL_NEIGHBOURS: usize = 12;

/// A (model point, its normal, observed point) match; model quantities in the object frame.
type Pair = (Vector3<f64>, Vector3<f64>, Vector3<f64>);

/// How [`refine`] runs. Lengths in metres, angles in radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpConfig {
    /// Most iterations (each: match, trim, solve).
    pub iterations: usize,
    /// Gate of the first iteration: pairs farther apart are outliers.
    pub max_correspondence_m: f64,
    /// The gate never shrinks below this (about the depth noise).
    pub min_correspondence_m: f64,
    /// After gating, the nearest this fraction of pairs is kept.
    pub trim_fraction: f64,
    /// Fewer pairs than this and the pose is left as it was.
    pub min_pairs: usize,
    /// Stop once an iteration moves the pose by less than this (translation, and the
    /// rotation angle times [`Self::max_correspondence_m`]).
    pub converged_m: f64,
    /// Refuse a result that moved the translation farther than this from the start.
    pub max_translation_m: f64,
    /// Refuse a result that turned farther than this from the start.
    pub max_rotation_rad: f64,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            iterations: 30,
            max_correspondence_m: 0.02,
            min_correspondence_m: 0.004,
            trim_fraction: 0.9,
            min_pairs: 20,
            converged_m: 1e-5,
            max_translation_m: 0.04,
            max_rotation_rad: 30f64.to_radians(),
        }
    }
}

impl IcpConfig {
    /// Checks that every field is finite and in range; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("icp.{name} must be finite and positive, got {v}"))
            }
        };
        pos("max_correspondence_m", self.max_correspondence_m)?;
        pos("min_correspondence_m", self.min_correspondence_m)?;
        pos("converged_m", self.converged_m)?;
        pos("max_translation_m", self.max_translation_m)?;
        pos("max_rotation_rad", self.max_rotation_rad)?;
        if self.min_correspondence_m > self.max_correspondence_m {
            return Err(format!(
                "icp.min_correspondence_m ({}) exceeds icp.max_correspondence_m ({})",
                self.min_correspondence_m, self.max_correspondence_m
            ));
        }
        if !(self.trim_fraction > 0.0 && self.trim_fraction <= 1.0) {
            return Err(format!(
                "icp.trim_fraction must be in (0, 1], got {}",
                self.trim_fraction
            ));
        }
        if self.min_pairs < 3 {
            return Err(format!(
                "icp.min_pairs must be at least 3 (a rigid fit needs three points), got {}",
                self.min_pairs
            ));
        }
        Ok(())
    }
}

/// What [`refine`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOutcome {
    /// The refined pose, or the start pose when the result was refused.
    pub pose: Pose,
    /// Whether the refined pose was taken.
    pub accepted: bool,
    /// Iterations run.
    pub iterations: usize,
    /// Trimmed pairs of the last iteration.
    pub pairs: usize,
    /// RMS distance of the trimmed pairs at the start pose, under the final gate.
    pub start_rmse_m: f64,
    /// The same at the returned pose.
    pub rmse_m: f64,
}

/// An object's surface samples in its own frame, with a normal each, indexed for matching.
/// Built once per object.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpModel {
    pub(crate) tree: KdTree,
    pub(crate) points: Vec<Vec3>,
    normals: Vec<Vector3<f64>>,
    /// Colours of `points`, 0..255 as f32, for the appearance check of [`crate::turns`].
    pub(crate) colours: Option<Vec<[f32; 3]>>,
    /// [`Self::spacing`].
    spacing: f64,
}

impl IcpModel {
    /// Indexes `points` (object frame, metres) and estimates each point's normal (sign
    /// arbitrary: the point-to-plane distance does not care) as the least axis of its
    /// [`NORMAL_NEIGHBOURS`] nearest neighbours.
    pub fn new(points: &[Vec3]) -> Self {
        let tree = KdTree::new(points);
        // Per point its normal and the distance to its nearest other point (for `spacing`).
        let (normals, mut gaps): (Vec<Vector3<f64>>, Vec<f64>) = points
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let near = tree.k_nearest(p, NORMAL_NEIGHBOURS);
                let gap = near
                    .iter()
                    .find(|&&(i, _)| i != j)
                    .map_or(f64::NAN, |&(_, d2)| d2.sqrt());
                let n = near.len().max(1) as f64;
                let c = near
                    .iter()
                    .fold(Vector3::zeros(), |a, (i, _)| a + Vector3::from(points[*i]))
                    / n;
                let cov = near.iter().fold(Matrix3::zeros(), |a, (i, _)| {
                    let d = Vector3::from(points[*i]) - c;
                    a + d * d.transpose()
                });
                let eig = SymmetricEigen::new(cov);
                let k = eig.eigenvalues.imin();
                (eig.eigenvectors.column(k).into_owned(), gap)
            })
            .unzip();
        gaps.retain(|g| g.is_finite());
        let spacing = if gaps.is_empty() {
            0.0
        } else {
            let mid = gaps.len() / 2;
            *gaps.select_nth_unstable_by(mid, f64::total_cmp).1
        };
        Self {
            tree,
            points: points.to_vec(),
            normals,
            colours: None,
            spacing,
        }
    }

    /// The same model with a colour for each point (8-bit RGB, in the order of the points),
    /// which [`crate::turns`] compares with the camera's colours. An error when the counts
    /// differ.
    pub fn with_colours(mut self, colours: &[[u8; 3]]) -> Result<Self, String> {
        if colours.len() != self.points.len() {
            return Err(format!(
                "{} colours for {} model points",
                colours.len(),
                self.points.len()
            ));
        }
        self.colours = Some(colours.iter().map(|c| c.map(f32::from)).collect());
        Ok(self)
    }

    /// Whether the model carries colours ([`Self::with_colours`]).
    pub fn has_colours(&self) -> bool {
        self.colours.is_some()
    }

    /// The model's surface points (object frame, metres).
    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// The sampling step of the model's points (metres): the median distance from a point
    /// to its nearest other point; 0 with fewer than two points.
    pub fn spacing(&self) -> f64 {
        self.spacing
    }
}

/// Refines `start` (model -> camera) so that `model` fits `observed` (camera-frame points of
/// the object). Non-finite observed points are skipped. See the module documentation for the
/// safeguards.
pub fn refine(model: &IcpModel, observed: &[Vec3], start: &Pose, cfg: &IcpConfig) -> IcpOutcome {
    let observed: Vec<Vector3<f64>> = observed
        .iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .map(|p| Vector3::from(*p))
        .collect();
    let unchanged = |iterations| IcpOutcome {
        pose: *start,
        accepted: false,
        iterations,
        pairs: 0,
        start_rmse_m: f64::INFINITY,
        rmse_m: f64::INFINITY,
    };
    if observed.len() < cfg.min_pairs || model.points.is_empty() {
        return unchanged(0);
    }
    let mut pose = *start;
    let mut gate = cfg.max_correspondence_m;
    let mut iterations = 0;
    let mut pairs = Vec::with_capacity(observed.len());
    for _ in 0..cfg.iterations {
        iterations += 1;
        let Some(rmse) = match_pairs(model, &observed, &pose, gate, cfg, &mut pairs) else {
            break;
        };
        let Some(next) = point_to_plane_step(&pose, &pairs) else {
            break;
        };
        let moved = (next.t - pose.t).norm() + re(&next.r, &pose.r) * cfg.max_correspondence_m;
        pose = next;
        gate = (3.0 * rmse).clamp(cfg.min_correspondence_m, gate);
        if moved < cfg.converged_m {
            break;
        }
    }
    // Score the start and the result the same way: under the final gate.
    let score = |p: &Pose, pairs: &mut Vec<Pair>| {
        match_pairs(model, &observed, p, gate, cfg, pairs).map(|r| (r, pairs.len()))
    };
    let start_score = score(start, &mut pairs);
    let Some((rmse, n)) = score(&pose, &mut pairs) else {
        return unchanged(iterations);
    };
    let start_rmse = start_score.map_or(f64::INFINITY, |s| s.0);
    // The start must not fit better, counting a start that keeps fewer pairs as worse.
    let fits = start_score.is_none_or(|(s, sn)| rmse <= s || n > sn);
    let plausible = (pose.t - start.t).norm() <= cfg.max_translation_m
        && re(&pose.r, &start.r) <= cfg.max_rotation_rad;
    let accepted = fits && plausible;
    IcpOutcome {
        pose: if accepted { pose } else { *start },
        accepted,
        iterations,
        pairs: n,
        start_rmse_m: start_rmse,
        rmse_m: if accepted { rmse } else { start_rmse },
    }
}

/// Fills `pairs` with (model point, normal, observed point) for the observed points whose nearest
/// model point under `pose` is within `gate`, trimmed to the nearest `cfg.trim_fraction`,
/// and returns their RMS distance. `None` when fewer than `cfg.min_pairs` remain.
fn match_pairs(
    model: &IcpModel,
    observed: &[Vector3<f64>],
    pose: &Pose,
    gate: f64,
    cfg: &IcpConfig,
    pairs: &mut Vec<Pair>,
) -> Option<f64> {
    pairs.clear();
    let rt = pose.r.transpose();
    let mut scored: Vec<(f64, usize, Vector3<f64>)> = Vec::with_capacity(observed.len());
    for p in observed {
        let q = rt * (p - pose.t);
        let Some((i, d2)) = model.tree.nearest(&[q.x, q.y, q.z]) else {
            continue;
        };
        if d2 <= gate * gate {
            scored.push((d2, i, *p));
        }
    }
    let keep = ((scored.len() as f64 * cfg.trim_fraction).ceil() as usize).min(scored.len());
    if keep < cfg.min_pairs {
        return None;
    }
    if keep < scored.len() {
        scored.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
        scored.truncate(keep);
    }
    let sum_sq: f64 = scored.iter().map(|s| s.0).sum();
    pairs.extend(
        scored
            .into_iter()
            .map(|(_, i, p)| (Vector3::from(model.points[i]), model.normals[i], p)),
    );
    Some((sum_sq / keep as f64).sqrt())
}

/// One Gauss-Newton step of the point-to-plane distance from `pose`: the small turn `w` about
/// the observed centroid `c` and shift `u` that minimise the sum over pairs of
/// `((s + w x (s - c) + u - p) . n)^2`, with `s` and `n` the model point and normal under
/// `pose`. A little damping keeps the directions the pairs do not fix (sliding along a plane,
/// turning about a can's axis) where they are. `None` for a singular system.
fn point_to_plane_step(pose: &Pose, pairs: &[Pair]) -> Option<Pose> {
    let n = pairs.len() as f64;
    let c = pairs.iter().fold(Vector3::zeros(), |a, (_, _, p)| a + p) / n;
    let (mut a, mut b) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
    for (m, nm, p) in pairs {
        let s = pose.r * m + pose.t;
        let nc = pose.r * nm;
        let j = {
            let w = (s - c).cross(&nc);
            Vector6::new(w.x, w.y, w.z, nc.x, nc.y, nc.z)
        };
        let r = (s - p).dot(&nc);
        a += j * j.transpose();
        b -= j * r;
        // The point-to-point term: e + w x (s - c) + u, with e = s - p; its Jacobian is
        // [-[s - c]x, I]. Weighted low, it holds the directions a plane leaves free.
        let sc = s - c;
        let e = s - p;
        let skew = Matrix3::new(0.0, -sc.z, sc.y, sc.z, 0.0, -sc.x, -sc.y, sc.x, 0.0);
        let mut jp = nalgebra::Matrix3x6::<f64>::zeros();
        jp.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew));
        jp.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        a += jp.transpose() * jp * POINT_WEIGHT;
        b -= jp.transpose() * e * POINT_WEIGHT;
    }
    let damping = 1e-6 * a.diagonal().max().max(1e-300);
    for k in 0..6 {
        a[(k, k)] += damping;
    }
    let x = a.cholesky()?.solve(&b);
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    let w = Vector3::new(x[0], x[1], x[2]);
    let u = Vector3::new(x[3], x[4], x[5]);
    let angle = w.norm();
    let turn = if angle > 0.0 {
        axis_angle((w / angle).into(), angle)
    } else {
        Matrix3::identity()
    };
    Some(Pose::new(turn * pose.r, turn * (pose.t - c) + c + u))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Surface samples of a `sx x sy x sz` box centred on the origin (a box, not a can: its
    /// pose is fixed by its faces up to its 180° turns, which a local method never reaches),
    /// with the outward normal of each sample.
    fn box_surface(size: Vec3, n: usize, rng: &mut ChaCha8Rng) -> Vec<(Vec3, Vec3)> {
        let areas = [size[1] * size[2], size[0] * size[2], size[0] * size[1]];
        let total: f64 = 2.0 * areas.iter().sum::<f64>();
        (0..n)
            .map(|_| {
                let mut pick = rng.random::<f64>() * total;
                let mut axis = 0;
                while axis < 2 && pick > 2.0 * areas[axis] {
                    pick -= 2.0 * areas[axis];
                    axis += 1;
                }
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                let mut p = [0.0; 3];
                let mut nrm = [0.0; 3];
                for k in 0..3 {
                    p[k] = (rng.random::<f64>() - 0.5) * size[k];
                }
                p[axis] = sign * size[axis] / 2.0;
                nrm[axis] = sign;
                (p, nrm)
            })
            .collect()
    }

    struct Scene {
        model: IcpModel,
        observed: Vec<Vec3>,
        gt: Pose,
    }

    /// A box 12 x 8 x 5 cm at 0.8 m, seen from the camera: the samples whose normal faces the
    /// camera, with 1 mm of depth noise, plus `outliers` points of a table plane behind it.
    fn scene(seed: u64, outliers: usize) -> Scene {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let size = [0.12, 0.08, 0.05];
        let model: Vec<Vec3> = box_surface(size, 3000, &mut rng)
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        let r = axis_angle([0.3, 1.0, 0.2], 0.7) * axis_angle([1.0, 0.0, 0.0], 0.4);
        let gt = Pose::new(r, Vector3::new(0.05, -0.03, 0.8));
        let mut observed = Vec::new();
        for (p, n) in box_surface(size, 1500, &mut rng) {
            let pc = gt.transform(&p);
            let nc = r * Vector3::from(n);
            // Visible when the normal faces the camera at the origin.
            if nc.dot(&Vector3::from(pc)) < 0.0 {
                let noise: f64 = (rng.random::<f64>() - 0.5) * 0.002;
                observed.push([pc[0], pc[1], pc[2] * (1.0 + noise / pc[2])]);
            }
        }
        for _ in 0..outliers {
            let x = gt.t.x + (rng.random::<f64>() - 0.5) * 0.3;
            let y = gt.t.y + 0.06 + rng.random::<f64>() * 0.02;
            observed.push([x, y, gt.t.z + (rng.random::<f64>() - 0.5) * 0.2]);
        }
        Scene {
            model: IcpModel::new(&model),
            observed,
            gt,
        }
    }

    fn errors(a: &Pose, b: &Pose) -> (f64, f64) {
        ((a.t - b.t).norm(), re(&a.r, &b.r).to_degrees())
    }

    fn perturbed(gt: &Pose, dt: Vector3<f64>, axis: Vec3, deg: f64) -> Pose {
        Pose::new(axis_angle(axis, deg.to_radians()) * gt.r, gt.t + dt)
    }

    #[test]
    fn recovers_a_pose_a_network_left_off_by_centimetres_and_degrees() {
        let s = scene(1, 0);
        let start = perturbed(
            &s.gt,
            Vector3::new(0.012, -0.008, 0.01),
            [1.0, 2.0, 0.5],
            8.0,
        );
        let (t0, r0) = errors(&start, &s.gt);
        let out = refine(&s.model, &s.observed, &start, &IcpConfig::default());
        let (t1, r1) = errors(&out.pose, &s.gt);
        assert!(out.accepted, "{out:?}");
        assert!(
            t1 < 0.002 && r1 < 1.0,
            "from {t0:.4} m {r0:.1}° to {t1:.4} m {r1:.2}°"
        );
        assert!(out.rmse_m < out.start_rmse_m, "{out:?}");
        assert!(out.iterations > 1 && out.pairs > 100, "{out:?}");
    }

    #[test]
    fn table_points_in_the_mask_do_not_pull_the_pose() {
        // A fifth of the points are a leaked mask: the table behind and below the box.
        let s = scene(2, 150);
        let start = perturbed(
            &s.gt,
            Vector3::new(-0.008, 0.006, 0.008),
            [0.0, 1.0, 1.0],
            6.0,
        );
        let out = refine(&s.model, &s.observed, &start, &IcpConfig::default());
        let (t1, r1) = errors(&out.pose, &s.gt);
        assert!(
            out.accepted && t1 < 0.004 && r1 < 2.0,
            "{t1:.4} m {r1:.2}° {out:?}"
        );
    }

    #[test]
    fn a_start_far_from_the_depth_is_left_as_it_was() {
        let s = scene(3, 0);
        let start = perturbed(&s.gt, Vector3::new(0.15, 0.0, 0.0), [0.0, 0.0, 1.0], 5.0);
        let out = refine(&s.model, &s.observed, &start, &IcpConfig::default());
        assert!(!out.accepted, "{out:?}");
        assert_eq!(out.pose, start);
        // Too few points at all: unchanged too.
        let out = refine(&s.model, &s.observed[..5], &s.gt, &IcpConfig::default());
        assert!(!out.accepted && out.pose == s.gt && out.iterations == 0);
    }

    #[test]
    fn a_result_that_moved_too_far_is_refused() {
        let s = scene(4, 0);
        let start = perturbed(&s.gt, Vector3::new(0.012, 0.0, 0.0), [0.0, 1.0, 0.0], 4.0);
        let cfg = IcpConfig {
            max_translation_m: 0.005,
            ..IcpConfig::default()
        };
        let out = refine(&s.model, &s.observed, &start, &cfg);
        assert!(!out.accepted && out.pose == start, "{out:?}");
    }

    #[test]
    fn normals_of_a_box_are_its_face_axes() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let samples = box_surface([0.12, 0.08, 0.05], 3000, &mut rng);
        let points: Vec<Vec3> = samples.iter().map(|(p, _)| *p).collect();
        let model = IcpModel::new(&points);
        // Away from the edges (farther than the neighbourhood reaches), the normal is the
        // face's, up to sign.
        let mut checked = 0;
        for ((p, n), got) in samples.iter().zip(&model.normals) {
            let edge = (0..3)
                .filter(|&k| n[k] == 0.0)
                .map(|k| [0.06, 0.04, 0.025][k] - p[k].abs())
                .fold(f64::INFINITY, f64::min);
            if edge > 0.012 {
                assert!(
                    got.dot(&Vector3::from(*n)).abs() > 0.99,
                    "{p:?}: {got:?} vs {n:?}"
                );
                checked += 1;
            }
        }
        assert!(checked > 1000, "{checked}");
    }

    #[test]
    fn config_errors_name_the_field() {
        let bad = |f: fn(&mut IcpConfig)| {
            let mut c = IcpConfig::default();
            f(&mut c);
            c.validate().unwrap_err()
        };
        assert!(IcpConfig::default().validate().is_ok());
        assert!(bad(|c| c.trim_fraction = 0.0).contains("trim_fraction"));
        assert!(bad(|c| c.max_correspondence_m = f64::NAN).contains("max_correspondence_m"));
        assert!(bad(|c| c.min_correspondence_m = 1.0).contains("min_correspondence_m"));
        assert!(bad(|c| c.min_pairs = 2).contains("min_pairs"));
    }
}
