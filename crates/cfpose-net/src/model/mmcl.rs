//! Multi-modality Correlation Learning (paper Section III-B/C, `reference_spec.md` §16).
//!
//! Colour features C and geometry features P, both channel-first [B, ch, N] over the N chosen
//! points, are correlated with SAGAN-style attention. For each modality X ∈ {C, P}:
//! X_Q = g(X), X_K = f(X) ([B, d, N]), X_V = h(X) ([B, ch, N]) by 1×1 convs with that module's
//! own weights, and A_X = softmax_rows(X_Qᵀ X_K) ([B, N, N], no scaling, §16.2). Here
//! d = `cfg.attn_dim` and ch (cc, pc for colour and geometry) is the width of the level the
//! block sits at: P1 or P2 of `cfg.widths.point` (`cfg.mmcl_level`).
//!
//! * IntraMCM: C' = C + λ_CC · A_C C_V, P' = P + λ_PP · A_P P_V.
//! * InterMCM: C* = C + λ_PC · A_P C_V, P* = P + λ_CP · A_C P_V.
//! * Fuse_V1 (parallel): one set of attention maps per stage feeds both updates,
//!   C_{k+1} = C_k + λ_CC A_C C_V + λ_PC A_P C_V (one residual, §16.2), two stacked stages.
//! * Fuse_V2: InterMCM then IntraMCM; Fuse_V3: IntraMCM then InterMCM.
//!
//! "A_X V" means update_i = Σ_j A[i, j] v_j, i.e. V·Aᵀ channel-first. Every λ starts at 0
//! (the paper, after SAGAN), so a fresh block is the identity and the network equals DenseFusion.
//! Variables: `{stage}.{color,geometry}.{query,key,value}.{weight,bias}` and
//! `{stage}.lambda_{cc,pp,pc,cp}` (shape [1]) under the block's path.

use tch::{Tensor, nn};

use super::config::Fusion;
use super::layers::conv1x1;

/// Initial value of every λ (identity at start).
pub const LAMBDA_INIT: f64 = 0.0;
/// Stacked parallel stages of Fuse_V1 (the figure draws two).
pub const V1_STAGES: usize = 2;

/// Q/K/V projections of one modality and its attention map.
#[derive(Debug)]
pub struct ModalityAttention {
    query: nn::Conv1D,
    key: nn::Conv1D,
    value: nn::Conv1D,
}

impl ModalityAttention {
    pub fn new(vs: &nn::Path, channels: i64, attn_dim: i64) -> Self {
        Self {
            query: conv1x1(&(vs / "query"), channels, attn_dim),
            key: conv1x1(&(vs / "key"), channels, attn_dim),
            value: conv1x1(&(vs / "value"), channels, channels),
        }
    }

    /// X [B, ch, N] → (A [B, N, N] row-softmaxed, V [B, ch, N]).
    pub fn forward(&self, x: &Tensor) -> (Tensor, Tensor) {
        let q = x.apply(&self.query); // [B, d, N]
        let k = x.apply(&self.key); // [B, d, N]
        let energy = q.transpose(1, 2).bmm(&k); // [B, N, N]
        (energy.softmax(-1, None), x.apply(&self.value)) // [B, N, N], [B, ch, N]
    }
}

/// update_i = Σ_j A[i, j] v_j: V [B, ch, N], A [B, N, N] → [B, ch, N].
fn attend(value: &Tensor, attn: &Tensor) -> Tensor {
    value.bmm(&attn.transpose(1, 2)) // [B, ch, N]
}

fn lambda(vs: &nn::Path, name: &str) -> Tensor {
    vs.var(name, &[1], nn::Init::Const(LAMBDA_INIT))
}

/// Attention maps and values of both modalities, shared by the updates of one stage.
#[derive(Debug)]
struct StageAttention {
    color: ModalityAttention,
    geometry: ModalityAttention,
}

impl StageAttention {
    fn new(vs: &nn::Path, color_ch: i64, geometry_ch: i64, attn_dim: i64) -> Self {
        Self {
            color: ModalityAttention::new(&(vs / "color"), color_ch, attn_dim),
            geometry: ModalityAttention::new(&(vs / "geometry"), geometry_ch, attn_dim),
        }
    }
}

/// Intra-modality correlation: each modality attends to itself.
#[derive(Debug)]
pub struct IntraMcm {
    attn: StageAttention,
    lambda_cc: Tensor,
    lambda_pp: Tensor,
}

