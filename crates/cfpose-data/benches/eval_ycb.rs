//! A whole YCB-Video test set through `cfpose eval`'s engine: 2,949 keyframes, ~15,000
//! instances of 21 objects with 2,621-point models (the real `points.xyz` when
//! `../shared/data` is present, else synthetic clouds of the same size), with estimates from
//! two error distributions: DenseFusion-like (rotation error up to 0.1 rad, translation up to
//! 5/5/10 mm; mean ADD-S about 5 mm) and a poor estimator (0.15 rad, 10/10/20 mm; about 14 mm).
//! Exact nearest-neighbour search costs more the farther the estimate is.
//!
//! `cargo bench -p cfpose-data --bench eval_ycb` — prints seconds and instances per second
//! for the YCB table's metrics (ADD, ADD-S) and for everything (plus MSSD, MSPD), and the
//! brute-force ADD-S peer on a sample. Target: the YCB metrics in under 10 s.

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cfpose_data::eval::{EvalConfig, Metric, evaluate};
use cfpose_data::mesh::{LengthUnit, load_points_xyz};
use cfpose_data::{Dataset, DatasetFormat, Estimate, FrameInfo, GtInstance, ObjectInfo, Target};
use cfpose_geom::metrics::{AdiDirection, adi_brute_force};
use cfpose_geom::pose::axis_angle;
use cfpose_geom::{Intrinsics, Pose, Symmetries};
use nalgebra::Vector3;

const KEYFRAMES: u32 = 2949;
const OBJECTS: u32 = 21;
const POINTS: usize = 2621;
/// ~5.1 objects per keyframe, as YCB-Video's test set (15,000 / 2,949).
const INSTANCES_PER_FRAME: u32 = 5;
/// The BOP ycbv symmetric objects.
const SYMMETRIC: [u32; 8] = [1, 13, 14, 16, 18, 19, 20, 21];
/// (max rotation error rad, max x/y translation error m; z gets twice) per scenario.
const ERRORS: [(f64, f64); 2] = [(0.1, 0.005), (0.15, 0.01)];
const SCENARIOS: [&str; 2] = ["DenseFusion-like estimates", "poor estimates"];

/// A small deterministic generator (xorshift), so the bench needs no extra crates.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

