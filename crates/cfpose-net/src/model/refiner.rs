//! The iterative refiner (`reference_spec.md` §8, DenseFusion's refiner in the paper's
//! Section III): `PoseRefineNetFeat` with its own weights and optional MMCL (§16.2), fully
//! connected Δq/Δt heads, and one refinement step that moves the cloud into the current
//! estimate's frame and right-multiplies the predicted delta.
//!
//! Run it through inference ([`crate::infer::Estimator`], or [`crate::infer::refine_poses`] on
//! stacked tensors, which runs large batches in micro-batches) or training (`crate::train`);
//! `cargo test -p cfpose-net --lib model::refiner` checks it and `cargo bench -p cfpose-net
//! --bench forward` times its steps.
//!
//! Shapes: B batch, N points, E = `cfg.widths.emb`, [P1, P2] = `cfg.widths.point`,
//! [G1, G2] = `cfg.widths.global`, L = 2·(P1 + P2), [R1, R2] = `cfg.widths.refine_head`,
//! O = `cfg.num_objects`. At paper widths E = 32, L = 384 and G2 = 1024.
//!
//! Variables sit at the root of the refiner's `VarStore`: `feat.{conv1,conv2,e_conv1,e_conv2,
//! conv5,conv6}.*`, `feat.mmcl{1,2}.*` (with `refiner_mmcl` and a fusion other than DenseFusion)
//! and `conv{1-3}_{r,t}.*` (Linear layers despite the name).

use tch::{Kind, Tensor, nn};

use super::config::ModelConfig;
use super::layers::{PointColorConvs, conv1x1, linear, select_object};
use super::pose::{BatchPose, POINT_DIM, QUAT_DIM, RefineDelta, TRANS_DIM};
use crate::{NetError, Result};

/// Refinement iterations in training and YCB evaluation (§8.3).
pub const TRAIN_ITERATIONS: usize = 2;
/// Refinement iterations in LineMOD evaluation.
pub const LM_EVAL_ITERATIONS: usize = 4;

/// The refiner's feature net (§8.1): the estimator's first levels (own weights), then
/// conv5/conv6 on [pointfeat_1, pointfeat_2] and an average pool to one global vector.
#[derive(Debug)]
pub struct PoseRefineNetFeat {
    convs: PointColorConvs,
    conv5: nn::Conv1D,
    conv6: nn::Conv1D,
}

impl PoseRefineNetFeat {
    pub fn new(vs: &nn::Path, cfg: &ModelConfig) -> Self {
        let [p1, p2] = cfg.widths.point;
        let [g1, g2] = cfg.widths.global;
        Self {
            convs: PointColorConvs::new(vs, cfg, cfg.refiner_mmcl),
            conv5: conv1x1(&(vs / "conv5"), 2 * (p1 + p2), g1),
            conv6: conv1x1(&(vs / "conv6"), g1, g2),
        }
    }

    /// Points x [B, 3, N] (estimate frame), emb [B, E, N] → global feature [B, G2].
    pub fn forward(&self, x: &Tensor, emb: &Tensor) -> Tensor {
        let (pointfeat_1, pointfeat_2) = self.convs.forward(x, emb);
        Tensor::cat(&[pointfeat_1, pointfeat_2], 1) // [B, L, N]
            .apply(&self.conv5)
            .relu()
            .apply(&self.conv6)
            .relu() // [B, G2, N]
            .mean_dim([2i64].as_slice(), false, Kind::Float) // [B, G2]
    }
}

/// One fully connected head: two Linear+ReLU layers and a linear output of O·k
/// (`conv{1-3}_{suffix}`).
#[derive(Debug)]
struct FcHead {
    layers: [nn::Linear; 3],
}

impl FcHead {
    /// The head `conv{1-3}_{suffix}` with k outputs per object.
    fn new(vs: &nn::Path, cfg: &ModelConfig, suffix: &str, k: i64) -> Self {
        let [h1, h2] = cfg.widths.refine_head;
        let fc = |i: usize, a: i64, b: i64| linear(&(vs / format!("conv{i}_{suffix}")), a, b);
        Self {
            layers: [
                fc(1, cfg.widths.global[1], h1),
                fc(2, h1, h2),
                fc(3, h2, cfg.num_objects * k),
            ],
        }
    }