impl IntraMcm {
    pub fn new(vs: &nn::Path, color_ch: i64, geometry_ch: i64, attn_dim: i64) -> Self {
        Self {
            attn: StageAttention::new(vs, color_ch, geometry_ch, attn_dim),
            lambda_cc: lambda(vs, "lambda_cc"),
            lambda_pp: lambda(vs, "lambda_pp"),
        }
    }

    /// (C [B, cc, N], P [B, pc, N]) → (C', P'), same shapes.
    pub fn forward(&self, c: &Tensor, p: &Tensor) -> (Tensor, Tensor) {
        let (a_c, c_v) = self.attn.color.forward(c);
        let (a_p, p_v) = self.attn.geometry.forward(p);
        (
            c + &self.lambda_cc * attend(&c_v, &a_c),
            p + &self.lambda_pp * attend(&p_v, &a_p),
        )
    }
}

/// Inter-modality correlation: each modality's values are weighted by the other's attention.
#[derive(Debug)]
pub struct InterMcm {
    attn: StageAttention,
    lambda_pc: Tensor,
    lambda_cp: Tensor,
}

impl InterMcm {
    pub fn new(vs: &nn::Path, color_ch: i64, geometry_ch: i64, attn_dim: i64) -> Self {
        Self {
            attn: StageAttention::new(vs, color_ch, geometry_ch, attn_dim),
            lambda_pc: lambda(vs, "lambda_pc"),
            lambda_cp: lambda(vs, "lambda_cp"),
        }
    }

    /// (C [B, cc, N], P [B, pc, N]) → (C*, P*), same shapes.
    pub fn forward(&self, c: &Tensor, p: &Tensor) -> (Tensor, Tensor) {
        let (a_c, c_v) = self.attn.color.forward(c);
        let (a_p, p_v) = self.attn.geometry.forward(p);
        (
            c + &self.lambda_pc * attend(&c_v, &a_p),
            p + &self.lambda_cp * attend(&p_v, &a_c),
        )
    }
}

/// One Fuse_V1 stage: IntraMCM and InterMCM in parallel on shared attention maps, their
/// updates added to one residual.
#[derive(Debug)]
pub struct ParallelMcm {
    attn: StageAttention,
    lambda_cc: Tensor,
    lambda_pp: Tensor,
    lambda_pc: Tensor,
    lambda_cp: Tensor,
}

impl ParallelMcm {
    pub fn new(vs: &nn::Path, color_ch: i64, geometry_ch: i64, attn_dim: i64) -> Self {
        Self {
            attn: StageAttention::new(vs, color_ch, geometry_ch, attn_dim),
            lambda_cc: lambda(vs, "lambda_cc"),
            lambda_pp: lambda(vs, "lambda_pp"),
            lambda_pc: lambda(vs, "lambda_pc"),
            lambda_cp: lambda(vs, "lambda_cp"),
        }
    }

    /// (C_k [B, cc, N], P_k [B, pc, N]) → (C_{k+1}, P_{k+1}), same shapes.
    pub fn forward(&self, c: &Tensor, p: &Tensor) -> (Tensor, Tensor) {
        let (a_c, c_v) = self.attn.color.forward(c);
        let (a_p, p_v) = self.attn.geometry.forward(p);
        let dc = &self.lambda_cc * attend(&c_v, &a_c) + &self.lambda_pc * attend(&c_v, &a_p);
        let dp = &self.lambda_pp * attend(&p_v, &a_p) + &self.lambda_cp * attend(&p_v, &a_c);
        (c + dc, p + dp)
    }
}

/// One stage of an MMCL block.
#[derive(Debug)]
pub enum McmStage {
    Intra(IntraMcm),
    Inter(InterMcm),
    Parallel(ParallelMcm),
}

impl McmStage {
    fn forward(&self, c: &Tensor, p: &Tensor) -> (Tensor, Tensor) {
        match self {
            Self::Intra(m) => m.forward(c, p),
            Self::Inter(m) => m.forward(c, p),
            Self::Parallel(m) => m.forward(c, p),
        }
    }
}

/// An MMCL block: the stages of one fusion variant, applied in order.
#[derive(Debug)]
pub struct Mmcl {
    stages: Vec<McmStage>,
}

