//! The networks at inference on stacked tensors: [`estimate_poses`] (the estimator's pose from
//! its most confident hypotheses, §7, with optional pooling of several) and [`refine_poses`]
//! (refiner steps), both run in micro-batches ([`super::batching`]), with the estimator's
//! stage times.
//!
//! Shapes: B batch, N points, H×W crop, E = `cfg.widths.emb`, L = 2·(P1 + P2) with
//! [P1, P2] = `cfg.widths.point`, k votes (see [`crate::model::posenet`]).

use std::time::{Duration, Instant};

use tch::{Kind, Tensor};

use super::batching::{INFERENCE_MICRO_BATCH, micro_batches};
use crate::model::pose::{POINT_DIM, quaternion_to_matrix};
use crate::model::{BatchPose, PoseNet, PoseRefineNet};
use crate::{NetError, Result};

/// Wall time per stage of [`estimate_poses`]: colour branch with the gather, geometry +
/// fusion + MMCL, heads with the pooled hypothesis.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub colour: Duration,
    pub geometry: Duration,
    pub heads: Duration,
}

/// What [`estimate_poses`] returns: the pose of each batch element.
#[derive(Debug)]
pub struct Estimation {
    /// R(q_i*/‖q_i*‖) and p_i* + t_i* at one vote (the pooled pose at more), [B, 3, 3] and
    /// [B, 3].
    pub pose: BatchPose,
    /// c_i*, [B].
    pub confidence: Tensor,
    /// i*, the winning point's index, int64 [B].
    pub best: Tensor,
    /// The gathered colour embedding, detached, [B, E, N] (the refiner's input).
    pub emb: Tensor,
}

impl Estimation {
    /// Concatenates the estimations of consecutive slices of one batch.
    fn cat(parts: &[Estimation]) -> Self {
        let all = |f: &dyn Fn(&Estimation) -> &Tensor| {
            Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0)
        };
        Self {
            pose: BatchPose {
                rot: all(&|e| &e.pose.rot),
                trans: all(&|e| &e.pose.trans),
            },
            confidence: all(&|e| &e.confidence),
            best: all(&|e| &e.best),
            emb: all(&|e| &e.emb),
        }
    }
}

/// The estimator's pose per batch element without the per-point rotation and translation
/// hypotheses nobody reads. Same inputs as [`PoseNet::forward`] (eval mode): `img`
/// [B, 3, H, W], `points_cam` [B, N, 3], `choose` [B, 1, N], `obj` [B]; adds the wall time
/// of each stage to `times` (host clock: on a CUDA device the stages run asynchronously, so
/// only the total is meaningful there).
///
/// `votes` = 1 is the reference's single best hypothesis and equals
/// `forward(..).best_pose(..)` with the best confidence. With `votes` = k > 1 the k most
/// confident hypotheses are averaged with their confidences as weights: the translations
/// p_i + t_i, and the unit quaternions after flipping each into the best one's hemisphere
/// (q and −q are one rotation). The confidence head runs on every point, the rotation and
/// translation heads on those k points only.
pub fn estimate_poses(
    net: &PoseNet,
    img: &Tensor,
    points_cam: &Tensor,
    choose: &Tensor,
    obj: &Tensor,
    votes: i64,
    times: &mut StageTimes,
) -> Result<Estimation> {
    let dims = net.check_inputs(img, points_cam, choose, obj)?;
    let (b, n) = (dims.batch, dims.points);
    if votes < 1 {
        return Err(NetError::Input {
            what: "votes".into(),
            reason: format!("must be at least 1, got {votes}"),
        });
    }
    if b > INFERENCE_MICRO_BATCH {
        let parts = micro_batches(b)
            .map(|(start, len)| {
                let cut = |t: &Tensor| t.narrow(0, start, len);
                let (i, p, c, o) = (cut(img), cut(points_cam), cut(choose), cut(obj));
                estimate_poses(net, &i, &p, &c, &o, votes, times)
            })
            .collect::<Result<Vec<_>>>()?;
        return Ok(Estimation::cat(&parts));
    }
    let t0 = Instant::now();
    let emb = net.colour_at(img, choose, false); // [B, E, N]
    let t1 = Instant::now();
    let (local, global) = net.fuse(points_cam, &emb); // [B, L, N], [B, G2, 1]
    let t2 = Instant::now();
    times.colour += t1 - t0;
    times.geometry += t2 - t1;
    let conf = net.confidence(&local, &global, obj).squeeze_dim(2); // [B, N]
    let k = votes.min(n);
    let (top_c, top_i) = conf.topk(k, 1, true, true); // [B, k], most confident first
    let best = top_i.select(1, 0); // [B]
    let confidence = top_c.select(1, 0); // [B]
    let cl = local.size()[1];
    let at_top = local.gather(2, &top_i.view([b, 1, k]).expand([b, cl, k], false), false); // [B, L, k]
    let (r, t) = net.pose_heads(&at_top, &global, obj); // [B, k, 4], [B, k, 3]
    let p = points_cam.gather(
        1,
        &top_i.view([b, k, 1]).expand([b, k, POINT_DIM], false),
        false,
    ); // [B, k, 3]
    // Confidence weights; quaternions unit and flipped into the best one's hemisphere.
    // At k = 1 this is the best hypothesis itself.
    let w = (&top_c / top_c.sum_dim_intlist(1, true, None::<Kind>)).unsqueeze(2); // [B, k, 1]
    let q = &r / r.norm_scalaropt_dim(2, [2i64].as_slice(), true); // [B, k, 4]
    let side = (&q * q.narrow(1, 0, 1))
        .sum_dim_intlist(2, true, None::<Kind>)
        .ge(0.0);
    let sign = side.to_kind(q.kind()) * 2.0 - 1.0; // [B, k, 1]
    let pose = BatchPose {
        rot: quaternion_to_matrix(&(q * sign * &w).sum_dim_intlist(1, false, None::<Kind>)),
        trans: ((p + t) * &w).sum_dim_intlist(1, false, None::<Kind>),
    };
    times.heads += t2.elapsed();
    Ok(Estimation {
        pose,
        confidence,
        best,
        emb: emb.detach(),
    })
}

