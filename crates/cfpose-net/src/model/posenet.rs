//! The estimator: colour gather (`reference_spec.md` §3), dense fusion with optional MMCL
//! (`PoseNetFeat`, §4 and §16), per-point heads with per-object selection (§5) and the
//! best-confidence hypothesis (§7).
//!
//! Batching: the reference uses only batch element 0. Here every element b uses its own object
//! index `obj[b]`, so B > 1 runs B independent samples whose crops share one size (the batch
//! builder resizes or buckets crops to a common H×W); at B = 1 this is exactly the reference.
//!
//! Variables sit at the root of the estimator's `VarStore`: `cnn.model.module.*` (PSPNet),
//! `feat.{conv1,conv2,e_conv1,e_conv2,conv5,conv6}.*`, `feat.mmcl{1,2}.*` (only when the fusion
//! is not DenseFusion) and `conv{1-4}_{r,t,c}.*`.

use tch::{Kind, Tensor, nn};

use super::config::ModelConfig;
use super::layers::{PointColorConvs, conv1x1, select_object};
use super::pose::{BatchPose, POINT_DIM, QUAT_DIM, TRANS_DIM, quaternion_to_matrix};
use super::pspnet::PspNet;
use crate::{NetError, Result};

/// Dense fusion feature (§4): per-point features at two depths plus a global average feature.
#[derive(Debug)]
pub struct PoseNetFeat {
    convs: PointColorConvs,
    conv5: nn::Conv1D,
    conv6: nn::Conv1D,
}

impl PoseNetFeat {
    pub fn new(vs: &nn::Path, cfg: &ModelConfig) -> Self {
        let [_, p2] = cfg.widths.point;
        let [g1, g2] = cfg.widths.global;
        Self {
            convs: PointColorConvs::new(vs, cfg, true),
            conv5: conv1x1(&(vs / "conv5"), 2 * p2, g1),
            conv6: conv1x1(&(vs / "conv6"), g1, g2),
        }
    }

    /// Channels of the output: 2·p1 + 2·p2 + global (1408 at paper widths).
    pub fn out_dim(cfg: &ModelConfig) -> i64 {
        let w = &cfg.widths;
        2 * w.point[0] + 2 * w.point[1] + w.global[1]
    }

    /// Points x [B, 3, N], colour emb [B, emb, N] → [B, 1408, N].
    pub fn forward(&self, x: &Tensor, emb: &Tensor) -> Tensor {
        let n = x.size()[2];
        let (local, global) = self.forward_parts(x, emb);
        Tensor::cat(&[local, global.repeat([1, 1, n])], 1) // [B, 1408, N]
    }

    /// The two parts of [`Self::forward`]'s output before the global feature is repeated
    /// over the points: (per-point [pointfeat_1, pointfeat_2] [B, 384, N], global
    /// [B, 1024, 1]).
    pub fn forward_parts(&self, x: &Tensor, emb: &Tensor) -> (Tensor, Tensor) {
        let (pointfeat_1, pointfeat_2) = self.convs.forward(x, emb);
        let h = pointfeat_2
            .apply(&self.conv5)
            .relu()
            .apply(&self.conv6)
            .relu(); // [B, 1024, N]
        let global = h.mean_dim([2i64].as_slice(), true, Kind::Float); // [B, 1024, 1]
        (Tensor::cat(&[pointfeat_1, pointfeat_2], 1), global) // [B, 384, N]
    }
}

/// One head branch: three 1×1 convs with ReLU and a linear 1×1 output, num_obj·k channels.
#[derive(Debug)]
struct Head {
    layers: [nn::Conv1D; 4],
}

impl Head {
    fn new(vs: &nn::Path, suffix: &str, in_dim: i64, widths: [i64; 3], out_dim: i64) -> Self {
        let [h1, h2, h3] = widths;
        let conv = |i: usize, a: i64, b: i64| conv1x1(&(vs / format!("conv{i}_{suffix}")), a, b);
        Self {
            layers: [
                conv(1, in_dim, h1),
                conv(2, h1, h2),
                conv(3, h2, h3),
                conv(4, h3, out_dim),
            ],
        }
    }

