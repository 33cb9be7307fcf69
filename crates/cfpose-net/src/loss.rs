//! The estimator and refiner losses (`reference_spec.md` §9, §10), on true mini-batches.
//!
//! * [`estimator_loss`]: per hypothesis i the mean distance D_i between the model points under
//!   the predicted pose and the target (ADD, ordered correspondence; for symmetric objects ADD-S,
//!   each predicted point against its nearest target point), then `mean_i(D_i c_i − w log c_i)`.
//!   It also returns the best-confidence hypothesis's D ("dis", metres) and the cloud and target
//!   in that hypothesis's frame, the refiner's inputs.
//! * [`refiner_loss`]: D of one refiner delta (ADD-S always for symmetric objects) and the
//!   cloud and target re-expressed by that delta, consistent with the right-multiplied
//!   composition of [`BatchPose::compose`].
//!
//! Every function returns per-sample values [B]; the caller reduces (the reference sums over its
//! gradient-accumulation group, §11). The symmetric matching is a 1-NN search without a
//! compiled extension: an exact k-d tree ([`cfpose_geom::kdtree::KdTree`]) on the CPU or a chunked brute-force search on the
//! tensors' device ([`NnSearch`]; `cargo bench -p cfpose-net --bench nn_search` compares them).

use cfpose_geom::kdtree::KdTree;
use tch::{Device, Kind, Tensor};

use crate::model::pose::{POINT_DIM, QUAT_DIM, TRANS_DIM, quaternion_to_matrix};
use crate::model::{BatchPose, PoseNetOutput, RefineDelta};
use crate::{NetError, Result};

/// Distances held at once by the brute-force search: 4M entries, 16 MiB in f32. The paper
/// preset's 500,000 queries (N = 1000 hypotheses × M = 500 model points) against 500 targets
/// run in 60 chunks of this size.
const NN_CHUNK_DISTANCES: i64 = 1 << 22;
/// Queries below which the k-d tree search stays on the calling thread.
const KD_MIN_QUERIES_PER_THREAD: usize = 16_384;

/// How the ADD-S matching finds each predicted point's nearest target point. Every method is
/// exact in squared Euclidean distance and breaks ties toward the lower target index (§9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NnSearch {
    /// [`NnSearch::KdTree`] for CPU tensors, [`NnSearch::Tensor`] on any other device: the
    /// faster of the two on each (measured by the `nn_search` bench).
    #[default]
    Auto,
    /// A k-d tree per batch element over its targets, queried on host threads (tensors on
    /// another device are copied to the host and the indices back).
    KdTree,
    /// Chunked brute-force distances and an argmin on the tensors' device.
    Tensor,
}

impl NnSearch {
    /// The concrete method for tensors on `device`.
    pub fn resolve(self, device: Device) -> Self {
        match (self, device) {
            (Self::Auto, Device::Cpu) => Self::KdTree,
            (Self::Auto, _) => Self::Tensor,
            (method, _) => method,
        }
    }
}

/// Settings of the estimator loss that change during training (§11).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorLossConfig {
    /// Weight of the confidence regulariser: 0.015, then 0.0045 after the decay.
    pub w: f64,
    /// The refine phase: the estimator is frozen and symmetric objects skip the matching (§9).
    pub refine: bool,
    /// The nearest-neighbour method of the symmetric matching.
    pub search: NnSearch,
}

impl EstimatorLossConfig {
    /// The config with the automatic nearest-neighbour method.
    pub fn new(w: f64, refine: bool) -> Self {
        Self {
            w,
            refine,
            search: NnSearch::Auto,
        }
    }
}

/// The estimator loss of a batch and the refiner's inputs.
#[derive(Debug)]
pub struct EstimatorLoss {
    /// `mean_i(D_i c_i − w log c_i)` per sample, differentiable, [B].
    pub loss: Tensor,
    /// D of the best-confidence hypothesis per sample, metres, detached, [B].
    pub dis: Tensor,
    /// The input cloud in that hypothesis's frame, R*ᵀ(p − t*), detached, [B, N, 3].
    pub new_points: Tensor,
    /// The target in that frame, R*ᵀ(target − t*), detached, [B, M, 3].
    pub new_target: Tensor,
}