/// `iterations` refiner steps ([`PoseRefineNet::refine`]) from `pose` ([B, 3, 3], [B, 3])
/// on `points_cam` [B, N, 3] with the estimator's `emb` [B, E, N], batches larger than
/// [`INFERENCE_MICRO_BATCH`] in slices (exact either way).
pub fn refine_poses(
    refiner: &PoseRefineNet,
    pose: BatchPose,
    points_cam: &Tensor,
    emb: &Tensor,
    obj: &Tensor,
    iterations: usize,
) -> Result<BatchPose> {
    let b = points_cam.size()[0];
    if b <= INFERENCE_MICRO_BATCH {
        return refiner.refine(pose, points_cam, emb, obj, iterations);
    }
    let parts = micro_batches(b)
        .map(|(start, len)| {
            let cut = |t: &Tensor| t.narrow(0, start, len);
            let p = BatchPose {
                rot: cut(&pose.rot),
                trans: cut(&pose.trans),
            };
            refiner.refine(p, &cut(points_cam), &cut(emb), &cut(obj), iterations)
        })
        .collect::<Result<Vec<_>>>()?;
    let cat = |f: &dyn Fn(&BatchPose) -> &Tensor| {
        Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0)
    };
    Ok(BatchPose {
        rot: cat(&|p| &p.rot),
        trans: cat(&|p| &p.trans),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::posenet::tests::inputs;
    use crate::model::{Fusion, ModelConfig};
    use tch::{Device, nn};

    #[test]
    fn estimate_equals_the_best_hypothesis_of_the_full_forward() {
        let cfg = ModelConfig::small().with_fusion(Fusion::V2);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &cfg).unwrap();
        // λ ≠ 0, so the MMCL path is exercised too.
        tch::no_grad(|| {
            for (k, v) in vs.variables() {
                if k.contains("lambda") {
                    let _ = v.shallow_clone().fill_(0.7);
                }
            }
        });
        // B = 6 > INFERENCE_MICRO_BATCH: the sliced path is the one checked.
        let (img, points, choose, obj) = inputs(6, 50);
        let obj = obj.remainder(cfg.num_objects);
        let (full, fast) = tch::no_grad(|| {
            let full = net.forward(&img, &points, &choose, &obj, false).unwrap();
            (
                full,
                estimate_poses(
                    &net,
                    &img,
                    &points,
                    &choose,
                    &obj,
                    1,
                    &mut StageTimes::default(),
                )
                .unwrap(),
            )
        });
        let want = full.best_pose(&points);
        assert!(fast.pose.rot.allclose(&want.rot, 1e-5, 1e-6, false));
        assert!(fast.pose.trans.allclose(&want.trans, 1e-5, 1e-6, false));
        let best_c = full.pred_c.squeeze_dim(2).amax([1i64].as_slice(), false);
        assert!(fast.confidence.allclose(&best_c, 1e-6, 1e-7, false));
        assert!(
            fast.best
                .equal(&full.pred_c.squeeze_dim(2).argmax(1, false))
        );
        assert!(fast.emb.allclose(&full.emb, 1e-6, 1e-7, false));
        // The refiner's sliced steps equal its unsliced formula.
        let rvs = nn::VarStore::new(Device::Cpu);
        let refiner = PoseRefineNet::new(&rvs.root(), &cfg).unwrap();
        tch::no_grad(|| {
            let stepped = refine_poses(
                &refiner,
                fast.pose.shallow_clone(),
                &points,
                &fast.emb,
                &obj,
                1,
            )
            .unwrap();
            let delta = refiner
                .forward(&fast.pose.to_local(&points), &fast.emb, &obj)
                .unwrap();
            let direct = fast.pose.compose(&delta);
            assert!(stepped.rot.allclose(&direct.rot, 1e-5, 1e-6, false));
            assert!(stepped.trans.allclose(&direct.trans, 1e-5, 1e-6, false));
        });
    }

    /// The pooled pose, recomputed on the host from the full forward's per-point outputs.
    #[test]
    fn votes_average_the_most_confident_hypotheses_weighted_by_confidence() {
        let cfg = ModelConfig::small();
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &cfg).unwrap();
        let (img, points, choose, obj) = inputs(2, 40);
        let host = |t: &Tensor| Vec::<f32>::try_from(t.contiguous().view([-1])).unwrap();
        let (full, one, pooled) = tch::no_grad(|| {
            let full = net.forward(&img, &points, &choose, &obj, false).unwrap();
            let e = |k| {
                estimate_poses(
                    &net,
                    &img,
                    &points,
                    &choose,
                    &obj,
                    k,
                    &mut StageTimes::default(),
                )
                .unwrap()
            };
            (full, e(1), e(7))
        });
        assert!(
            one.pose
                .trans
                .allclose(&full.best_pose(&points).trans, 1e-5, 1e-6, false)
        );
        let (c, r, t, p) = (
            host(&full.pred_c),
            host(&full.pred_r),
            host(&full.pred_t),
            host(&points),
        );
        let got_t = host(&pooled.pose.trans);
        let got_r = host(&pooled.pose.rot);
        for bi in 0..2 {
            let mut idx: Vec<usize> = (0..40).collect();
            idx.sort_by(|&a, &b| c[bi * 40 + b].total_cmp(&c[bi * 40 + a]));
            let top = &idx[..7];
            let wsum: f32 = top.iter().map(|&i| c[bi * 40 + i]).sum();
            let unit = |i: usize| {
                let q = &r[(bi * 40 + i) * 4..(bi * 40 + i) * 4 + 4];
                let n = q.iter().map(|x| x * x).sum::<f32>().sqrt();
                [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
            };
            let q0 = unit(top[0]);
            let (mut tm, mut qm) = ([0f32; 3], [0f32; 4]);
            for &i in top {
                let w = c[bi * 40 + i] / wsum;
                for k in 0..3 {
                    tm[k] += w * (p[(bi * 40 + i) * 3 + k] + t[(bi * 40 + i) * 3 + k]);
                }
                let q = unit(i);
                let side = if q.iter().zip(&q0).map(|(a, b)| a * b).sum::<f32>() >= 0.0 {
                    1.0
                } else {
                    -1.0
                };
                for k in 0..4 {
                    qm[k] += w * side * q[k];
                }
            }
            for k in 0..3 {
                assert!((got_t[bi * 3 + k] - tm[k]).abs() < 1e-5, "{bi} {k}");
            }
            let want_r = host(&quaternion_to_matrix(&Tensor::from_slice(&qm).view([1, 4])));
            for k in 0..9 {
                assert!((got_r[bi * 9 + k] - want_r[k]).abs() < 1e-5, "{bi} {k}");
            }
            // The pooled estimate keeps the best hypothesis's index and confidence.
            assert_eq!(host(&pooled.best.to_kind(Kind::Float))[bi] as usize, top[0]);
        }
        let zero = estimate_poses(
            &net,
            &img,
            &points,
            &choose,
            &obj,
            0,
            &mut StageTimes::default(),
        );
        assert!(zero.unwrap_err().to_string().contains("votes"));
    }
}