fn model_files(dir: &Path, rng: &mut Rng) -> Vec<PathBuf> {
    let shared =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ycbv_sample/models");
    let mut real: Vec<PathBuf> = std::fs::read_dir(&shared)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.path().join("points.xyz"))
                .filter(|p| p.exists())
                .collect()
        })
        .unwrap_or_default();
    real.sort();
    if real.len() == OBJECTS as usize {
        println!("models: the real YCB-Video points.xyz files");
        return real;
    }
    println!("models: synthetic 2621-point clouds (../shared/data absent)");
    (0..OBJECTS)
        .map(|i| {
            let path = dir.join(format!("obj{i}.xyz"));
            let text: String = (0..POINTS)
                .map(|_| {
                    format!(
                        "{} {} {}\n",
                        rng.range(-0.08, 0.08),
                        rng.range(-0.05, 0.05),
                        rng.range(-0.03, 0.03)
                    )
                })
                .collect();
            std::fs::write(&path, text).expect("write model");
            path
        })
        .collect()
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let files = model_files(dir.path(), &mut rng);
    let mut objects = BTreeMap::new();
    for (i, path) in files.iter().enumerate() {
        let obj_id = i as u32 + 1;
        objects.insert(
            obj_id,
            ObjectInfo {
                obj_id,
                name: format!("obj{obj_id}"),
                diameter_m: 0.2,
                symmetries: Symmetries::default(),
                symmetric: SYMMETRIC.contains(&obj_id),
                eval_model_path: path.clone(),
                eval_model_unit: LengthUnit::Metre,
                mesh_path: None,
            },
        );
    }
    let k = Intrinsics::new(1066.778, 1067.487, 312.9869, 241.3109).expect("K");
    let mut frames = Vec::new();
    let mut targets = Vec::new();
    let mut estimates: [Vec<Estimate>; 2] = [Vec::new(), Vec::new()];
    for im_id in 0..KEYFRAMES {
        let mut instances = Vec::new();
        for j in 0..INSTANCES_PER_FRAME {
            let obj_id = (im_id * 7 + j * 5) % OBJECTS + 1;
            if instances.iter().any(|g: &GtInstance| g.obj_id == obj_id) {
                continue;
            }
            let axis = [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ];
            let pose = Pose::new(
                axis_angle(axis, rng.range(0.0, 3.1)),
                Vector3::new(
                    rng.range(-0.2, 0.2),
                    rng.range(-0.15, 0.15),
                    rng.range(0.6, 1.2),
                ),
            );
            for (scenario, &(max_angle, max_shift)) in ERRORS.iter().enumerate() {
                let eaxis = [
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                ];
                let est = Pose::new(
                    axis_angle(eaxis, rng.range(0.0, max_angle)) * pose.r,
                    pose.t
                        + Vector3::new(
                            rng.range(-max_shift, max_shift),
                            rng.range(-max_shift, max_shift),
                            rng.range(-2.0 * max_shift, 2.0 * max_shift),
                        ),
                );
                estimates[scenario].push(Estimate {
                    scene_id: 48,
                    im_id,
                    obj_id,
                    score: 1.0,
                    pose: est,
                    time_s: -1.0,
                });
            }
            targets.push(Target {
                scene_id: 48,
                im_id,
                obj_id,
                inst_count: 1,
            });
            instances.push(GtInstance::new(obj_id, instances.len(), pose));
        }
        frames.push(FrameInfo {
            scene_id: 48,
            im_id,
            intrinsics: k,
            depth_scale_mm: 0.1,
            width: 640,
            height: 480,
            rgb_path: PathBuf::new(),
            depth_path: None,
            label_path: None,
            instances,
            rois: vec![],
        });
    }
    let dataset = Dataset {
        root: dir.path().to_path_buf(),
        format: DatasetFormat::Ycbv,
        split: "keyframe".into(),
        objects,
        frames,
        targets,
    };
    println!(
        "{} keyframes, {} instances, {} threads",
        KEYFRAMES,
        estimates[0].len(),
        rayon::current_num_threads()
    );
    let pts = load_points_xyz(&files[0]).expect("points");
    let model = cfpose_geom::ModelPoints::new(pts.clone(), None).expect("model");
    for (scenario, ests) in estimates.iter().enumerate() {
        println!("-- {}", SCENARIOS[scenario]);
        for (name, metrics) in [
            ("ADD + ADD-S (YCB table)", vec![Metric::Add, Metric::Adi]),
            ("all (ADD, ADD-S, MSSD, MSPD)", Metric::ALL.to_vec()),
        ] {
            let cfg = EvalConfig {
                metrics: metrics.into_iter().collect(),
                ..EvalConfig::default()
            };
            let t = Instant::now();
            let ev = evaluate(&dataset, ests, Path::new("bench"), &cfg).expect("evaluate");
            let s = t.elapsed().as_secs_f64();
            let mean_adi =
                ev.records.iter().map(|r| r.adi_m).sum::<f64>() / ev.records.len() as f64;
            println!(
                "{name}: {:.2} s for {} instances = {:.0} instances/s, mean ADD-S {:.1} mm (model loading included)",
                s,
                ev.records.len(),
                ev.records.len() as f64 / s,
                mean_adi * 1e3
            );
        }
        // One core: the k-d tree ADD-S against the brute-force peer, on the first object's
        // model with each estimate's own GT pose.
        let pairs: Vec<(Pose, Pose)> = ests
            .iter()
            .map(|e| {
                let f = &dataset.frames[e.im_id as usize];
                let g = f
                    .instances
                    .iter()
                    .find(|g| g.obj_id == e.obj_id)
                    .expect("gt")
                    .pose;
                (e.pose, g)
            })
            .collect();
        let t = Instant::now();
        let mut acc = 0.0;
        for (e, g) in &pairs {
            acc += cfpose_geom::metrics::adi(e, g, &model, AdiDirection::GtToEst);
        }
        let tree = t.elapsed().as_secs_f64() / pairs.len() as f64;
        let sample = 50;
        let t = Instant::now();
        let mut acc_b = 0.0;
        for (e, g) in pairs.iter().take(sample) {
            acc_b += adi_brute_force(e, g, &pts, AdiDirection::GtToEst);
        }
        let brute = t.elapsed().as_secs_f64() / sample as f64;
        println!(
            "one core: k-d tree ADD-S {:.3} ms/evaluation ({:.0}/s), brute force {:.2} ms ({:.0}/s): {:.1}x (checksums {:.3} {:.3})",
            tree * 1e3,
            1.0 / tree,
            brute * 1e3,
            1.0 / brute,
            brute / tree,
            acc,
            acc_b
        );
    }
}
