//! The estimator and refiner losses (`reference_spec.md` §9, §10): hand-computed values,
//! gradients against central finite differences (f64), the nearest-neighbour methods against
//! brute force, batch independence, input checks, and the PyTorch port of DenseFusion's
//! `loss.py` / `loss_refiner.py` (`tools/reference/loss_ref.py`; skipped with a printed reason
//! without the project virtualenv).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{python, read_case};

use std::f64::consts::{FRAC_1_SQRT_2, PI};
use std::path::Path;
use std::process::Command;

use cfpose_net::loss::{
    EstimatorLossConfig, NnSearch, estimator_loss, estimator_loss_with, nearest_neighbours,
    refiner_loss, refiner_loss_with,
};
use cfpose_net::model::{BatchPose, PoseNetOutput, RefineDelta};
use tch::{Device, Kind, Tensor};

const F64: (Kind, Device) = (Kind::Double, Device::Cpu);
const W: f64 = 0.015;
const METHODS: [NnSearch; 2] = [NnSearch::KdTree, NnSearch::Tensor];

/// Deterministic uniform values in [lo, hi) (splitmix64), free of the global generator.
fn uniform(seed: u64, shape: &[i64], lo: f64, hi: f64) -> Tensor {
    let n: i64 = shape.iter().product();
    use cfpose_data::seed::{SPLITMIX64_GAMMA, splitmix64};
    let mut s = seed.wrapping_mul(SPLITMIX64_GAMMA).wrapping_add(1);
    let v: Vec<f64> = (0..n)
        .map(|_| {
            let z = splitmix64(s);
            s = s.wrapping_add(SPLITMIX64_GAMMA);
            lo + (hi - lo) * (z >> 11) as f64 / (1u64 << 53) as f64
        })
        .collect();
    Tensor::from_slice(&v).view(shape)
}

fn t64(v: &[f64], shape: &[i64]) -> Tensor {
    Tensor::from_slice(v).view(shape)
}

fn output(pred_r: &Tensor, pred_t: &Tensor, pred_c: &Tensor) -> PoseNetOutput {
    let (b, n) = (pred_r.size()[0], pred_r.size()[1]);
    PoseNetOutput {
        pred_r: pred_r.shallow_clone(),
        pred_t: pred_t.shallow_clone(),
        pred_c: pred_c.shallow_clone(),
        emb: Tensor::zeros([b, 32, n], (pred_r.kind(), pred_r.device())),
    }
}

fn err<T: std::fmt::Debug>(r: cfpose_net::Result<T>) -> String {
    r.unwrap_err().to_string()
}

fn scalar(t: &Tensor, i: i64) -> f64 {
    t.double_value(&[i])
}