    /// [B, 1408, N] → [B, num_obj·k, N].
    #[cfg(test)]
    fn forward(&self, x: &Tensor) -> Tensor {
        let [l1, l2, l3, l4] = &self.layers;
        x.apply(l1)
            .relu()
            .apply(l2)
            .relu()
            .apply(l3)
            .relu()
            .apply(l4)
    }

    /// [`Self::forward`] of `cat([local, global repeated over N])` without building it:
    /// per-point `local` [B, Cl, N] and `global` [B, G, 1] → [B, num_obj·k, N].
    ///
    /// The first layer's weight splits into its per-point and global columns; the global
    /// part is one matrix-vector product per sample, broadcast over the points. At paper
    /// widths this does 384 of the first layer's 1408 input channels per point (a 3.7×
    /// smaller first layer, the heads' largest), with the same gradients.
    fn forward_split(&self, local: &Tensor, global: &Tensor) -> Tensor {
        let [l1, l2, l3, l4] = &self.layers;
        let cl = local.size()[1];
        let w = l1.ws.squeeze_dim(2); // [h1, Cl + G]
        let g = w.narrow(1, cl, w.size()[1] - cl).matmul(global); // [B, h1, 1]
        let mut x = w.narrow(1, 0, cl).matmul(local) + g; // [B, h1, N]
        if let Some(bias) = &l1.bs {
            x += bias.view([1, -1, 1]);
        }
        x.relu().apply(l2).relu().apply(l3).relu().apply(l4)
    }
}

/// Per-point predictions of the estimator for each batch element's object.
#[derive(Debug)]
pub struct PoseNetOutput {
    /// Unnormalised quaternions (w, x, y, z), [B, N, 4].
    pub pred_r: Tensor,
    /// Translation offsets from each input point, metres, [B, N, 3].
    pub pred_t: Tensor,
    /// Confidences in (0, 1), [B, N, 1].
    pub pred_c: Tensor,
    /// The gathered colour embedding, detached (the refiner reuses it), [B, 32, N].
    pub emb: Tensor,
}

impl PoseNetOutput {
    /// The best-confidence hypothesis per batch element (§7): R(q_i*/‖q_i*‖) and
    /// t = p_i* + t_i*, with `points_cam` the input points [B, N, 3].
    pub fn best_pose(&self, points_cam: &Tensor) -> BatchPose {
        let b = self.pred_c.size()[0];
        let best = self.pred_c.squeeze_dim(2).argmax(1, false); // [B]
        let pick = |t: &Tensor, k: i64| {
            t.gather(1, &best.view([b, 1, 1]).expand([b, 1, k], false), false)
                .squeeze_dim(1) // [B, k]
        };
        let q = pick(&self.pred_r, QUAT_DIM);
        let trans = pick(points_cam, POINT_DIM) + pick(&self.pred_t, TRANS_DIM);
        BatchPose {
            rot: quaternion_to_matrix(&q),
            trans,
        }
    }
}

/// Wall time per stage of [`PoseNet::estimate_timed`]: colour branch with the gather,
/// geometry + fusion + MMCL, heads with the best hypothesis.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub colour: std::time::Duration,
    pub geometry: std::time::Duration,
    pub heads: std::time::Duration,
}

