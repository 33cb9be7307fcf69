//! What the timing loops that run beside a peer share (`forward`: B = 1 against B = 8 and the
//! PyTorch reference after; `train_step`: Rust and PyTorch step by step; the `step_profile`
//! example): the median, the command-line flags and one timed training step. The benches
//! without a peer use criterion instead. Included with `#[path]`, so each user compiles only
//! what it calls.
#![allow(dead_code)]

use std::str::FromStr;
use std::time::Instant;

use cfpose_net::loss::estimator_loss;
use cfpose_net::model::PoseNet;
use cfpose_net::optim::Adam;
use tch::{Kind, Tensor};

/// Weight of the confidence regulariser (§9, before the decay).
pub const CONFIDENCE_WEIGHT: f64 = 0.015;
/// The parts of [`train_step`], in the order of its result.
pub const STEP_PARTS: [&str; 4] = ["forward", "loss", "backward", "adam"];

/// The median of `v` (the upper one of an even count); `v` must not be empty.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The value after `--name` on the command line, or `default` when it is absent or does not
/// parse.
pub fn arg<T: FromStr>(name: &str, default: T) -> T {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One training sample batch: the estimator's inputs and the loss's model points and target.
pub struct StepInputs {
    pub img: Tensor,
    pub points: Tensor,
    pub choose: Tensor,
    pub obj: Tensor,
    pub model_points: Tensor,
    pub target: Tensor,
}

/// One training step: `PoseNet::forward(.., train = true)`, [`estimator_loss`] (w = 0.015,
/// not the refine phase) summed over the batch, `zero_grad` + backward, `Adam::step`.
/// Returns the seconds of each of [`STEP_PARTS`] for the batch.
pub fn train_step(net: &PoseNet, opt: &mut Adam, x: &StepInputs, symmetric: &[bool]) -> [f64; 4] {
    let t0 = Instant::now();
    let out = net
        .forward(&x.img, &x.points, &x.choose, &x.obj, true)
        .unwrap();
    let t1 = Instant::now();
    let l = estimator_loss(
        &out,
        &x.points,
        &x.model_points,
        &x.target,
        symmetric,
        CONFIDENCE_WEIGHT,
        false,
    )
    .unwrap();
    let total = l.loss.sum(Kind::Float);
    let t2 = Instant::now();
    opt.zero_grad();
    total.backward();
    let t3 = Instant::now();
    opt.step();
    let t4 = Instant::now();
    let s = |a: Instant, z: Instant| (z - a).as_secs_f64();
    [s(t0, t1), s(t1, t2), s(t2, t3), s(t3, t4)]
}