fn assert_near(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

fn assert_tensor_close(a: &Tensor, b: &Tensor, tol: f64, what: &str) {
    assert_eq!(a.size(), b.size(), "{what}: shapes");
    let diff = (a.to_kind(Kind::Double) - b.to_kind(Kind::Double))
        .abs()
        .max()
        .double_value(&[]);
    assert!(diff <= tol, "{what}: max |diff| {diff:e} > {tol:e}");
}

/// Identity rotations (scaled, to exercise the normalisation): [B, N, 4].
fn identity_quats(b: i64, n: i64) -> Tensor {
    Tensor::from_slice(&[2.5, 0.0, 0.0, 0.0])
        .view([1, 1, 4])
        .repeat([b, n, 1])
}

/// A random-ish near-ground-truth case (object of ~0.2 m at ~0.8 m).
struct Case {
    pred_r: Tensor,
    pred_t: Tensor,
    pred_c: Tensor,
    points: Tensor,
    model: Tensor,
    target: Tensor,
}

fn case(seed: u64, b: i64, n: i64, m: i64) -> Case {
    let model = uniform(seed, &[b, m, 3], -0.1, 0.1);
    let trans = uniform(seed + 1, &[b, 1, 3], -0.1, 0.1) + t64(&[0.0, 0.0, 0.8], &[1, 1, 3]);
    let rot = cfpose_net::model::quaternion_to_matrix(&uniform(seed + 2, &[b, 4], -1.0, 1.0));
    let target = model.bmm(&rot.transpose(1, 2)) + &trans;
    let points = target
        .narrow(1, 0, n.min(m))
        .repeat([1, (n + m - 1) / m, 1])
        .narrow(1, 0, n)
        + uniform(seed + 3, &[b, n, 3], -0.01, 0.01);
    Case {
        pred_r: uniform(seed + 4, &[b, n, 4], -1.0, 1.0),
        pred_t: &trans - &points + uniform(seed + 5, &[b, n, 3], -0.03, 0.03),
        pred_c: uniform(seed + 6, &[b, n, 1], 0.1, 0.9),
        points,
        model,
        target,
    }
}

#[test]
fn identity_prediction_on_the_model_itself_has_zero_distance() {
    let (b, n, m) = (2, 6, 8);
    let model = uniform(1, &[b, m, 3], -0.1, 0.1);
    let points = uniform(2, &[b, n, 3], -0.1, 0.1);
    let pred_c = uniform(3, &[b, n, 1], 0.2, 0.9);
    // p_i + t_i = 0: every hypothesis is the identity pose.
    let out = output(&identity_quats(b, n), &(-&points), &pred_c);
    for search in METHODS {
        let cfg = EstimatorLossConfig {
            search,
            ..EstimatorLossConfig::new(W, false)
        };
        let l = estimator_loss_with(&cfg, &out, &points, &model, &model, &[true, false]).unwrap();
        let want = pred_c.log().mean_dim(1, false, None::<Kind>).squeeze_dim(1) * (-W);
        assert_tensor_close(&l.loss, &want, 1e-15, "loss = -w mean log c");
        assert_tensor_close(&l.dis, &Tensor::zeros([b], F64), 1e-15, "dis");
        // Identity pose: new_points = p, new_target = target.
        assert_tensor_close(&l.new_points, &points, 1e-15, "new_points");
        assert_tensor_close(&l.new_target, &model, 1e-15, "new_target");
    }
}

#[test]
fn translation_offsets_give_their_lengths_and_the_hand_loss() {
    let (n, m) = (3, 5);
    let model = uniform(4, &[1, m, 3], -0.1, 0.1);
    let points = uniform(5, &[1, n, 3], -0.1, 0.1);
    // Hypothesis i sits at offset o_i from the ground truth: |o| = 0.03, 0.05 (3-4-5), 0.13.
    let offsets = t64(
        &[0.03, 0.0, 0.0, 0.0, 0.03, 0.04, 0.05, 0.0, 0.12],
        &[1, n, 3],
    );
    let pred_t = &offsets - &points;
    let c = [0.5, 0.8, 0.25];
    let pred_c = t64(&c, &[1, n, 1]);
    let l = estimator_loss(
        &output(&identity_quats(1, n), &pred_t, &pred_c),
        &points,
        &model,
        &model,
        &[false],
        W,
        false,
    )
    .unwrap();
    let d = [0.03, 0.05, 0.13];
    let want: f64 = (0..3).map(|i| d[i] * c[i] - W * c[i].ln()).sum::<f64>() / 3.0;
    assert_near(scalar(&l.loss, 0), want, 1e-15, "loss");
    // dis is the best-confidence hypothesis's D (c = 0.8 at i = 1).
    assert_near(scalar(&l.dis, 0), 0.05, 1e-15, "dis");
    // Its frame is the identity rotation at t* = o_1: new_* = x − o_1.
    let o1 = offsets.narrow(1, 1, 1);
    assert_tensor_close(&l.new_points, &(&points - &o1), 1e-15, "new_points");
    assert_tensor_close(&l.new_target, &(&model - &o1), 1e-15, "new_target");
}

/// Two rings of 8 points about the z axis: symmetric under 45° turns about z.
fn ring_model() -> Tensor {
    let mut v = Vec::new();
    for (radius, z) in [(0.05, -0.02), (0.03, 0.04)] {
        for k in 0..8 {
            let a = f64::from(k) * PI / 4.0 + 0.1;
            v.extend_from_slice(&[radius * a.cos(), radius * a.sin(), z]);
        }
    }
    t64(&v, &[1, 16, 3])
}

#[test]
fn a_symmetric_turn_is_free_with_add_s_and_costs_with_add() {
    let model = ring_model();
    let (ca, sa) = ((PI / 4.0).cos(), (PI / 4.0).sin());
    let rz = t64(&[ca, -sa, 0.0, sa, ca, 0.0, 0.0, 0.0, 1.0], &[1, 3, 3]);
    let trans = t64(&[0.01, -0.02, 0.7], &[1, 1, 3]);
    let target = model.bmm(&rz.transpose(1, 2)) + &trans;
    let n = 4;
    let points = uniform(6, &[1, n, 3], -0.05, 0.05) + &trans;
    let out = output(
        &identity_quats(1, n),
        &(&trans - &points),
        &uniform(7, &[1, n, 1], 0.2, 0.9),
    );
    for search in METHODS {
        let cfg = EstimatorLossConfig {
            search,
            ..EstimatorLossConfig::new(W, false)
        };
        let adds = estimator_loss_with(&cfg, &out, &points, &model, &target, &[true]).unwrap();
        assert!(scalar(&adds.dis, 0) < 1e-12, "ADD-S {search:?}");
        let add = estimator_loss_with(&cfg, &out, &points, &model, &target, &[false]).unwrap();
        // Each point moved along its ring by a 45° chord: 2 r sin(22.5°), averaged over rings.
        let chord = |r: f64| 2.0 * r * (PI / 8.0).sin();
        assert_near(
            scalar(&add.dis, 0),
            (chord(0.05) + chord(0.03)) / 2.0,
            1e-15,
            "ADD",
        );
        // The refine phase skips the matching: ADD again.
        let cfg = EstimatorLossConfig {
            refine: true,
            ..cfg
        };
        let frozen = estimator_loss_with(&cfg, &out, &points, &model, &target, &[true]).unwrap();
        assert_tensor_close(&frozen.loss, &add.loss, 0.0, "refine-phase loss");
        // The refiner always matches symmetric objects: a zero delta on the ring is free.
        let delta = zero_delta(1);
        let r = refiner_loss_with(
            search,
            &delta,
            &points,
            &model,
            &(&target - &trans),
            &[true],
        )
        .unwrap();
        assert!(scalar(&r.dis, 0) < 1e-12, "refiner ADD-S");
    }
}

#[test]
fn new_points_and_target_are_in_the_best_hypothesis_frame() {
    // Best hypothesis (c = 0.9, i = 1): 90° about z, q = (cos 45°, 0, 0, sin 45°), at
    // t* = p_1 + t_1 = (0.1, 0.2, 0.5). Rᵀ(x, y, z) = (y, −x, z).
    let pred_r = t64(
        &[
            1.0,
            0.0,
            0.0,
            0.0,
            3.0 * FRAC_1_SQRT_2,
            0.0,
            0.0,
            3.0 * FRAC_1_SQRT_2,
        ],
        &[1, 2, 4],
    );
    let points = t64(&[0.0, 0.0, 1.0, 0.1, 0.2, 0.4], &[1, 2, 3]);
    let pred_t = t64(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.1], &[1, 2, 3]);
    let pred_c = t64(&[0.3, 0.9], &[1, 2, 1]);
    let model = t64(
        &[0.01, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.03],
        &[1, 3, 3],
    );
    let target = t64(
        &[0.1, 0.21, 0.5, 0.08, 0.2, 0.5, 0.1, 0.2, 0.53],
        &[1, 3, 3],
    );
    let l = estimator_loss(
        &output(&pred_r, &pred_t, &pred_c),
        &points,
        &model,
        &target,
        &[false],
        W,
        false,
    )
    .unwrap();
    // p − t*: (−0.1, −0.2, 0.5), (0, 0, −0.1) → (−0.2, 0.1, 0.5), (0, 0, −0.1).
    let want_points = t64(&[-0.2, 0.1, 0.5, 0.0, 0.0, -0.1], &[1, 2, 3]);
    assert_tensor_close(&l.new_points, &want_points, 1e-14, "new_points");
    // target − t*: (0, 0.01, 0), (−0.02, 0, 0), (0, 0, 0.03) → R m: the target is exact.
    assert_tensor_close(&l.new_target, &model, 1e-14, "new_target");
    assert!(scalar(&l.dis, 0) < 1e-14);
    assert!(!l.new_points.requires_grad() && !l.new_target.requires_grad());
}