/// What [`PoseNet::estimate`] returns: the best hypothesis of each batch element.
#[derive(Debug)]
pub struct Estimation {
    /// R(q_i*/‖q_i*‖) and p_i* + t_i*, [B, 3, 3] and [B, 3].
    pub pose: BatchPose,
    /// c_i*, [B].
    pub confidence: Tensor,
    /// i*, the winning point's index, int64 [B].
    pub best: Tensor,
    /// The gathered colour embedding, detached, [B, 32, N] (the refiner's input).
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

/// The estimator network (`PoseNet(num_points, num_obj)` of the reference, plus MMCL).
#[derive(Debug)]
pub struct PoseNet {
    cnn: PspNet,
    feat: PoseNetFeat,
    head_r: Head,
    head_t: Head,
    head_c: Head,
    num_obj: i64,
    centre_points: bool,
    geometry_scale: f64,
}

impl PoseNet {
    /// Builds at `vs` (the root of the estimator's `VarStore`).
    pub fn new(vs: &nn::Path, cfg: &ModelConfig) -> Result<Self> {
        cfg.validate()?;
        let in_dim = PoseNetFeat::out_dim(cfg);
        let (h, k) = (cfg.widths.head, cfg.num_objects);
        Ok(Self {
            cnn: PspNet::new(&(vs / "cnn" / "model" / "module"), cfg),
            feat: PoseNetFeat::new(&(vs / "feat"), cfg),
            head_r: Head::new(vs, "r", in_dim, h, k * QUAT_DIM),
            head_t: Head::new(vs, "t", in_dim, h, k * TRANS_DIM),
            head_c: Head::new(vs, "c", in_dim, h, k),
            num_obj: k,
            centre_points: cfg.centre_points,
            geometry_scale: cfg.geometry_scale,
        })
    }

    /// The geometry branch's input [B, 3, N]: the points, minus their mean when the config
    /// centres them, times the config's geometry scale.
    fn geometry_input(&self, points_cam: &Tensor) -> Tensor {
        let x = if self.centre_points {
            points_cam - points_cam.mean_dim(Some(&[1i64][..]), true, points_cam.kind())
        } else {
            points_cam.shallow_clone()
        };
        (x * self.geometry_scale).transpose(1, 2)
    }

    /// The colour branch alone: crop [B, 3, H, W] → [B, 32, H, W].
    pub fn colour_map(&self, img: &Tensor, train: bool) -> Tensor {
        self.cnn.forward(img, train)
    }

    /// The colour embedding at the chosen pixels: crop [B, 3, H, W], `choose` [B, 1, N] →
    /// [B, 32, N] (what [`Self::forward`] feeds the fusion).
    pub fn colour_at(&self, img: &Tensor, choose: &Tensor, train: bool) -> Tensor {
        self.cnn.forward_chosen(img, choose, train)
    }

    /// Inputs: normalised crop `img` [B, 3, H, W] (H, W multiples of 8), `points_cam` [B, N, 3]
    /// (metres, camera frame), `choose` [B, 1, N] (int64 row-major indices into the crop),
    /// `obj` [B] (int64 0-based class indices). `train` enables dropout.
    pub fn forward(
        &self,
        img: &Tensor,
        points_cam: &Tensor,
        choose: &Tensor,
        obj: &Tensor,
        train: bool,
    ) -> Result<PoseNetOutput> {
        self.check_inputs(img, points_cam, choose, obj)?;
        let emb = self.cnn.forward_chosen(img, choose, train); // [B, 32, N]
        let x = self.geometry_input(points_cam); // [B, 3, N]
        let (local, global) = self.feat.forward_parts(&x, &emb); // [B, 384, N], [B, 1024, 1]
        let rx = self.head_r.forward_split(&local, &global); // [B, num_obj·4, N]
        let tx = self.head_t.forward_split(&local, &global); // [B, num_obj·3, N]
        let cx = self.head_c.forward_split(&local, &global).sigmoid(); // [B, num_obj, N]
        Ok(PoseNetOutput {
            pred_r: select_object(&rx, obj, self.num_obj, QUAT_DIM).transpose(1, 2),
            pred_t: select_object(&tx, obj, self.num_obj, TRANS_DIM).transpose(1, 2),
            pred_c: select_object(&cx, obj, self.num_obj, 1).transpose(1, 2),
            emb: emb.detach(),
        })
    }

