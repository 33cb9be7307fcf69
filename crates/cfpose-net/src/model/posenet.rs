//! The estimator (`reference_spec.md` §3–§5, §7; paper Section III, MMCL in III-B/C): the
//! colour gather (§3), dense fusion with optional MMCL (`PoseNetFeat`, §4 and §16), per-point
//! heads with per-object selection (§5) and the best-confidence hypothesis (§7).
//!
//! Run it through inference ([`crate::infer::Estimator`], or [`crate::infer::estimate_poses`]
//! on stacked tensors, which adds micro-batching, stage timings and hypothesis pooling) or
//! training (`crate::train`); `cargo test -p cfpose-net --lib model::posenet` checks it and
//! `cargo bench -p cfpose-net --bench forward` times it.
//!
//! Shapes: B batch, N points, H×W crop, E = `cfg.widths.emb`, [P1, P2] = `cfg.widths.point`,
//! [G1, G2] = `cfg.widths.global`, L = 2·(P1 + P2) per-point channels, F = L + G2
//! ([`PoseNetFeat::out_dim`]), [H1, H2, H3] = `cfg.widths.head`, O = `cfg.num_objects`. At
//! paper widths E = 32, L = 384, G2 = 1024 and F = 1408.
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

/// Output channels per object of the confidence head.
const CONF_DIM: i64 = 1;
/// The crop's sides must be multiples of this (the colour branch's downsampling).
const CROP_MULTIPLE: i64 = 8;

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

    /// F, the channels of the output: L + G2 = 2·P1 + 2·P2 + G2 (1408 at paper widths).
    pub fn out_dim(cfg: &ModelConfig) -> i64 {
        let w = &cfg.widths;
        2 * w.point[0] + 2 * w.point[1] + w.global[1]
    }

    /// Points x [B, 3, N], colour emb [B, E, N] → [B, F, N].
    pub fn forward(&self, x: &Tensor, emb: &Tensor) -> Tensor {
        let n = x.size()[2];
        let (local, global) = self.forward_parts(x, emb);
        Tensor::cat(&[local, global.repeat([1, 1, n])], 1) // [B, F, N]
    }

    /// The two parts of [`Self::forward`]'s output before the global feature is repeated
    /// over the points: per-point [pointfeat_1, pointfeat_2] [B, L, N] and the global
    /// feature [B, G2, 1].
    pub fn forward_parts(&self, x: &Tensor, emb: &Tensor) -> (Tensor, Tensor) {
        let (pointfeat_1, pointfeat_2) = self.convs.forward(x, emb);
        let h = pointfeat_2
            .apply(&self.conv5)
            .relu()
            .apply(&self.conv6)
            .relu(); // [B, G2, N]
        let global = h.mean_dim([2i64].as_slice(), true, Kind::Float); // [B, G2, 1]
        (Tensor::cat(&[pointfeat_1, pointfeat_2], 1), global) // [B, L, N]
    }
}

/// One head branch (§5): three 1×1 convs with ReLU and a linear 1×1 output, O·k channels
/// (`conv{1-4}_{suffix}`).
#[derive(Debug)]
struct Head {
    layers: [nn::Conv1D; 4],
}

impl Head {
    /// The head `conv{1-4}_{suffix}` with k outputs per object.
    fn new(vs: &nn::Path, cfg: &ModelConfig, suffix: &str, k: i64) -> Self {
        let [h1, h2, h3] = cfg.widths.head;
        let conv = |i: usize, a: i64, b: i64| conv1x1(&(vs / format!("conv{i}_{suffix}")), a, b);
        Self {
            layers: [
                conv(1, PoseNetFeat::out_dim(cfg), h1),
                conv(2, h1, h2),
                conv(3, h2, h3),
                conv(4, h3, cfg.num_objects * k),
            ],
        }
    }

    /// [B, F, N] → [B, O·k, N].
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