fn zero_delta(b: i64) -> RefineDelta {
    RefineDelta {
        dq: t64(&[1.0, 0.0, 0.0, 0.0], &[1, 4]).repeat([b, 1]),
        dt: Tensor::zeros([b, 3], F64),
    }
}

#[test]
fn a_zero_refiner_delta_scores_the_current_estimate() {
    let c = case(10, 2, 30, 20);
    let out = output(&c.pred_r, &c.pred_t, &c.pred_c);
    for sym in [[false, false], [true, false]] {
        let est = estimator_loss(&out, &c.points, &c.model, &c.target, &sym, W, false).unwrap();
        let r = refiner_loss(
            &zero_delta(2),
            &est.new_points,
            &c.model,
            &est.new_target,
            &sym,
        )
        .unwrap();
        assert_tensor_close(&r.dis, &est.dis, 1e-14, "refiner D of ΔT = I");
        assert_tensor_close(&r.new_points, &est.new_points, 1e-15, "new_points");
        assert_tensor_close(&r.new_target, &est.new_target, 1e-15, "new_target");
    }
}

#[test]
fn the_refiner_loss_follows_the_right_multiplied_composition() {
    let (b, n, m) = (2, 25, 15);
    let c = case(20, b, n, m);
    let out = output(&c.pred_r, &c.pred_t, &c.pred_c);
    let est = estimator_loss(
        &out,
        &c.points,
        &c.model,
        &c.target,
        &[false, false],
        W,
        false,
    )
    .unwrap();
    let pose = out.best_pose(&c.points);
    let delta = RefineDelta {
        dq: uniform(21, &[b, 4], -1.0, 1.0),
        dt: uniform(22, &[b, 3], -0.05, 0.05),
    };
    let r = refiner_loss(
        &delta,
        &est.new_points,
        &c.model,
        &est.new_target,
        &[false, false],
    )
    .unwrap();
    let composed: BatchPose = pose.compose(&delta);
    assert_tensor_close(&r.new_points, &composed.to_local(&c.points), 1e-14, "cloud");
    assert_tensor_close(
        &r.new_target,
        &composed.to_local(&c.target),
        1e-14,
        "target",
    );
    // D is the ADD of the composed pose in the camera frame.
    let pred = c.model.bmm(&composed.rot.transpose(1, 2)) + composed.trans.unsqueeze(1);
    let add = (pred - &c.target)
        .norm_scalaropt_dim(2, [2i64].as_slice(), false)
        .mean_dim(1, false, None::<Kind>);
    assert_tensor_close(&r.dis, &add, 1e-14, "D = ADD(T·ΔT)");
}

