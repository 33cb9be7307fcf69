//! The layers the estimator and the refiner share (`reference_spec.md` §3–§8): PyTorch's
//! default initialisation, the kernel-1 Conv1d and the Linear layer built with it, the first
//! two per-point levels [`PointColorConvs`] of both feature nets, and [`select_object`], the
//! per-object slice of a head's output.
//!
//! Shape symbols: B batch, N points, E = `cfg.widths.emb`, [P1, P2] = `cfg.widths.point`,
//! O = `cfg.num_objects`.

use tch::{Tensor, nn};

use super::config::ModelConfig;
use super::mmcl::Mmcl;
use super::pose::POINT_DIM;

/// PyTorch's default initialisation of Conv and Linear layers: weights and biases uniform in
/// ±1/sqrt(fan_in) (kaiming_uniform with a = sqrt(5) gives the same bound for the weights).
/// tch's own default (Kaiming with the ReLU gain) would be sqrt(6) times wider.
pub(crate) fn torch_default_init(fan_in: i64) -> nn::Init {
    let bound = 1.0 / (fan_in as f64).sqrt();
    nn::Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// A kernel-1 Conv1d with bias (a per-point linear map), PyTorch-initialised.
/// Weight (out, in, 1), bias (out).
pub(crate) fn conv1x1(vs: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Conv1D {
    let init = torch_default_init(in_dim);
    let cfg = nn::ConvConfig {
        ws_init: init,
        bs_init: init,
        ..Default::default()
    };
    nn::conv1d(vs, in_dim, out_dim, 1, cfg)
}

/// A Linear layer with bias, PyTorch-initialised. Weight (out, in), bias (out).
pub(crate) fn linear(vs: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Linear {
    let init = torch_default_init(in_dim);
    let cfg = nn::LinearConfig {
        ws_init: init,
        bs_init: Some(init),
        bias: true,
    };
    nn::linear(vs, in_dim, out_dim, cfg)
}

/// Picks each batch element's object slice of a head's output: `x` [B, O·k, *] with `obj`
/// [B] (int64 class indices) → [B, k, *] (any trailing dims, none for the refiner's
/// [B, O·k], N for the estimator's per-point [B, O·k, N]).
pub(crate) fn select_object(x: &Tensor, obj: &Tensor, num_obj: i64, k: i64) -> Tensor {
    let size = x.size();
    let (b, rest) = (size[0], &size[2..]);
    let shape = |dims: [i64; 3]| dims.iter().chain(rest).copied().collect::<Vec<_>>();
    let index_shape: Vec<i64> = [b, 1, 1]
        .into_iter()
        .chain(rest.iter().map(|_| 1))
        .collect();
    let index = obj
        .view(index_shape.as_slice())
        .expand(shape([b, 1, k]), false); // [B, 1, k, *]
    x.view(shape([b, num_obj, k]).as_slice()) // [B, O, k, *]
        .gather(1, &index, false)
        .squeeze_dim(1) // [B, k, *]
}

/// The first two per-point levels shared by `PoseNetFeat` and `PoseRefineNetFeat`: geometry
/// convs conv1/conv2 and colour convs e_conv1/e_conv2 (1×1, ReLU), with the MMCL block(s) of
/// the config's level on their outputs.
#[derive(Debug)]
pub(crate) struct PointColorConvs {
    conv1: nn::Conv1D,
    conv2: nn::Conv1D,
    e_conv1: nn::Conv1D,
    e_conv2: nn::Conv1D,
    mmcl1: Option<Mmcl>,
    mmcl2: Option<Mmcl>,
}

impl PointColorConvs {
    pub(crate) fn new(vs: &nn::Path, cfg: &ModelConfig, with_mmcl: bool) -> Self {
        let w = &cfg.widths;
        let [p1, p2] = w.point;
        let mmcl = |name: &str, ch: i64, here: bool| {
            (with_mmcl && here)
                .then(|| Mmcl::new(&(vs / name), cfg.fusion, ch, ch, cfg.attn_dim))
                .flatten()
        };
        Self {
            conv1: conv1x1(&(vs / "conv1"), POINT_DIM, p1),
            conv2: conv1x1(&(vs / "conv2"), p1, p2),
            e_conv1: conv1x1(&(vs / "e_conv1"), w.emb, p1),
            e_conv2: conv1x1(&(vs / "e_conv2"), p1, p2),
            mmcl1: mmcl("mmcl1", p1, cfg.mmcl_level.at_conv1()),
            mmcl2: mmcl("mmcl2", p2, cfg.mmcl_level.at_conv2()),
        }
    }

    /// Points x [B, 3, N], colour emb [B, E, N] → (pointfeat_1 [B, 2·P1, N],
    /// pointfeat_2 [B, 2·P2, N]), geometry first in each concatenation.
    pub(crate) fn forward(&self, x: &Tensor, emb: &Tensor) -> (Tensor, Tensor) {
        let mut g = x.apply(&self.conv1).relu(); // [B, P1, N]
        let mut c = emb.apply(&self.e_conv1).relu(); // [B, P1, N]
        if let Some(m) = &self.mmcl1 {
            (c, g) = m.forward(&c, &g);
        }
        let pointfeat_1 = Tensor::cat(&[&g, &c], 1); // [B, 2·P1, N]
        let mut g = g.apply(&self.conv2).relu(); // [B, P2, N]
        let mut c = c.apply(&self.e_conv2).relu(); // [B, P2, N]
        if let Some(m) = &self.mmcl2 {
            (c, g) = m.forward(&c, &g);
        }
        let pointfeat_2 = Tensor::cat(&[&g, &c], 1); // [B, 2·P2, N]
        (pointfeat_1, pointfeat_2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The object slice by hand: element b keeps rows obj[b]·k .. obj[b]·k + k.
    #[test]
    fn select_object_picks_each_elements_rows_with_or_without_points() {
        let (b, num_obj, k, n) = (2, 3, 2, 4);
        let x = Tensor::arange(b * num_obj * k * n, (Kind::Float, Device::Cpu)).view([
            b,
            num_obj * k,
            n,
        ]);
        let obj = Tensor::from_slice(&[2i64, 0]);
        let got = select_object(&x, &obj, num_obj, k);
        assert_eq!(got.size(), [b, k, n]);
        let want = Tensor::cat(
            &[
                x.narrow(0, 0, 1).narrow(1, 4, 2),
                x.narrow(0, 1, 1).narrow(1, 0, 2),
            ],
            0,
        );
        assert!(got.equal(&want));
        let flat = x.select(2, 1); // [B, O·k]
        let got = select_object(&flat, &obj, num_obj, k);
        assert_eq!(got.size(), [b, k]);
        assert!(got.equal(&want.select(2, 1)));
    }
}