/// The refiner loss of one iteration and the next iteration's inputs.
#[derive(Debug)]
pub struct RefinerLoss {
    /// D of the delta per sample, metres: the loss itself, differentiable, [B].
    pub dis: Tensor,
    /// The cloud re-expressed by the delta, ΔRᵀ(p' − Δt), detached, [B, N, 3].
    pub new_points: Tensor,
    /// The target re-expressed by the delta, ΔRᵀ(target' − Δt), detached, [B, M, 3].
    pub new_target: Tensor,
}

/// The estimator loss (§9) with the automatic nearest-neighbour method; see
/// [`estimator_loss_with`].
pub fn estimator_loss(
    out: &PoseNetOutput,
    points_cam: &Tensor,
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
    w: f64,
    refine: bool,
) -> Result<EstimatorLoss> {
    estimator_loss_with(
        &EstimatorLossConfig::new(w, refine),
        out,
        points_cam,
        model_points,
        target,
        symmetric,
    )
}

/// The estimator loss (§9). `out` holds pred_r [B, N, 4], pred_t [B, N, 3] and pred_c
/// [B, N, 1]; `points_cam` is the input cloud [B, N, 3], `model_points` [B, M, 3] the sampled
/// model points (object frame), `target` [B, M, 3] the same points under the ground-truth pose
/// (camera frame, with the cloud's augmentation offset), `symmetric` [B] whether each
/// element's object uses ADD-S. All floating tensors share one kind and device.
///
/// Hypothesis i predicts pred_ij = R(q_i/‖q_i‖) m_j + p_i + t_i, and
/// D_i = (1/M) Σ_j ‖pred_ij − target_π(ij)‖ with π the identity (ADD), or for a symmetric
/// element outside the refine phase the nearest target point to pred_ij (ADD-S), a constant
/// without gradient. The matching searches all N·M predicted points of an element jointly.
pub fn estimator_loss_with(
    cfg: &EstimatorLossConfig,
    out: &PoseNetOutput,
    points_cam: &Tensor,
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
) -> Result<EstimatorLoss> {
    let (b, n) = check_estimator_inputs(cfg, out, points_cam, model_points, target, symmetric)?;
    let rot = quaternion_to_matrix(&out.pred_r.reshape([b * n, QUAT_DIM])).view([b, n, 3, 3]);
    // Row vectors: m_j Rᵢᵀ + (p_i + t_i).
    let pred = model_points
        .unsqueeze(1)
        .matmul(&rot.transpose(2, 3)) // [B, N, M, 3]
        + (points_cam + &out.pred_t).unsqueeze(2); // [B, N, 1, 3]
    let no_matching = vec![false; symmetric.len()];
    let matched = if cfg.refine { &no_matching } else { symmetric };
    let d = mean_distance(&pred, target, matched, cfg.search)?; // [B, N]
    let c = out.pred_c.squeeze_dim(2); // [B, N]
    let loss = (&d * &c - c.log() * cfg.w).mean_dim(1, false, None::<Kind>); // [B]
    // best_pose picks the same argmax of pred_c, so dis and the frame are one hypothesis's.
    let best = c.argmax(1, false).unsqueeze(1); // [B, 1]
    let dis = d.gather(1, &best, false).squeeze_dim(1).detach(); // [B]
    let (new_points, new_target) = tch::no_grad(|| {
        let pose = out.best_pose(points_cam);
        (pose.to_local(points_cam), pose.to_local(target))
    });
    Ok(EstimatorLoss {
        loss,
        dis,
        new_points: new_points.detach(),
        new_target: new_target.detach(),
    })
}

/// The refiner loss of one iteration (§10) with the automatic nearest-neighbour method; see
/// [`refiner_loss_with`].
pub fn refiner_loss(
    delta: &RefineDelta,
    points: &Tensor,
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
) -> Result<RefinerLoss> {
    refiner_loss_with(
        NnSearch::Auto,
        delta,
        points,
        model_points,
        target,
        symmetric,
    )
}