/// Central differences of `f` at every element of `x`, compared with `grad`.
fn check_gradient(name: &str, x: &Tensor, grad: &Tensor, f: &dyn Fn() -> f64) {
    const STEP: f64 = 1e-6;
    const REL_TOL: f64 = 1e-6;
    // Below this size a gradient is compared absolutely (to 1e-9).
    const ABS_FLOOR: f64 = 1e-3;
    // An alias without autograd history, so writing into it is allowed.
    let flat = x.detach().view([-1]);
    let g = grad.view([-1]);
    for k in 0..flat.size()[0] {
        let x0 = flat.double_value(&[k]);
        let at = |v: f64| {
            let _ = flat.get(k).fill_(v);
            f()
        };
        let fd = (at(x0 + STEP) - at(x0 - STEP)) / (2.0 * STEP);
        at(x0);
        let ad = g.double_value(&[k]);
        assert!(
            (fd - ad).abs() <= REL_TOL * fd.abs().max(ABS_FLOOR),
            "{name}[{k}]: autograd {ad:e} vs finite difference {fd:e}"
        );
    }
}

#[test]
fn estimator_gradients_match_finite_differences() {
    let (b, n, m) = (2, 4, 5);
    let c = case(30, b, n, m);
    let sym = [true, false];
    for search in METHODS {
        let cfg = EstimatorLossConfig {
            search,
            ..EstimatorLossConfig::new(W, false)
        };
        let leaves = [&c.pred_r, &c.pred_t, &c.pred_c].map(|t| t.copy().set_requires_grad(true));
        let [r, t, cc] = &leaves;
        let total = || {
            estimator_loss_with(
                &cfg,
                &output(r, t, cc),
                &c.points,
                &c.model,
                &c.target,
                &sym,
            )
            .unwrap()
            .loss
            .sum(Kind::Double)
        };
        total().backward();
        let f = || tch::no_grad(|| total().double_value(&[]));
        for (name, x) in ["pred_r", "pred_t", "pred_c"].into_iter().zip(&leaves) {
            let grad = x.grad().copy();
            assert!(
                grad.abs().max().double_value(&[]) > 0.0,
                "{name} has a gradient"
            );
            check_gradient(name, x, &grad, &f);
        }
    }
}

