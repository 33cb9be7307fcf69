//! Times the parts of one training step at the `small` preset (forward, loss, backward,
//! Adam), for finding where a step's time goes.
//!
//! `cargo run --release -p cfpose-net --example step_profile [-- B]`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cfpose_net::model::{Fusion, ModelConfig, PoseNet};
use cfpose_net::optim::Adam;
use common::{StepInputs, train_step};
use tch::{Device, Kind, Tensor, nn::VarStore};

#[path = "../benches/common/mod.rs"]
mod common;

fn main() {
    let b: i64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    tch::set_num_threads(
        std::env::var("THREADS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(2),
    );
    let cfg = ModelConfig::small().with_fusion(Fusion::V2);
    let vs = VarStore::new(Device::Cpu);
    let net = PoseNet::new(&vs.root(), &cfg).unwrap();
    let mut opt = Adam::new(&vs, 1e-4);
    let (n, m, crop) = (cfg.num_points, 500i64, 80i64);
    let o = (Kind::Float, Device::Cpu);
    let img = Tensor::randn([b, 3, crop, crop], o);
    let pts = Tensor::randn([b, n, 3], o) * 0.05 + Tensor::from_slice(&[0.0f32, 0.0, 0.7]);
    let choose = Tensor::randperm(crop * crop, (Kind::Int64, Device::Cpu))
        .narrow(0, 0, n)
        .view([1, 1, n])
        .repeat([b, 1, 1]);
    let obj = Tensor::zeros([b], (Kind::Int64, Device::Cpu));
    let mp = Tensor::randn([b, m, 3], o) * 0.05;
    let target = &mp + Tensor::from_slice(&[0.0f32, 0.0, 0.7]);
    let x = StepInputs {
        img,
        points: pts,
        choose,
        obj,
        model_points: mp,
        target,
    };
    for sym in [false, true] {
        let symmetric = vec![sym; b as usize];
        let mut t = [0.0f64; 4];
        for rep in 0..6 {
            let parts = train_step(&net, &mut opt, &x, &symmetric);
            if rep >= 1 {
                for (acc, s) in t.iter_mut().zip(parts) {
                    *acc += s * 1e3 / 5.0;
                }
            }
        }
        println!(
            "B={b} symmetric={sym}: forward {:.1} ms | loss {:.1} | backward {:.1} | adam {:.1} | per sample {:.1} ms",
            t[0],
            t[1],
            t[2],
            t[3],
            t.iter().sum::<f64>() / b as f64
        );
    }
}