/// The refiner loss of one iteration (§10). `delta` holds Δq [B, 4] and Δt [B, 3], predicted
/// from `points` [B, N, 3], the cloud in the current estimate's frame; `model_points`
/// [B, M, 3] are in the object frame and `target` [B, M, 3] is the target in the current
/// frame (the previous iteration's `new_target`).
///
/// D = (1/M) Σ_j ‖ΔR m_j + Δt − target_π(j)‖, with the nearest-target matching for every
/// symmetric element. The returned cloud and target are those of the composed estimate
/// T·ΔT ([`BatchPose::compose`]), so they feed the next iteration directly.
pub fn refiner_loss_with(
    search: NnSearch,
    delta: &RefineDelta,
    points: &Tensor,
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
) -> Result<RefinerLoss> {
    check_refiner_inputs(delta, points, model_points, target, symmetric)?;
    let step = BatchPose {
        rot: quaternion_to_matrix(&delta.dq), // [B, 3, 3]
        trans: delta.dt.shallow_clone(),      // [B, 3]
    };
    let pred = model_points.bmm(&step.rot.transpose(1, 2)) + step.trans.unsqueeze(1); // [B, M, 3]
    let dis = mean_distance(&pred.unsqueeze(1), target, symmetric, search)?.squeeze_dim(1); // [B]
    let (new_points, new_target) = tch::no_grad(|| (step.to_local(points), step.to_local(target)));
    Ok(RefinerLoss {
        dis,
        new_points: new_points.detach(),
        new_target: new_target.detach(),
    })
}

/// Mean distance per hypothesis: predicted points `pred` [B, H, M, 3] against `target`
/// [B, M, 3], ordered (ADD) or, where `symmetric[b]`, against the nearest target point
/// (ADD-S, no gradient through the match) → [B, H].
fn mean_distance(
    pred: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
    search: NnSearch,
) -> Result<Tensor> {
    let diff = if symmetric.iter().any(|&s| s) {
        pred - matched_targets(pred, target, symmetric, search)?
    } else {
        pred - target.unsqueeze(1)
    }; // [B, H, M, 3]
    Ok(diff
        .norm_scalaropt_dim(2, [3i64].as_slice(), false) // [B, H, M]
        .mean_dim(2, false, None::<Kind>)) // [B, H]
}

/// The target point each predicted point is compared with, [B, H, M, 3], detached: the
/// ordered one for non-symmetric elements, the nearest one for symmetric elements.
fn matched_targets(
    pred: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
    search: NnSearch,
) -> Result<Tensor> {
    let s = pred.size();
    let (b, h, m) = (s[0], s[1], s[2]);
    let device = pred.device();
    let rows: Vec<i64> = (0..b).filter(|&i| symmetric[i as usize]).collect();
    let rows = Tensor::from_slice(&rows).to_device(device);
    // Point-major query order (for each model point j, all hypotheses i): the same model point
    // under neighbouring hypotheses lands close by, which the k-d tree's warm start exploits.
    let queries = pred
        .detach()
        .index_select(0, &rows)
        .transpose(1, 2)
        .reshape([-1, m * h, POINT_DIM]); // [S, M·H, 3]
    let found = nearest_neighbours(&queries, &target.index_select(0, &rows), search)?
        .view([-1, m, h])
        .transpose(1, 2)
        .reshape([-1, h * m]); // [S, H·M]
    let ordered = Tensor::arange(m, (Kind::Int64, device)).repeat([b, h]); // [B, H·M]
    let index = ordered.index_copy(0, &rows, &found);
    Ok(target
        .detach()
        .gather(
            1,
            &index.unsqueeze(2).expand([b, h * m, POINT_DIM], false),
            false,
        )
        .view([b, h, m, POINT_DIM]))
}