    /// [`Self::forward`] of `cat([local, global repeated over M])` without building it:
    /// per-point `local` [B, L, M] and `global` [B, G2, 1] → [B, O·k, M].
    ///
    /// The first layer's weight splits into its per-point and global columns; the global
    /// part is one matrix-vector product per sample, broadcast over the points. At paper
    /// widths this does 384 of the first layer's 1408 input channels per point (a 3.7×
    /// smaller first layer, the heads' largest), with the same gradients.
    fn forward_split(&self, local: &Tensor, global: &Tensor) -> Tensor {
        let [l1, l2, l3, l4] = &self.layers;
        let cl = local.size()[1];
        let w = l1.ws.squeeze_dim(2); // [H1, L + G2]
        let g = w.narrow(1, cl, w.size()[1] - cl).matmul(global); // [B, H1, 1]
        let mut x = w.narrow(1, 0, cl).matmul(local) + g; // [B, H1, M]
        if let Some(bias) = &l1.bs {
            x += bias.view([1, -1, 1]); // [1, H1, 1]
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
    /// The gathered colour embedding, detached (the refiner reuses it), [B, E, N].
    pub emb: Tensor,
}

impl PoseNetOutput {
    /// The best-confidence hypothesis per batch element (§7): R(q_i*/‖q_i*‖) and
    /// t = p_i* + t_i*, with `points_cam` the input points [B, N, 3].
    pub fn best_pose(&self, points_cam: &Tensor) -> BatchPose {
        let b = self.pred_c.size()[0];
        let best = self.pred_c.squeeze_dim(2).argmax(1, false); // [B]
        let pick = |t: &Tensor, k: i64| {
            let index = best.view([b, 1, 1]).expand([b, 1, k], false); // [B, 1, k]
            t.gather(1, &index, false).squeeze_dim(1) // [B, k]
        };
        let q = pick(&self.pred_r, QUAT_DIM);
        let trans = pick(points_cam, POINT_DIM) + pick(&self.pred_t, TRANS_DIM);
        BatchPose {
            rot: quaternion_to_matrix(&q),
            trans,
        }
    }
}

/// The sizes of a checked input batch ([`PoseNet::check_inputs`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputDims {
    /// B, the batch size.
    pub batch: i64,
    /// N, the points per sample.
    pub points: i64,
    /// H·W, the pixels of each crop.
    pub pixels: i64,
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
        Ok(Self {
            cnn: PspNet::new(&(vs / "cnn" / "model" / "module"), cfg),
            feat: PoseNetFeat::new(&(vs / "feat"), cfg),
            head_r: Head::new(vs, cfg, "r", QUAT_DIM),
            head_t: Head::new(vs, cfg, "t", TRANS_DIM),
            head_c: Head::new(vs, cfg, "c", CONF_DIM),
            num_obj: cfg.num_objects,
            centre_points: cfg.centre_points,
            geometry_scale: cfg.geometry_scale,
        })
    }

    /// Inputs: normalised crop `img` [B, 3, H, W] (H, W multiples of 8), `points_cam` [B, N, 3]
    /// (metres, camera frame), `choose` [B, 1, N] (int64 row-major indices into the crop),
    /// `obj` [B] (int64 0-based class indices). `train` enables dropout.
    ///
    /// Output: per-point `pred_r` [B, N, 4], `pred_t` [B, N, 3], `pred_c` [B, N, 1] and the
    /// colour embedding `emb` [B, E, N] (see [`PoseNetOutput`]).
    pub fn forward(
        &self,
        img: &Tensor,
        points_cam: &Tensor,
        choose: &Tensor,
        obj: &Tensor,
        train: bool,
    ) -> Result<PoseNetOutput> {
        self.check_inputs(img, points_cam, choose, obj)?;
        let emb = self.colour_at(img, choose, train); // [B, E, N]
        let (local, global) = self.fuse(points_cam, &emb); // [B, L, N], [B, G2, 1]
        let (pred_r, pred_t) = self.pose_heads(&local, &global, obj); // [B, N, 4], [B, N, 3]
        Ok(PoseNetOutput {
            pred_r,
            pred_t,
            pred_c: self.confidence(&local, &global, obj),
            emb: emb.detach(),
        })
    }

