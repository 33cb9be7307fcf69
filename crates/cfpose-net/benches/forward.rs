//! Estimator + 2 refiner iterations at `paper-ycbv` (N = 1000, a 160x160 crop, one object),
//! the Rust side of the comparison with the PyTorch eager reference
//! (`tools/reference/bench.py`), which this bench runs in the same process tree right after,
//! on the same threads, when the project virtualenv has torch.
//!
//! `cargo bench -p cfpose-net --bench forward [-- --threads T --reps R]`
//! Prints the median ms per sample: colour embedding at the N pixels alone, whole estimator
//! (`infer::estimate_poses`), each refiner step (`infer::refine_poses`), total, at B = 1 and
//! B = 8.

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use cfpose_net::infer::{StageTimes, estimate_poses, refine_poses};
use cfpose_net::model::{ModelConfig, PoseNet, PoseRefineNet};
use common::{arg, median};
use tch::{Device, Kind, Tensor, nn::VarStore};

#[path = "common/mod.rs"]
mod common;

const CROP: i64 = 160;

/// The process's peak resident memory so far (`VmHWM`), MiB.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn main() {
    let threads: usize = arg("--threads", 2);
    let reps: usize = arg("--reps", 10);
    tch::set_num_threads(threads as i32);
    tch::manual_seed(0);
    let cfg = ModelConfig::paper_ycbv();
    let vs = VarStore::new(Device::Cpu);
    let est = PoseNet::new(&vs.root(), &cfg).unwrap();
    let rvs = VarStore::new(Device::Cpu);
    let refiner = PoseRefineNet::new(&rvs.root(), &cfg).unwrap();
    let n = cfg.num_points;
    println!(
        "Rust (tch), paper-ycbv densefusion, {CROP}x{CROP} crop, N = {n}, {threads} threads, median of {reps}"
    );
    for b in [1i64, 8] {
        let img = Tensor::randn([b, 3, CROP, CROP], (Kind::Float, Device::Cpu));
        let pts = Tensor::rand([b, n, 3], (Kind::Float, Device::Cpu)) * 0.2
            + Tensor::from_slice(&[0.0f32, 0.0, 0.8]).view([1, 1, 3]);
        let choose = Tensor::randperm(CROP * CROP, (Kind::Int64, Device::Cpu))
            .narrow(0, 0, n)
            .sort(0, false)
            .0
            .view([1, 1, n])
            .repeat([b, 1, 1]);
        let obj = Tensor::zeros([b], (Kind::Int64, Device::Cpu));
        let (mut colour, mut geometry, mut heads, mut estimator, mut r1, mut r2, mut total) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        tch::no_grad(|| {
            for rep in 0..reps + 2 {
                let mut st = StageTimes::default();
                let t1 = Instant::now();
                let out = estimate_poses(&est, &img, &pts, &choose, &obj, 1, &mut st).unwrap();
                let pose = out.pose;
                let t2 = Instant::now();
                let p1 = refine_poses(&refiner, pose, &pts, &out.emb, &obj, 1).unwrap();
                let t3 = Instant::now();
                let _p2 = refine_poses(&refiner, p1, &pts, &out.emb, &obj, 1).unwrap();
                let t4 = Instant::now();
                if rep >= 2 {
                    let per = |d: std::time::Duration| d.as_secs_f64() * 1e3 / b as f64;
                    let ms = |a: Instant, z: Instant| per(z - a);
                    colour.push(per(st.colour));
                    geometry.push(per(st.geometry));
                    heads.push(per(st.heads));
                    estimator.push(ms(t1, t2));
                    r1.push(ms(t2, t3));
                    r2.push(ms(t3, t4));
                    total.push(ms(t1, t4));
                }
            }
        });
        println!(
            "B = {b}: ms per sample: colour {:.1} | geometry+mmcl {:.1} | heads {:.1} | estimator {:.1} | refine 1 {:.1} | refine 2 {:.1} | total {:.1} | peak RSS {} MiB",
            median(colour),
            median(geometry),
            median(heads),
            median(estimator),
            median(r1),
            median(r2),
            median(total),
            peak_rss_mib().map_or("?".into(), |m| format!("{m:.0}"))
        );
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let py = root.join(".venv/bin/python");
    if py.exists() {
        println!("PyTorch eager reference, same machine, same threads:");
        let status = Command::new(py)
            .arg(root.join("tools/reference/bench.py"))
            .args([
                "--preset",
                "paper-ycbv",
                "--threads",
                &threads.to_string(),
                "--reps",
                &reps.to_string(),
            ])
            .env("PYTHONWARNINGS", "ignore")
            .status();
        if !status.is_ok_and(|s| s.success()) {
            println!("(reference bench failed)");
        }
    } else {
        println!("(no .venv/bin/python: reference not run)");
    }
}
