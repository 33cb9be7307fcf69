//! The ADD-S matching of the estimator loss (`reference_spec.md` §9): every one of the N·M
//! predicted points of a sample against its M target points. Compares the loss's two
//! nearest-neighbour methods, the host k-d tree and the chunked brute force on the tensors'
//! device, plus `cfpose_geom::kdtree::KdTree` (distances only, so not usable by the loss) as a
//! yardstick; then the whole estimator loss, forward and backward, with each method and with
//! plain ADD.
//!
//! `cargo bench -p cfpose-net --bench nn_search [-- FILTER]`, libtorch threads from
//! `CFPOSE_BENCH_THREADS` (default 2), the device from `CFPOSE_BENCH_DEVICE` (`cpu` or
//! `cuda`). Criterion reports the time per sample (B = 1) of each method, in groups
//! `nn_search/N{n}_M{m}_{near|far}`, at the small preset's N = 200 with M = 200 and 500,
//! LineMOD's N = M = 500 and YCB's N = 1000, M = 500, for hypotheses near the ground truth
//! (a trained estimator) and far from it (early training). `geom-kd` is
//! `cfpose_geom::kdtree::KdTree` (distances only, one thread, tree build included); the `loss`
//! entries are forward + backward of the summed estimator loss (ADD-S, or ADD).

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::time::Duration;

use cfpose_net::loss::{EstimatorLossConfig, NnSearch, estimator_loss_with, nearest_neighbours};
use cfpose_net::model::PoseNetOutput;
use cfpose_net::model::quaternion_to_matrix;
use criterion::{Criterion, criterion_group, criterion_main};
use tch::{Device, Kind, Tensor};

/// (N hypotheses, M model points).
const SIZES: [(i64, i64); 4] = [(200, 200), (200, 500), (500, 500), (1000, 500)];
/// Hypothesis spread around the ground truth: (label, quaternion noise, translation noise m).
const REGIMES: [(&str, f64, f64); 2] = [("near", 0.05, 0.01), ("far", 1.0, 0.05)];

/// Repetitions per method: criterion's minimum, the slowest losses take ~0.1 s each.
const SAMPLES: usize = 10;
const WARM_UP: Duration = Duration::from_millis(500);
const MEASUREMENT: Duration = Duration::from_secs(2);

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Waits for the device, so that a CUDA kernel's time lands in its own iteration.
fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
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

fn nn_search(cr: &mut Criterion) {
    let threads: i32 = env_or("CFPOSE_BENCH_THREADS", 2);
    let device = match env_or("CFPOSE_BENCH_DEVICE", "cpu".to_string()).as_str() {
        "cuda" => Device::Cuda(0),
        _ => Device::Cpu,
    };
    tch::set_num_threads(threads);
    tch::manual_seed(0);
    for (n, m) in SIZES {
        for (label, q_noise, t_noise) in REGIMES {
            let c = case(n, m, q_noise, t_noise, device);
            let q = queries(&c);
            let mut group = cr.benchmark_group(format!("nn_search/N{n}_M{m}_{label}"));
            group
                .sample_size(SAMPLES)
                .warm_up_time(WARM_UP)
                .measurement_time(MEASUREMENT);
            for (name, search) in [("kd-tree", NnSearch::KdTree), ("tensor", NnSearch::Tensor)] {
                group.bench_function(name, |b| {
                    b.iter(|| {
                        let _ = nearest_neighbours(&q, &c.target, search).unwrap();
                        sync(device);
                    });
                });
            }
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
            group.bench_function("geom-kd", |b| {
                b.iter(|| {
                    let tree = cfpose_geom::kdtree::KdTree::new(&refs);
                    let s: f64 = host
                        .chunks_exact(3)
                        .map(|p| tree.nearest_sq(&[p[0], p[1], p[2]]))
                        .sum();
                    std::hint::black_box(s);
                });
            });
            for (name, search, symmetric) in [
                ("loss kd", NnSearch::KdTree, true),
                ("loss tensor", NnSearch::Tensor, true),
                ("loss ADD", NnSearch::Auto, false),
            ] {
                let cfg = EstimatorLossConfig {
                    search,
                    ..EstimatorLossConfig::new(0.015, false)
                };
                group.bench_function(name, |b| {
                    b.iter(|| {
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
                        sync(device);
                    });
                });
            }
            group.finish();
        }
    }
}

criterion_group!(benches, nn_search);
criterion_main!(benches);
