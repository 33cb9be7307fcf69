//! ADD-S throughput on YCB-size models (2,621 points): `cargo bench -p cfpose-geom --bench metrics`.
//!
//! The target is >= 2,000 pose evaluations per second on the 2-core machine; the
//! brute-force O(n^2) search is measured beside the k-d tree as the peer.

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use cfpose_geom::metrics::{AdiDirection, add, adi, adi_brute_force};
use cfpose_geom::pose::axis_angle;
use cfpose_geom::{ModelPoints, Pose, Vec3};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N_POINTS: usize = 2621;

/// A box-like surface sample of the size of a YCB object (18 x 9 x 4 cm).
fn model_points(rng: &mut ChaCha8Rng) -> Vec<Vec3> {
    (0..N_POINTS)
        .map(|_| {
            let mut p: Vec3 = [
                rng.random_range(-0.09..0.09),
                rng.random_range(-0.045..0.045),
                rng.random_range(-0.02..0.02),
            ];
            let face = rng.random_range(0..3);
            p[face] = p[face].signum() * [0.09, 0.045, 0.02][face];
            p
        })
        .collect()
}

/// Estimates a few mm and degrees off the GT, like a working pose estimator's.
fn estimates(rng: &mut ChaCha8Rng, gt: &Pose, n: usize) -> Vec<Pose> {
    (0..n)
        .map(|_| {
            let axis = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ];
            let r = axis_angle(axis, rng.random_range(0.0..0.15)) * gt.r;
            let dt = Vector3::new(
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.02..0.02),
            );
            Pose::new(r, gt.t + dt)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pts = model_points(&mut rng);
    let model = ModelPoints::new(pts.clone(), None).expect("model");
    let gt = Pose::new(
        axis_angle([0.2, 0.9, 0.1], 1.0),
        Vector3::new(0.05, -0.02, 0.8),
    );
    let est = estimates(&mut rng, &gt, 64);

    let mut g = c.benchmark_group("adi_2621");
    g.sample_size(20);
    g.bench_function("kd_tree_gt_to_est", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % est.len();
            adi(&est[i], &gt, &model, AdiDirection::GtToEst)
        })
    });
    // The same queries (GT-posed points mapped into the estimate's model frame, in our leaf
    // order) against kiddo 6.3's ImmutableKdTree, the crate we replaced.
    let kiddo_tree =
        kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(model.points()).expect("kiddo tree");
    g.bench_function("kiddo_gt_to_est", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % est.len();
            let rel = est[i].inverse().compose(&gt);
            let sum: f64 = model
                .points()
                .iter()
                .map(|p| {
                    kiddo_tree
                        .query(&rel.transform(p))
                        .nearest_one::<kiddo::SquaredEuclidean<f64>>()
                        .execute()
                        .distance
                        .sqrt()
                })
                .sum();
            sum / model.points().len() as f64
        })
    });
    g.bench_function("brute_force_gt_to_est", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % est.len();
            adi_brute_force(&est[i], &gt, &pts, AdiDirection::GtToEst)
        })
    });
    g.bench_function("add", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % est.len();
            add(&est[i], &gt, &pts)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