/// Index of the nearest reference point of every query: `queries` [B, Q, 3] and `refs`
/// [B, M, 3] (M ≥ 1, one floating kind, one device) → int64 [B, Q] on their device. Squared
/// Euclidean distance, ties to the lower index; no gradient. Queries in a spatially coherent
/// order run faster with [`NnSearch::KdTree`] (each search starts from the previous answer).
pub fn nearest_neighbours(queries: &Tensor, refs: &Tensor, search: NnSearch) -> Result<Tensor> {
    let (qs, rs) = (queries.size(), refs.size());
    if qs.len() != 3 || rs.len() != 3 || qs[0] != rs[0] || qs[2] != POINT_DIM || rs[2] != POINT_DIM
    {
        return Err(input(
            "nearest_neighbours",
            format!("expected queries [B, Q, 3] and refs [B, M, 3], got {qs:?} and {rs:?}"),
        ));
    }
    if rs[1] == 0 && qs[1] > 0 {
        return Err(input("nearest_neighbours", "no reference points".into()));
    }
    check_same("nearest_neighbours", queries, &[refs])?;
    let device = refs.device();
    tch::no_grad(|| match search.resolve(device) {
        NnSearch::Tensor => Ok(nearest_brute_force(queries, refs)),
        _ => nearest_kdtree(queries, refs).map(|t| t.to_device(device)),
    })
}

/// Chunked brute force: argmin_j ‖r_j‖² − 2 q·r_j, which orders the targets as ‖q − r_j‖²
/// does. Both sets are centred on the targets' mean first, so the expansion loses no precision
/// to the clouds' distance from the camera.
fn nearest_brute_force(queries: &Tensor, refs: &Tensor) -> Tensor {
    let (b, nq, m) = (queries.size()[0], queries.size()[1], refs.size()[1]);
    let centre = refs.mean_dim(1, true, None::<Kind>); // [B, 1, 3]
    let q = queries - &centre; // [B, Q, 3]
    let r = refs - &centre; // [B, M, 3]
    let r_sq = r
        .square()
        .sum_dim_intlist(2, false, None::<Kind>)
        .unsqueeze(1); // [B, 1, M]
    let r_t = r.transpose(1, 2); // [B, 3, M]
    let chunk = (NN_CHUNK_DISTANCES / (b * m).max(1)).max(1);
    let parts: Vec<Tensor> = (0..nq)
        .step_by(chunk as usize)
        .map(|start| {
            let q = q.narrow(1, start, chunk.min(nq - start)); // [B, chunk, 3]
            r_sq.baddbmm(&q, &r_t, 1.0, -2.0).argmin(2, false) // [B, chunk]
        })
        .collect();
    if parts.is_empty() {
        Tensor::zeros([b, 0], (Kind::Int64, queries.device()))
    } else {
        Tensor::cat(&parts, 1)
    }
}

/// The k-d tree search on host threads: one tree per batch element, its queries split into
/// contiguous runs, one per thread.
fn nearest_kdtree(queries: &Tensor, refs: &Tensor) -> Result<Tensor> {
    let (b, nq) = (queries.size()[0], queries.size()[1] as usize);
    let host = |t: &Tensor| -> Result<Vec<[f64; 3]>> {
        let flat = Vec::<f64>::try_from(&t.to_device(Device::Cpu).contiguous().view([-1]))?;
        Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    };
    let (q_all, r_all) = (host(queries)?, host(refs)?);
    let m = r_all.len() / b.max(1) as usize;
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(nq.div_ceil(KD_MIN_QUERIES_PER_THREAD))
        .max(1);
    let mut out = vec![0i64; q_all.len()];
    for (i, out_b) in out.chunks_mut(nq.max(1)).enumerate() {
        let tree = KdTree::new(&r_all[i * m..(i + 1) * m]);
        let q_b = &q_all[i * nq..(i + 1) * nq];
        let run = nq.div_ceil(threads).max(1);
        if threads == 1 {
            nearest_into(&tree, q_b, out_b);
        } else {
            std::thread::scope(|s| {
                for (q, o) in q_b.chunks(run).zip(out_b.chunks_mut(run)) {
                    let tree = &tree;
                    s.spawn(move || nearest_into(tree, q, o));
                }
            });
        }
    }
    Ok(Tensor::from_slice(&out).view([b, nq as i64]))
}

/// The input index of the nearest tree point of every query into `out` (lowest index on ties).
fn nearest_into(tree: &KdTree, queries: &[[f64; 3]], out: &mut [i64]) {
    for (o, (index, _)) in out.iter_mut().zip(tree.nearest_each(queries)) {
        *o = index as i64;
    }
}

fn input(what: &str, reason: String) -> NetError {
    NetError::Input {
        what: what.into(),
        reason,
    }
}