#[test]
fn refiner_gradients_match_finite_differences() {
    let (b, n, m) = (2, 4, 5);
    let c = case(40, b, n, m);
    let sym = [true, false];
    let dq = uniform(41, &[b, 4], -1.0, 1.0).set_requires_grad(true);
    let dt = uniform(42, &[b, 3], -0.05, 0.05).set_requires_grad(true);
    let points = c.points - t64(&[0.0, 0.0, 0.8], &[1, 1, 3]);
    let target = c.target - t64(&[0.0, 0.0, 0.8], &[1, 1, 3]);
    for search in METHODS {
        let total = || {
            let delta = RefineDelta {
                dq: dq.shallow_clone(),
                dt: dt.shallow_clone(),
            };
            refiner_loss_with(search, &delta, &points, &c.model, &target, &sym)
                .unwrap()
                .dis
                .sum(Kind::Double)
        };
        total().backward();
        let f = || tch::no_grad(|| total().double_value(&[]));
        for (name, x) in [("dq", &dq), ("dt", &dt)] {
            let grad = x.grad().copy();
            check_gradient(name, x, &grad, &f);
            let _ = x.grad().zero_();
        }
    }
}

/// Brute-force 1-NN (lowest index on ties) of [B, Q, 3] into [B, M, 3], in chunks of queries.
fn brute_nn(q: &Tensor, r: &Tensor) -> Tensor {
    const CHUNK: i64 = 4096;
    let nq = q.size()[1];
    let parts: Vec<Tensor> = (0..nq)
        .step_by(CHUNK as usize)
        .map(|s| {
            let q = q.narrow(1, s, CHUNK.min(nq - s));
            let coord =
                |k: i64| (q.select(2, k).unsqueeze(2) - r.select(2, k).unsqueeze(1)).square();
            (coord(0) + coord(1) + coord(2)).argmin(2, false) // [B, chunk]
        })
        .collect();
    Tensor::cat(&parts, 1)
}

#[test]
fn both_searches_equal_brute_force_with_ties_to_the_lower_index() {
    let (b, nq, m) = (3, 40_000, 300);
    let base = uniform(50, &[b, m - 50, 3], -0.1, 0.1) + t64(&[0.0, 0.0, 0.9], &[1, 1, 3]);
    // Duplicated reference points: exact ties.
    let refs = Tensor::cat(&[base.narrow(1, 0, 50), base.shallow_clone()], 1);
    let queries = Tensor::cat(
        &[
            uniform(51, &[b, nq - m, 3], -0.15, 0.15) + t64(&[0.0, 0.0, 0.9], &[1, 1, 3]),
            refs.shallow_clone(),
        ],
        1,
    );
    let want = brute_nn(&queries, &refs);
    for search in METHODS {
        let got = nearest_neighbours(&queries, &refs, search).unwrap();
        assert_eq!(got.kind(), Kind::Int64);
        let bad = got.ne_tensor(&want).sum(Kind::Int64).int64_value(&[]);
        assert_eq!(bad, 0, "{search:?}: {bad} queries differ from brute force");
    }
    // In f32 both are exact up to rounding: the chosen point is as near as the nearest.
    let (q32, r32) = (queries.to_kind(Kind::Float), refs.to_kind(Kind::Float));
    let d_of = |idx: &Tensor| {
        let p =
            r32.to_kind(Kind::Double)
                .gather(1, &idx.unsqueeze(2).expand([b, nq, 3], false), false);
        (p - q32.to_kind(Kind::Double))
            .square()
            .sum_dim_intlist(2, false, None::<Kind>)
    };
    let best = d_of(&brute_nn(
        &q32.to_kind(Kind::Double),
        &r32.to_kind(Kind::Double),
    ));
    for search in METHODS {
        let got = d_of(&nearest_neighbours(&q32, &r32, search).unwrap());
        assert_tensor_close(&got, &best, 1e-9, "f32 nearest distance");
    }
}