    /// Inference: the best-confidence pose per batch element without the per-point rotation
    /// and translation hypotheses nobody reads. Same inputs as [`Self::forward`] (eval mode);
    /// equals `forward(..).best_pose(..)` and the best confidence.
    ///
    /// The confidence head runs on every point; the rotation and translation heads run on the
    /// winning point only (two of the three heads, ~2/3 of the heads' work, are skipped).
    pub fn estimate(
        &self,
        img: &Tensor,
        points_cam: &Tensor,
        choose: &Tensor,
        obj: &Tensor,
    ) -> Result<Estimation> {
        self.estimate_timed(img, points_cam, choose, obj, 1, &mut StageTimes::default())
    }

    /// [`Self::estimate`] with `votes` hypotheses pooled, adding the wall time of each stage
    /// to `times` (host clock: on a CUDA device the stages run asynchronously, so only the
    /// total is meaningful there).
    ///
    /// `votes` = 1 is the reference's single best hypothesis. With `votes` = k > 1 the k most
    /// confident hypotheses are averaged with their confidences as weights: the translations
    /// p_i + t_i, and the unit quaternions after flipping each into the best one's
    /// hemisphere (q and −q are one rotation). The heads run on those k points only.
    pub fn estimate_timed(
        &self,
        img: &Tensor,
        points_cam: &Tensor,
        choose: &Tensor,
        obj: &Tensor,
        votes: i64,
        times: &mut StageTimes,
    ) -> Result<Estimation> {
        let (b, n, _) = self.check_inputs(img, points_cam, choose, obj)?;
        if votes < 1 {
            return Err(NetError::Input {
                what: "votes".into(),
                reason: format!("must be at least 1, got {votes}"),
            });
        }
        if b > crate::infer::INFERENCE_MICRO_BATCH {
            let parts = crate::infer::micro_batches(b)
                .map(|(start, len)| {
                    let cut = |t: &Tensor| t.narrow(0, start, len);
                    let (i, p, c, o) = (cut(img), cut(points_cam), cut(choose), cut(obj));
                    self.estimate_timed(&i, &p, &c, &o, votes, times)
                })
                .collect::<Result<Vec<_>>>()?;
            return Ok(Estimation::cat(&parts));
        }
        let t0 = std::time::Instant::now();
        let emb = self.cnn.forward_chosen(img, choose, false); // [B, 32, N]
        let t1 = std::time::Instant::now();
        let x = self.geometry_input(points_cam); // [B, 3, N]
        let (local, global) = self.feat.forward_parts(&x, &emb);
        let t2 = std::time::Instant::now();
        times.colour += t1 - t0;
        times.geometry += t2 - t1;
        let cx = self.head_c.forward_split(&local, &global).sigmoid(); // [B, num_obj, N]
        let conf = select_object(&cx, obj, self.num_obj, 1).transpose(1, 2).squeeze_dim(2); // [B, N]
        let k = votes.min(n);
        let (top_c, top_i) = conf.topk(k, 1, true, true); // [B, k], most confident first
        let best = top_i.select(1, 0); // [B]
        let confidence = top_c.select(1, 0); // [B]
        let cl = local.size()[1];
        let at_top = local.gather(2, &top_i.view([b, 1, k]).expand([b, cl, k], false), false); // [B, 384, k]
        let r = select_object(
            &self.head_r.forward_split(&at_top, &global),
            obj,
            self.num_obj,
            QUAT_DIM,
        ); // [B, k, 4]
        let t = select_object(
            &self.head_t.forward_split(&at_top, &global),
            obj,
            self.num_obj,
            TRANS_DIM,
        ); // [B, k, 3]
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

    /// Returns (B, N, H·W) after checking shapes, kinds and index ranges.
    fn check_inputs(
        &self,
        img: &Tensor,
        points: &Tensor,
        choose: &Tensor,
        obj: &Tensor,
    ) -> Result<(i64, i64, i64)> {
        let bad = |what: &str, reason: String| NetError::Input {
            what: what.into(),
            reason,
        };
        let is = img.size();
        if is.len() != 4 || is[1] != 3 || is[2] % 8 != 0 || is[3] % 8 != 0 {
            return Err(bad(
                "img",
                format!("expected [B, 3, H, W] with H, W multiples of 8, got {is:?}"),
            ));
        }
        let b = is[0];
        let hw = is[2] * is[3];
        let ps = points.size();
        if ps.len() != 3 || ps[0] != b || ps[2] != POINT_DIM {
            return Err(bad("points", format!("expected [{b}, N, 3], got {ps:?}")));
        }
        let n = ps[1];
        if choose.size() != [b, 1, n] || choose.kind() != Kind::Int64 {
            return Err(bad(
                "choose",
                format!(
                    "expected int64 [{b}, 1, {n}], got {:?} {:?}",
                    choose.kind(),
                    choose.size()
                ),
            ));
        }
        if obj.size() != [b] || obj.kind() != Kind::Int64 {
            return Err(bad(
                "obj",
                format!(
                    "expected int64 [{b}], got {:?} {:?}",
                    obj.kind(),
                    obj.size()
                ),
            ));
        }
        if n == 0 {
            return Err(bad("points", "no points".into()));
        }
        let (lo, hi) = (choose.min().int64_value(&[]), choose.max().int64_value(&[]));
        if lo < 0 || hi >= hw {
            return Err(bad(
                "choose",
                format!("indices in [{lo}, {hi}] outside the crop's {hw} pixels"),
            ));
        }
        let (lo, hi) = (obj.min().int64_value(&[]), obj.max().int64_value(&[]));
        if lo < 0 || hi >= self.num_obj {
            return Err(bad(
                "obj",
                format!("class indices in [{lo}, {hi}], model has {}", self.num_obj),
            ));
        }
        Ok((b, n, hw))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Fusion, count_parameters};
    use tch::Device;

    /// Fixed inputs: B crops of 80×80, N points, ascending choose indices, classes 0, 5, ...
    pub(crate) fn inputs(b: i64, n: i64) -> (Tensor, Tensor, Tensor, Tensor) {
        tch::manual_seed(11);
        let opts = (Kind::Float, Device::Cpu);
        let img = Tensor::randn([b, 3, 80, 80], opts);
        let points =
            Tensor::randn([b, n, 3], opts) * 0.05 + Tensor::from_slice(&[0.0f32, 0.0, 0.8]);
        let choose = (Tensor::arange(n, (Kind::Int64, Device::Cpu)) * 61).remainder(6400);
        let choose = choose.view([1, 1, n]).repeat([b, 1, 1]);
        let obj = Tensor::arange(b, (Kind::Int64, Device::Cpu)) * 5;
        (img, points, choose, obj)
    }

    #[test]
    fn paper_posenet_has_the_spec_parameter_count() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PoseNet::new(&vs.root(), &ModelConfig::paper_ycbv()).unwrap();
        assert_eq!(count_parameters(&vs), 21_449_056);
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PoseNet::new(&vs.root(), &ModelConfig::paper_lm()).unwrap();
        assert_eq!(count_parameters(&vs), 21_440_800);
        let names = vs.variables();
        for key in [
            "cnn.model.module.feats.conv1.weight",
            "feat.e_conv2.bias",
            "conv4_c.weight",
        ] {
            assert!(names.contains_key(key), "missing {key}");
        }
        assert_eq!(names["conv4_r.weight"].size(), [52, 128, 1]);
    }

