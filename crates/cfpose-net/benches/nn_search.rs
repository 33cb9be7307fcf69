//! The ADD-S matching of the estimator loss (`reference_spec.md` §9): every one of the N·M
//! predicted points of a sample against its M target points. Compares the loss's two
//! nearest-neighbour methods, the host k-d tree and the chunked brute force on the tensors'
//! device, plus `cfpose_geom::kdtree::KdTree` (distances only, so not usable by the loss) as a
//! yardstick; then the whole estimator loss, forward and backward, with each method and with
//! plain ADD.
//!
//! `cargo bench -p cfpose-net --bench nn_search [-- --threads T --reps R --device cpu|cuda]`
//! Prints the median ms per sample (B = 1) at the small preset's N = 200 with M = 200 and 500,
//! LineMOD's N = M = 500 and YCB's N = 1000, M = 500, for hypotheses near the ground truth
//! (a trained estimator) and far from it (early training).

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::time::Instant;

use cfpose_net::loss::{EstimatorLossConfig, NnSearch, estimator_loss_with, nearest_neighbours};
use cfpose_net::model::PoseNetOutput;
use cfpose_net::model::quaternion_to_matrix;
use tch::{Device, Kind, Tensor};

/// (N hypotheses, M model points).
const SIZES: [(i64, i64); 4] = [(200, 200), (200, 500), (500, 500), (1000, 500)];
/// Hypothesis spread around the ground truth: (label, quaternion noise, translation noise m).
const REGIMES: [(&str, f64, f64); 2] = [("near", 0.05, 0.01), ("far", 1.0, 0.05)];

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn arg<T: std::str::FromStr>(name: &str, default: T) -> T {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn time_ms(reps: usize, device: Device, mut f: impl FnMut()) -> f64 {
    f();
    let v = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            if let Device::Cuda(_) = device {
                tch::Cuda::synchronize(0);
            }
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(v)
}

struct Case {
    out: PoseNetOutput,
    points: Tensor,
    model: Tensor,
    target: Tensor,
}

/// A 0.2 m object at 0.8 m; N hypotheses spread around its pose by (`q_noise`, `t_noise`).
fn case(n: i64, m: i64, q_noise: f64, t_noise: f64, device: Device) -> Case {
    let opts = (Kind::Float, device);
    let model = (Tensor::rand([1, m, 3], opts) - 0.5) * 0.2;
    let rot = quaternion_to_matrix(&Tensor::randn([1, 4], opts));
    let trans = Tensor::from_slice(&[0.0f32, 0.0, 0.8])
        .to_device(device)
        .view([1, 1, 3]);
    let target = model.bmm(&rot.transpose(1, 2)) + &trans;
    let points = target
        .narrow(1, 0, n.min(m))
        .repeat([1, (n + m - 1) / m, 1])
        .narrow(1, 0, n);
    // Hypotheses: the ground-truth quaternion plus noise (the loss renormalises it).
    let q_gt = matrix_to_quaternion(&rot); // [1, 4]
    let pred_r = q_gt.unsqueeze(1).repeat([1, n, 1]) + Tensor::randn([1, n, 4], opts) * q_noise;
    let pred_t = &trans - &points + Tensor::randn([1, n, 3], opts) * t_noise;
    let pred_c = Tensor::rand([1, n, 1], opts) * 0.8 + 0.1;
    Case {
        out: PoseNetOutput {
            pred_r: pred_r.set_requires_grad(true),
            pred_t: pred_t.set_requires_grad(true),
            pred_c: pred_c.set_requires_grad(true),
            emb: Tensor::zeros([1, 32, n], opts),
        },
        points,
        model,
        target,
    }
}

/// (w, x, y, z) of a rotation matrix [1, 3, 3] (trace method; the bench's rotations are
/// random, so the w-dominant branch suffices unless the trace is near −1).
fn matrix_to_quaternion(r: &Tensor) -> Tensor {
    let v: Vec<f64> =
        Vec::try_from(&r.to_kind(Kind::Double).to_device(Device::Cpu).view([-1])).unwrap();
    let tr = v[0] + v[4] + v[8];
    let q = if tr > -0.9 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            s / 4.0,
            (v[7] - v[5]) / s,
            (v[2] - v[6]) / s,
            (v[3] - v[1]) / s,
        ]
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    Tensor::from_slice(&q.map(|x| x as f32))
        .to_device(r.device())
        .view([1, 4])
}