#[test]
fn batch_elements_are_independent_and_searches_agree() {
    let (b, n, m) = (3, 50, 40);
    let c = case(60, b, n, m);
    let sym = [true, false, true];
    let out = output(&c.pred_r, &c.pred_t, &c.pred_c);
    let all: Vec<_> = METHODS
        .iter()
        .map(|&search| {
            let cfg = EstimatorLossConfig {
                search,
                ..EstimatorLossConfig::new(W, false)
            };
            estimator_loss_with(&cfg, &out, &c.points, &c.model, &c.target, &sym).unwrap()
        })
        .collect();
    assert_tensor_close(&all[0].loss, &all[1].loss, 1e-15, "kd-tree vs tensor loss");
    let l = &all[0];
    for i in 0..b {
        let one = |t: &Tensor| t.narrow(0, i, 1);
        let single = estimator_loss(
            &output(&one(&c.pred_r), &one(&c.pred_t), &one(&c.pred_c)),
            &one(&c.points),
            &one(&c.model),
            &one(&c.target),
            &sym[i as usize..i as usize + 1],
            W,
            false,
        )
        .unwrap();
        assert_tensor_close(&one(&l.loss), &single.loss, 1e-15, "loss");
        assert_tensor_close(&one(&l.dis), &single.dis, 1e-15, "dis");
        assert_tensor_close(&one(&l.new_points), &single.new_points, 1e-15, "new_points");
        assert_tensor_close(&one(&l.new_target), &single.new_target, 1e-15, "new_target");
    }
    // Symmetric matching never increases D.
    let add = estimator_loss(&out, &c.points, &c.model, &c.target, &[false; 3], W, false).unwrap();
    for i in [0, 2] {
        assert!(scalar(&l.loss, i) < scalar(&add.loss, i));
    }
    assert_eq!(scalar(&l.loss, 1), scalar(&add.loss, 1));
}

#[test]
fn float32_inputs_work_and_bad_inputs_are_errors() {
    let c = case(70, 2, 10, 8);
    let f = |t: &Tensor| t.to_kind(Kind::Float);
    let out = output(&f(&c.pred_r), &f(&c.pred_t), &f(&c.pred_c));
    let l = estimator_loss(
        &out,
        &f(&c.points),
        &f(&c.model),
        &f(&c.target),
        &[true, false],
        W,
        false,
    )
    .unwrap();
    assert_eq!(l.loss.kind(), Kind::Float);
    assert_eq!(l.loss.size(), [2]);
    let l64 = estimator_loss(
        &output(&c.pred_r, &c.pred_t, &c.pred_c),
        &c.points,
        &c.model,
        &c.target,
        &[true, false],
        W,
        false,
    )
    .unwrap();
    assert_tensor_close(&l.loss, &l64.loss, 1e-6, "f32 vs f64");

    let out64 = output(&c.pred_r, &c.pred_t, &c.pred_c);
    let e = err(estimator_loss(
        &out64,
        &c.points,
        &c.model,
        &c.target,
        &[true],
        W,
        false,
    ));
    assert!(e.contains("symmetric"), "{e}");
    let e = err(estimator_loss(
        &out64,
        &c.points,
        &c.model,
        &c.target.narrow(1, 0, 7),
        &[true, false],
        W,
        false,
    ));
    assert!(e.contains("target"), "{e}");
    let e = err(estimator_loss(
        &out64,
        &f(&c.points),
        &c.model,
        &c.target,
        &[true, false],
        W,
        false,
    ));
    assert!(e.contains("kind"), "{e}");
    let e = err(estimator_loss(
        &out64,
        &c.points,
        &c.model,
        &c.target,
        &[true, false],
        -1.0,
        false,
    ));
    assert!(e.contains("weight"), "{e}");
    let short = output(&c.pred_r.narrow(1, 0, 9), &c.pred_t, &c.pred_c);
    let e = err(estimator_loss(
        &short,
        &c.points,
        &c.model,
        &c.target,
        &[true, false],
        W,
        false,
    ));
    assert!(e.contains("pred_r"), "{e}");
    let bad_delta = RefineDelta {
        dq: Tensor::ones([2, 3], F64),
        dt: Tensor::zeros([2, 3], F64),
    };
    assert!(refiner_loss(&bad_delta, &c.points, &c.model, &c.target, &[false, false]).is_err());
    assert!(nearest_neighbours(&c.points, &c.model.narrow(1, 0, 0), NnSearch::Auto).is_err());
}