    /// The colour branch alone: crop [B, 3, H, W] → [B, E, H, W].
    pub fn colour_map(&self, img: &Tensor, train: bool) -> Tensor {
        self.cnn.forward(img, train)
    }

    /// The colour embedding at the chosen pixels: crop [B, 3, H, W], `choose` [B, 1, N] →
    /// [B, E, N] (what [`Self::forward`] feeds the fusion).
    pub fn colour_at(&self, img: &Tensor, choose: &Tensor, train: bool) -> Tensor {
        self.cnn.forward_chosen(img, choose, train)
    }

    /// The geometry branch and the fusion (§4): `points_cam` [B, N, 3] and the colour
    /// embedding `emb` [B, E, N] → (per-point features [B, L, N], global feature [B, G2, 1]),
    /// the two parts of the heads' input.
    pub fn fuse(&self, points_cam: &Tensor, emb: &Tensor) -> (Tensor, Tensor) {
        let x = self.geometry_input(points_cam); // [B, 3, N]
        self.feat.forward_parts(&x, emb)
    }

    /// The confidence head on per-point features `local` [B, L, M] with `global` [B, G2, 1]
    /// → each element's object's confidences in (0, 1), [B, M, 1].
    pub fn confidence(&self, local: &Tensor, global: &Tensor, obj: &Tensor) -> Tensor {
        let cx = self.head_c.forward_split(local, global).sigmoid(); // [B, O, M]
        select_object(&cx, obj, self.num_obj, CONF_DIM).transpose(1, 2) // [B, M, 1]
    }

    /// The rotation and translation heads on per-point features `local` [B, L, M] with
    /// `global` [B, G2, 1] → each element's object's quaternions [B, M, 4] and translation
    /// offsets [B, M, 3].
    pub fn pose_heads(&self, local: &Tensor, global: &Tensor, obj: &Tensor) -> (Tensor, Tensor) {
        let rx = self.head_r.forward_split(local, global); // [B, O·4, M]
        let tx = self.head_t.forward_split(local, global); // [B, O·3, M]
        (
            select_object(&rx, obj, self.num_obj, QUAT_DIM).transpose(1, 2), // [B, M, 4]
            select_object(&tx, obj, self.num_obj, TRANS_DIM).transpose(1, 2), // [B, M, 3]
        )
    }

    /// The geometry branch's input [B, 3, N]: the points [B, N, 3], minus their mean when the
    /// config centres them, times the config's geometry scale.
    fn geometry_input(&self, points_cam: &Tensor) -> Tensor {
        let x = if self.centre_points {
            points_cam - points_cam.mean_dim(Some(&[1i64][..]), true, points_cam.kind())
        } else {
            points_cam.shallow_clone()
        };
        (x * self.geometry_scale).transpose(1, 2) // [B, 3, N]
    }

    /// Checks the shapes, kinds and index ranges of [`Self::forward`]'s inputs and returns
    /// their sizes.
    pub fn check_inputs(
        &self,
        img: &Tensor,
        points: &Tensor,
        choose: &Tensor,
        obj: &Tensor,
    ) -> Result<InputDims> {
        let bad = |what: &str, reason: String| NetError::Input {
            what: what.into(),
            reason,
        };
        let is = img.size();
        if is.len() != 4 || is[1] != 3 || is[2] % CROP_MULTIPLE != 0 || is[3] % CROP_MULTIPLE != 0 {
            return Err(bad(
                "img",
                format!("expected [B, 3, H, W] with H, W multiples of {CROP_MULTIPLE}, got {is:?}"),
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
        Ok(InputDims {
            batch: b,
            points: n,
            pixels: hw,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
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