    #[test]
    fn mmcl_parameters_are_extra_and_named_under_feat() {
        let cfg = ModelConfig::paper_ycbv().with_fusion(Fusion::V3);
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PoseNet::new(&vs.root(), &cfg).unwrap();
        let mmcl: i64 = vs
            .variables()
            .iter()
            .filter(|(k, _)| k.starts_with("feat.mmcl2."))
            .map(|(_, t)| t.numel() as i64)
            .sum();
        // Two stages × two modalities × (Q, K: 128→16; V: 128→128) + 2 λ per stage.
        assert_eq!(mmcl, 2 * 2 * (2 * (128 * 16 + 16) + 128 * 128 + 128) + 4);
        assert_eq!(count_parameters(&vs) - mmcl, 21_449_056);
    }

    #[test]
    fn paper_ycbv_outputs_have_the_reference_shapes_at_b1_and_b2() {
        let cfg = ModelConfig::paper_ycbv();
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &cfg).unwrap();
        let n = 100;
        let (img, points, choose, obj) = inputs(2, n);
        let out = tch::no_grad(|| net.forward(&img, &points, &choose, &obj, false)).unwrap();
        assert_eq!(out.pred_r.size(), [2, n, 4]);
        assert_eq!(out.pred_t.size(), [2, n, 3]);
        assert_eq!(out.pred_c.size(), [2, n, 1]);
        assert_eq!(out.emb.size(), [2, 32, n]);
        assert!(
            out.pred_c.min().double_value(&[]) > 0.0 && out.pred_c.max().double_value(&[]) < 1.0
        );
        // Batch element 1 alone gives what it gave inside the batch (object 5 selected).
        let one = |t: &Tensor| t.narrow(0, 1, 1);
        let single = tch::no_grad(|| {
            net.forward(&one(&img), &one(&points), &one(&choose), &one(&obj), false)
        })
        .unwrap();
        assert_eq!(single.pred_r.size(), [1, n, 4]);
        assert!(single.pred_r.allclose(&one(&out.pred_r), 1e-4, 1e-5, false));
        assert!(single.pred_c.allclose(&one(&out.pred_c), 1e-4, 1e-5, false));
        let pose = single.best_pose(&one(&points));
        assert_eq!(pose.rot.size(), [1, 3, 3]);
        assert_eq!(pose.trans.size(), [1, 3]);
    }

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
            (full, net.estimate(&img, &points, &choose, &obj).unwrap())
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
        // The refiner's sliced step equals its unsliced formula.
        let rvs = nn::VarStore::new(Device::Cpu);
        let refiner = crate::model::PoseRefineNet::new(&rvs.root(), &cfg).unwrap();
        tch::no_grad(|| {
            let stepped = refiner.step(&fast.pose, &points, &fast.emb, &obj).unwrap();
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
                net.estimate_timed(&img, &points, &choose, &obj, k, &mut StageTimes::default())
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
        let zero = net.estimate_timed(&img, &points, &choose, &obj, 0, &mut StageTimes::default());
        assert!(zero.unwrap_err().to_string().contains("votes"));
    }

    /// The geometry scale multiplies the geometry branch's input: scale s on p is scale 1
    /// on s·p (the centred cloud scales with it), with the colour branch unchanged.
    #[test]
    fn geometry_scale_scales_the_geometry_input() {
        let scaled = ModelConfig {
            geometry_scale: 10.0,
            ..ModelConfig::small()
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let a = PoseNet::new(&vs.root(), &scaled).unwrap();
        let mut vs_b = nn::VarStore::new(Device::Cpu);
        let unscaled = ModelConfig {
            geometry_scale: 1.0,
            ..ModelConfig::small()
        };
        let b = PoseNet::new(&vs_b.root(), &unscaled).unwrap();
        vs_b.copy(&vs).unwrap();
        let (img, points, choose, obj) = inputs(2, 30);
        tch::no_grad(|| {
            let oa = a.forward(&img, &points, &choose, &obj, false).unwrap();
            let ob = b
                .forward(&img, &(&points * 10.0), &choose, &obj, false)
                .unwrap();
            assert!(oa.pred_r.allclose(&ob.pred_r, 1e-4, 1e-5, false));
            assert!(oa.pred_c.allclose(&ob.pred_c, 1e-4, 1e-5, false));
            let plain = b.forward(&img, &points, &choose, &obj, false).unwrap();
            assert!(!oa.pred_c.allclose(&plain.pred_c, 1e-4, 1e-5, false));
        });
        for bad in [0.0, -1.0, f64::NAN] {
            let cfg = ModelConfig {
                geometry_scale: bad,
                ..ModelConfig::small()
            };
            let err = cfg.validate().unwrap_err().to_string();
            assert!(err.contains("geometry_scale"), "{err}");
        }
    }

    #[test]
    fn split_heads_equal_the_heads_on_the_concatenated_feature() {
        let cfg = ModelConfig::small();
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &cfg).unwrap();
        let (_, points, _, _) = inputs(2, 30);
        let emb = Tensor::randn([2, cfg.widths.emb, 30], (Kind::Float, Device::Cpu));
        let x = points.transpose(1, 2);
        tch::no_grad(|| {
            let (local, global) = net.feat.forward_parts(&x, &emb);
            let ap_x = net.feat.forward(&x, &emb);
            for head in [&net.head_r, &net.head_t, &net.head_c] {
                let a = head.forward(&ap_x);
                let b = head.forward_split(&local, &global);
                assert!(a.allclose(&b, 1e-5, 1e-6, false));
            }
        });
    }

    #[test]
    fn bad_inputs_are_errors_naming_the_tensor() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &ModelConfig::small()).unwrap();
        let (img, points, choose, obj) = inputs(1, 20);
        let e = net
            .forward(&img, &points, &(&choose + 6400), &obj, false)
            .unwrap_err();
        assert!(e.to_string().contains("choose"), "{e}");
        let e = net
            .forward(&img, &points, &choose, &(&obj + 21), false)
            .unwrap_err();
        assert!(e.to_string().contains("obj"), "{e}");
        let e = net
            .forward(&img, &points.narrow(2, 0, 2), &choose, &obj, false)
            .unwrap_err();
        assert!(e.to_string().contains("points"), "{e}");
    }

    #[test]
    fn every_fusion_at_lambda_zero_equals_densefusion_exactly() {
        let mut base = ModelConfig::small();
        base.mmcl_level = crate::model::MmclLevel::Both;
        let (img, points, choose, obj) = inputs(2, 40);
        let mut df_vs = nn::VarStore::new(Device::Cpu);
        let df = PoseNet::new(&df_vs.root(), &base).unwrap();
        for fusion in Fusion::ALL.into_iter().skip(1) {
            let vs = nn::VarStore::new(Device::Cpu);
            let cf = PoseNet::new(&vs.root(), &base.clone().with_fusion(fusion)).unwrap();
            df_vs.copy(&vs).unwrap();
            let run = |net: &PoseNet| {
                tch::no_grad(|| net.forward(&img, &points, &choose, &obj, false)).unwrap()
            };
            let (a, c) = (run(&df), run(&cf));
            for (x, y) in [
                (&a.pred_r, &c.pred_r),
                (&a.pred_t, &c.pred_t),
                (&a.pred_c, &c.pred_c),
            ] {
                assert!(x.equal(y), "{fusion}");
            }
            assert!(a.emb.equal(&c.emb));
            // Stage 0 is an InterMCM for inter and v2, which carry no λ_PP there.
            let key = if matches!(fusion, Fusion::Inter | Fusion::V2) {
                "feat.mmcl2.0.lambda_cp"
            } else {
                "feat.mmcl2.0.lambda_pp"
            };
            tch::no_grad(|| {
                let _ = vs.variables()[key].shallow_clone().fill_(1.0);
            });
            let c = run(&cf);
            assert!(!a.pred_r.allclose(&c.pred_r, 1e-6, 1e-6, false), "{fusion}");
        }
    }
}