// ---- The PyTorch reference (tools/reference/loss_ref.py) ----

#[test]
fn slow_losses_match_the_pytorch_port_of_densefusion() {
    let Some(py) = python() else { return };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/reference/loss_ref.py");
    for (seed, n, m, sym) in [(0, 12, 9, "1,0,1"), (1, 200, 100, "0,1")] {
        let dir = tempfile::tempdir().unwrap();
        let args = [
            "--seed".to_string(),
            seed.to_string(),
            "--n".into(),
            n.to_string(),
            "--m".into(),
            m.to_string(),
            "--sym".into(),
            sym.into(),
            "--w".into(),
            W.to_string(),
            "--out".into(),
            dir.path().display().to_string(),
        ];
        let run = Command::new(&py)
            .arg(&script)
            .args(args)
            .env("PYTHONWARNINGS", "ignore")
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "loss_ref.py failed: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let t = read_case(dir.path());
        let symmetric: Vec<bool> = Vec::<i64>::try_from(&t["symmetric"])
            .unwrap()
            .iter()
            .map(|&s| s == 1)
            .collect();
        let leaves = ["pred_r", "pred_t", "pred_c"].map(|k| t[k].copy().set_requires_grad(true));
        let out = output(&leaves[0], &leaves[1], &leaves[2]);
        let (points, model, target) = (&t["points"], &t["model_points"], &t["target"]);
        for search in METHODS {
            let cfg = EstimatorLossConfig {
                search,
                ..EstimatorLossConfig::new(W, false)
            };
            let est = estimator_loss_with(&cfg, &out, points, model, target, &symmetric).unwrap();
            let tol = 1e-12;
            assert_tensor_close(&est.loss, &t["loss"], tol, "loss");
            assert_tensor_close(&est.dis, &t["dis"], tol, "dis");
            assert_tensor_close(&est.new_points, &t["new_points"], tol, "new_points");
            assert_tensor_close(&est.new_target, &t["new_target"], tol, "new_target");
            for x in &leaves {
                if x.grad().defined() {
                    let _ = x.grad().zero_();
                }
            }
            est.loss.sum(Kind::Double).backward();
            for (x, k) in leaves.iter().zip(["grad_r", "grad_t", "grad_c"]) {
                assert_tensor_close(&x.grad(), &t[k], tol, k);
            }
            let cfg = EstimatorLossConfig {
                refine: true,
                ..cfg
            };
            let frozen =
                estimator_loss_with(&cfg, &out, points, model, target, &symmetric).unwrap();
            assert_tensor_close(&frozen.loss, &t["loss_refine"], tol, "loss_refine");
            assert_tensor_close(&frozen.dis, &t["dis_refine"], tol, "dis_refine");

            let dq = t["dq"].copy().set_requires_grad(true);
            let dt = t["dt"].copy().set_requires_grad(true);
            let delta = RefineDelta {
                dq: dq.shallow_clone(),
                dt: dt.shallow_clone(),
            };
            let r = refiner_loss_with(
                search,
                &delta,
                &est.new_points,
                model,
                &est.new_target,
                &symmetric,
            )
            .unwrap();
            assert_tensor_close(&r.dis, &t["ref_dis"], tol, "ref_dis");
            assert_tensor_close(&r.new_points, &t["ref_new_points"], tol, "ref_new_points");
            assert_tensor_close(&r.new_target, &t["ref_new_target"], tol, "ref_new_target");
            r.dis.sum(Kind::Double).backward();
            assert_tensor_close(&dq.grad(), &t["grad_dq"], tol, "grad_dq");
            assert_tensor_close(&dt.grad(), &t["grad_dt"], tol, "grad_dt");
        }
    }
}