/// The loss's query set: pred_ij = R_i m_j + p_i + t_i in point-major order, [1, M·N, 3].
fn queries(c: &Case) -> Tensor {
    tch::no_grad(|| {
        let s = c.out.pred_r.size();
        let (n, m) = (s[1], c.model.size()[1]);
        let rot = quaternion_to_matrix(&c.out.pred_r.view([n, 4])).view([1, n, 3, 3]);
        let pred = c.model.unsqueeze(1).matmul(&rot.transpose(2, 3))
            + (&c.points + &c.out.pred_t).unsqueeze(2); // [1, N, M, 3]
        pred.transpose(1, 2).reshape([1, m * n, 3])
    })
}

fn main() {
    let threads: i32 = arg("--threads", 2);
    let reps: usize = arg("--reps", 7);
    let device = match arg("--device", "cpu".to_string()).as_str() {
        "cuda" => Device::Cuda(0),
        _ => Device::Cpu,
    };
    tch::set_num_threads(threads);
    tch::manual_seed(0);
    let kd_threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    println!(
        "ADD-S matching, B = 1, {device:?}, libtorch {threads} threads, k-d tree up to {kd_threads} threads, median of {reps} (ms)"
    );
    println!(
        "{:>5} {:>4} {:>5} | {:>9} {:>9} {:>9} | {:>11} {:>11} {:>9}",
        "N", "M", "poses", "kd-tree", "tensor", "geom-kd*", "loss kd", "loss tensor", "loss ADD"
    );
    for (n, m) in SIZES {
        for (label, q_noise, t_noise) in REGIMES {
            let c = case(n, m, q_noise, t_noise, device);
            let q = queries(&c);
            let nn = |search| {
                time_ms(reps, device, || {
                    let _ = nearest_neighbours(&q, &c.target, search).unwrap();
                })
            };
            let (t_kd, t_tensor) = (nn(NnSearch::KdTree), nn(NnSearch::Tensor));
            // Distances only, single thread: the yardstick for the loss's index tree.
            let host: Vec<f64> =
                Vec::try_from(&q.to_kind(Kind::Double).to_device(Device::Cpu).view([-1])).unwrap();
            let refs: Vec<f64> = Vec::try_from(
                &c.target
                    .to_kind(Kind::Double)
                    .to_device(Device::Cpu)
                    .view([-1]),
            )
            .unwrap();
            let refs: Vec<[f64; 3]> = refs.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
            let t_geom = time_ms(reps, device, || {
                let tree = cfpose_geom::kdtree::KdTree::new(&refs);
                let s: f64 = host
                    .chunks_exact(3)
                    .map(|p| tree.nearest_sq(&[p[0], p[1], p[2]]))
                    .sum();
                std::hint::black_box(s);
            });
            let loss = |search, symmetric: bool| {
                let cfg = EstimatorLossConfig {
                    search,
                    ..EstimatorLossConfig::new(0.015, false)
                };
                time_ms(reps, device, || {
                    let l = estimator_loss_with(
                        &cfg,
                        &c.out,
                        &c.points,
                        &c.model,
                        &c.target,
                        &[symmetric],
                    )
                    .unwrap();
                    l.loss.sum(Kind::Float).backward();
                })
            };
            println!(
                "{n:>5} {m:>4} {label:>5} | {t_kd:>9.2} {t_tensor:>9.2} {t_geom:>9.2} | {:>11.2} {:>11.2} {:>9.2}",
                loss(NnSearch::KdTree, true),
                loss(NnSearch::Tensor, true),
                loss(NnSearch::Auto, false),
            );
        }
    }
    println!("* cfpose_geom::kdtree::KdTree: distances only, one thread, tree build included");
    println!("  loss columns: forward + backward of the summed estimator loss (ADD-S, or ADD)");
}