    /// [B, G2] → [B, O·k].
    fn forward(&self, x: &Tensor) -> Tensor {
        let [l1, l2, l3] = &self.layers;
        x.apply(l1).relu().apply(l2).relu().apply(l3)
    }
}

/// The refiner network (`PoseRefineNet(num_points, num_obj)` of the reference, plus MMCL).
#[derive(Debug)]
pub struct PoseRefineNet {
    feat: PoseRefineNetFeat,
    head_r: FcHead,
    head_t: FcHead,
    num_obj: i64,
    geometry_scale: f64,
}

impl PoseRefineNet {
    /// Builds at `vs` (the root of the refiner's `VarStore`).
    pub fn new(vs: &nn::Path, cfg: &ModelConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            feat: PoseRefineNetFeat::new(&(vs / "feat"), cfg),
            head_r: FcHead::new(vs, cfg, "r", QUAT_DIM),
            head_t: FcHead::new(vs, cfg, "t", TRANS_DIM),
            num_obj: cfg.num_objects,
            geometry_scale: cfg.geometry_scale,
        })
    }

    /// Points in the estimate's frame `points_local` [B, N, 3], the estimator's detached
    /// `emb` [B, E, N], `obj` [B] (int64) → the delta of each element's object: Δq [B, 4]
    /// and Δt [B, 3].
    pub fn forward(
        &self,
        points_local: &Tensor,
        emb: &Tensor,
        obj: &Tensor,
    ) -> Result<RefineDelta> {
        let ps = points_local.size();
        let es = emb.size();
        if ps.len() != 3 || ps[2] != POINT_DIM || es.len() != 3 || es[0] != ps[0] || es[2] != ps[1]
        {
            return Err(NetError::Input {
                what: "refiner points/emb".into(),
                reason: format!("expected [B, N, 3] and [B, emb, N], got {ps:?} and {es:?}"),
            });
        }
        if obj.size() != [ps[0]] || obj.kind() != Kind::Int64 {
            return Err(NetError::Input {
                what: "obj".into(),
                reason: format!(
                    "expected int64 [{}], got {:?} {:?}",
                    ps[0],
                    obj.kind(),
                    obj.size()
                ),
            });
        }
        // The same input scale as the estimator's geometry branch (1 = metres).
        let x = (points_local * self.geometry_scale).transpose(1, 2); // [B, 3, N]
        let ap_x = self.feat.forward(&x, emb); // [B, G2]
        Ok(RefineDelta {
            dq: select_object(&self.head_r.forward(&ap_x), obj, self.num_obj, QUAT_DIM),
            dt: select_object(&self.head_t.forward(&ap_x), obj, self.num_obj, TRANS_DIM),
        })
    }

    /// One refinement step (§8.3): the cloud `points_cam` [B, N, 3] into `pose`'s frame
    /// ([B, 3, 3], [B, 3]), the refiner on it and the fixed `emb` [B, E, N], and the delta
    /// right-multiplied onto `pose` → the new pose, [B, 3, 3] and [B, 3].
    pub fn step(
        &self,
        pose: &BatchPose,
        points_cam: &Tensor,
        emb: &Tensor,
        obj: &Tensor,
    ) -> Result<BatchPose> {
        let delta = self.forward(&pose.to_local(points_cam), emb, obj)?;
        Ok(pose.compose(&delta))
    }

    /// `iterations` steps from `pose` (2 in training and on YCB, 4 on LineMOD evaluation).
    pub fn refine(
        &self,
        pose: BatchPose,
        points_cam: &Tensor,
        emb: &Tensor,
        obj: &Tensor,
        iterations: usize,
    ) -> Result<BatchPose> {
        (0..iterations).try_fold(pose, |p, _| self.step(&p, points_cam, emb, obj))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::pose::quaternion_to_matrix;
    use crate::model::{Fusion, count_parameters};
    use tch::Device;

    const OPTS: (Kind, Device) = (Kind::Float, Device::Cpu);

    #[test]
    fn paper_refiner_has_the_spec_parameter_count() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PoseRefineNet::new(&vs.root(), &ModelConfig::paper_ycbv()).unwrap();
        assert_eq!(count_parameters(&vs), 1_941_331);
        assert_eq!(vs.variables()["conv3_t.weight"].size(), [63, 128]);
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PoseRefineNet::new(&vs.root(), &ModelConfig::paper_lm()).unwrap();
        assert_eq!(count_parameters(&vs), 1_934_107);
    }

    #[test]
    fn zero_delta_step_returns_the_input_pose() {
        let cfg = ModelConfig::small().with_fusion(Fusion::V2);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseRefineNet::new(&vs.root(), &cfg).unwrap();
        // Output layers zeroed, Δq bias = identity quaternion for every object: ΔT = I.
        tch::no_grad(|| {
            let vars = vs.variables();
            for key in ["conv3_r.weight", "conv3_t.weight", "conv3_t.bias"] {
                let _ = vars[key].shallow_clone().zero_();
            }
            let id = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]).repeat([cfg.num_objects]);
            vars["conv3_r.bias"].shallow_clone().copy_(&id);
        });
        let (b, n) = (2, 30);
        let q = Tensor::randn([b, 4], OPTS);
        let pose = BatchPose {
            rot: quaternion_to_matrix(&q),
            trans: Tensor::randn([b, 3], OPTS),
        };
        let points = Tensor::randn([b, n, 3], OPTS);
        let emb = Tensor::randn([b, ModelConfig::small().widths.emb, n], OPTS).log_softmax(1, None);
        let obj = Tensor::from_slice(&[0i64, 7]);
        let out =
            tch::no_grad(|| net.refine(pose.shallow_clone(), &points, &emb, &obj, 2)).unwrap();
        assert!(out.rot.allclose(&pose.rot, 1e-6, 1e-6, false));
        assert!(out.trans.allclose(&pose.trans, 1e-6, 1e-6, false));
    }

    #[test]
    fn refiner_mmcl_at_lambda_zero_equals_densefusion() {
        let mut cfg = ModelConfig::small();
        cfg.mmcl_level = crate::model::MmclLevel::Both;
        let (b, n) = (2, 40);
        let points = Tensor::randn([b, n, 3], OPTS);
        let emb = Tensor::randn([b, ModelConfig::small().widths.emb, n], OPTS).log_softmax(1, None);
        let obj = Tensor::from_slice(&[3i64, 1]);
        let mut df_vs = nn::VarStore::new(Device::Cpu);
        let df = PoseRefineNet::new(&df_vs.root(), &cfg).unwrap();
        for fusion in [Fusion::Intra, Fusion::V1, Fusion::V3] {
            let vs = nn::VarStore::new(Device::Cpu);
            let cf = PoseRefineNet::new(&vs.root(), &cfg.clone().with_fusion(fusion)).unwrap();
            assert!(count_parameters(&vs) > count_parameters(&df_vs));
            df_vs.copy(&vs).unwrap();
            let a = tch::no_grad(|| df.forward(&points, &emb, &obj)).unwrap();
            let c = tch::no_grad(|| cf.forward(&points, &emb, &obj)).unwrap();
            assert!(a.dq.equal(&c.dq) && a.dt.equal(&c.dt), "{fusion}");
            tch::no_grad(|| {
                let _ = vs.variables()["feat.mmcl2.0.lambda_cc"]
                    .shallow_clone()
                    .fill_(1.0);
            });
            let c = tch::no_grad(|| cf.forward(&points, &emb, &obj)).unwrap();
            assert!(!a.dq.allclose(&c.dq, 1e-6, 1e-6, false), "{fusion}");
        }
        // Without refiner_mmcl the refiner is DenseFusion's whatever the fusion.
        cfg.refiner_mmcl = false;
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = PoseRefineNet::new(&vs.root(), &cfg.with_fusion(Fusion::V2)).unwrap();
        assert_eq!(count_parameters(&vs), count_parameters(&df_vs));
    }
}