impl Mmcl {
    /// The block of `fusion` under `vs` (stages at `vs / 0`, `vs / 1`), or `None` for
    /// DenseFusion, which has no correlation parameters at all.
    pub fn new(
        vs: &nn::Path,
        fusion: Fusion,
        color_ch: i64,
        geometry_ch: i64,
        attn_dim: i64,
    ) -> Option<Self> {
        let intra =
            |i: usize| McmStage::Intra(IntraMcm::new(&(vs / i), color_ch, geometry_ch, attn_dim));
        let inter =
            |i: usize| McmStage::Inter(InterMcm::new(&(vs / i), color_ch, geometry_ch, attn_dim));
        let stages = match fusion {
            Fusion::DenseFusion => return None,
            Fusion::Intra => vec![intra(0)],
            Fusion::Inter => vec![inter(0)],
            Fusion::V1 => (0..V1_STAGES)
                .map(|i| {
                    McmStage::Parallel(ParallelMcm::new(&(vs / i), color_ch, geometry_ch, attn_dim))
                })
                .collect(),
            Fusion::V2 => vec![inter(0), intra(1)],
            Fusion::V3 => vec![intra(0), inter(1)],
        };
        Some(Self { stages })
    }

    /// (C [B, cc, N], P [B, pc, N]) → attended (C, P), same shapes.
    pub fn forward(&self, c: &Tensor, p: &Tensor) -> (Tensor, Tensor) {
        let mut out = (c.shallow_clone(), p.shallow_clone());
        for stage in &self.stages {
            out = stage.forward(&out.0, &out.1);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn inputs() -> (Tensor, Tensor) {
        tch::manual_seed(3);
        let c = Tensor::randn([2, 8, 30], (Kind::Float, Device::Cpu));
        let p = Tensor::randn([2, 6, 30], (Kind::Float, Device::Cpu));
        (c, p)
    }

    #[test]
    fn every_variant_is_the_identity_at_lambda_zero_and_not_after() {
        let (c, p) = inputs();
        for fusion in Fusion::ALL {
            let vs = nn::VarStore::new(Device::Cpu);
            let Some(block) = Mmcl::new(&vs.root(), fusion, 8, 6, 4) else {
                assert_eq!(fusion, Fusion::DenseFusion);
                assert!(vs.variables().is_empty());
                continue;
            };
            let (c1, p1) = block.forward(&c, &p);
            assert!(c1.equal(&c) && p1.equal(&p), "{fusion}");
            let n_lambdas = vs
                .variables()
                .keys()
                .filter(|k| k.contains("lambda_"))
                .count();
            let expected = if fusion == Fusion::V1 {
                8
            } else if matches!(fusion, Fusion::V2 | Fusion::V3) {
                4
            } else {
                2
            };
            assert_eq!(n_lambdas, expected, "{fusion}");
            tch::no_grad(|| {
                for (name, mut t) in vs.variables() {
                    if name.contains("lambda_") {
                        let _ = t.fill_(0.5);
                    }
                }
            });
            let (c2, p2) = block.forward(&c, &p);
            assert!(!c2.allclose(&c, 1e-6, 1e-6, false), "{fusion}");
            assert!(!p2.allclose(&p, 1e-6, 1e-6, false), "{fusion}");
        }
    }

    #[test]
    fn intra_update_matches_a_hand_loop() {
        // update_i = Σ_j softmax_j(q_i·k_j) v_j, checked element by element on a tiny case.
        let vs = nn::VarStore::new(Device::Cpu);
        let m = IntraMcm::new(&vs.root(), 3, 2, 2);
        tch::no_grad(|| {
            let _ = m.lambda_cc.shallow_clone().fill_(1.0);
        });
        let c = Tensor::randn([1, 3, 4], (Kind::Float, Device::Cpu));
        let p = Tensor::randn([1, 2, 4], (Kind::Float, Device::Cpu));
        let (c1, _) = m.forward(&c, &p);
        let q = c.apply(&m.attn.color.query).squeeze_dim(0); // [2, 4]
        let k = c.apply(&m.attn.color.key).squeeze_dim(0);
        let v = c.apply(&m.attn.color.value).squeeze_dim(0); // [3, 4]
        for i in 0..4 {
            let e: Vec<f64> = (0..4)
                .map(|j| {
                    (q.select(1, i) * k.select(1, j))
                        .sum(Kind::Double)
                        .double_value(&[])
                })
                .collect();
            let z: f64 = e.iter().map(|x| x.exp()).sum();
            for ch in 0..3 {
                let u: f64 = (0..4)
                    .map(|j| e[j as usize].exp() / z * v.double_value(&[ch, j]))
                    .sum();
                let want = c.double_value(&[0, ch, i]) + u;
                let got = c1.double_value(&[0, ch, i]);
                assert!((want - got).abs() < 1e-5, "{want} vs {got}");
            }
        }
    }
}