/// All of `others` have `first`'s floating kind and device.
fn check_same(what: &str, first: &Tensor, others: &[&Tensor]) -> Result<()> {
    let (kind, device) = (first.kind(), first.device());
    if !first.is_floating_point() {
        return Err(input(
            what,
            format!("expected floating tensors, got {kind:?}"),
        ));
    }
    for t in others {
        if t.kind() != kind || t.device() != device {
            return Err(input(
                what,
                format!(
                    "tensors of one kind and device expected, got {kind:?} on {device:?} and {:?} on {:?}",
                    t.kind(),
                    t.device()
                ),
            ));
        }
    }
    Ok(())
}

/// Checks the model targets `model_points` and `target` ([B, M, 3], M ≥ 1) and `symmetric`
/// (length B); returns M.
fn check_targets(
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
    b: i64,
) -> Result<i64> {
    let ms = model_points.size();
    if ms.len() != 3 || ms[0] != b || ms[1] == 0 || ms[2] != POINT_DIM {
        return Err(input(
            "model_points",
            format!("expected [{b}, M, 3] with M > 0, got {ms:?}"),
        ));
    }
    if target.size() != ms {
        return Err(input(
            "target",
            format!("expected {ms:?} like model_points, got {:?}", target.size()),
        ));
    }
    if symmetric.len() != b as usize {
        return Err(input(
            "symmetric",
            format!("expected {b} flags, got {}", symmetric.len()),
        ));
    }
    Ok(ms[1])
}

/// Returns (B, N).
fn check_estimator_inputs(
    cfg: &EstimatorLossConfig,
    out: &PoseNetOutput,
    points_cam: &Tensor,
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
) -> Result<(i64, i64)> {
    let ps = points_cam.size();
    if ps.len() != 3 || ps[1] == 0 || ps[2] != POINT_DIM {
        return Err(input(
            "points_cam",
            format!("expected [B, N, 3] with N > 0, got {ps:?}"),
        ));
    }
    let (b, n) = (ps[0], ps[1]);
    for (what, t, k) in [
        ("pred_r", &out.pred_r, QUAT_DIM),
        ("pred_t", &out.pred_t, TRANS_DIM),
        ("pred_c", &out.pred_c, 1),
    ] {
        if t.size() != [b, n, k] {
            return Err(input(
                what,
                format!("expected [{b}, {n}, {k}], got {:?}", t.size()),
            ));
        }
    }
    check_targets(model_points, target, symmetric, b)?;
    check_same(
        "estimator loss",
        points_cam,
        &[&out.pred_r, &out.pred_t, &out.pred_c, model_points, target],
    )?;
    if !cfg.w.is_finite() || cfg.w < 0.0 {
        return Err(input(
            "w",
            format!("expected a finite weight >= 0, got {}", cfg.w),
        ));
    }
    Ok((b, n))
}

fn check_refiner_inputs(
    delta: &RefineDelta,
    points: &Tensor,
    model_points: &Tensor,
    target: &Tensor,
    symmetric: &[bool],
) -> Result<()> {
    let ps = points.size();
    if ps.len() != 3 || ps[2] != POINT_DIM {
        return Err(input("points", format!("expected [B, N, 3], got {ps:?}")));
    }
    let b = ps[0];
    if delta.dq.size() != [b, QUAT_DIM] || delta.dt.size() != [b, TRANS_DIM] {
        return Err(input(
            "refiner delta",
            format!(
                "expected dq [{b}, 4] and dt [{b}, 3], got {:?} and {:?}",
                delta.dq.size(),
                delta.dt.size()
            ),
        ));
    }
    check_targets(model_points, target, symmetric, b)?;
    check_same(
        "refiner loss",
        points,
        &[&delta.dq, &delta.dt, model_points, target],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_resolves_per_device() {
        assert_eq!(NnSearch::Auto.resolve(Device::Cpu), NnSearch::KdTree);
        assert_eq!(NnSearch::Auto.resolve(Device::Cuda(0)), NnSearch::Tensor);
        assert_eq!(NnSearch::Tensor.resolve(Device::Cpu), NnSearch::Tensor);
    }
}
