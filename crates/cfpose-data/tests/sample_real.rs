//! The sample builder end to end: on a synthetic BOP dataset generated here, and on the real
//! YCB-Video sample frames of `shared/data` (skipped with a printed reason when absent).
//!
//! The geometric check: every cloud point is a back-projected depth pixel of the object, so
//! it must lie on the model's surface under the GT pose (plus the sample's translation
//! noise). That ties together intrinsics, depth scale, mask, pose and unit conventions.
//!
//! Run with `cargo test -p cfpose-data --test sample_real`.

// A test file: helpers outside `#[test]` functions may panic on bad data too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::Arc;

use cfpose_data::mesh::{Mesh, load_mesh};
use cfpose_data::sample::augment::Background;
use cfpose_data::sample::{
    Augment, CropMode, Loader, LoaderConfig, Sample, SampleConfig, SampleOutcome, SampleSet,
    SampleSetConfig, SyntheticFrames, YCBV_NUM_POINTS, snapped_size,
};
use cfpose_data::synth::{
    self, OutputMode, SensorConfig, SynthConfig, builtin_synth_objects, default_intrinsics,
};
use cfpose_data::{Dataset, DatasetFormat};
use cfpose_geom::kdtree::KdTree;
use cfpose_geom::{Pose, Vec3};
use cfpose_testkit::shared_data;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N: usize = 300;
const M: usize = 200;
/// Surface points sampled per model for the nearest-neighbour check.
const SURFACE_POINTS: usize = 40_000;
/// Median distance of a sample's cloud points to the GT-posed surface, synthetic data with an
/// ideal sensor (measured: 0.45 mm typical, 0.66 mm worst; 2 % too large a row coordinate
/// gives ~2.5 mm).
const SYNTH_MEDIAN_MAX_M: f64 = 0.0015;
/// The same on real YCB-Video frames against the 2621 `points.xyz` points (sensor noise,
/// sparse points; measured: 2.1 mm typical, 4.3 mm worst).
const YCB_MEDIAN_MAX_M: f64 = 0.01;
/// Bound on the median over the YCB-Video samples of their medians.
const YCB_TYPICAL_MAX_M: f64 = 0.003;
/// Samples with fewer valid pixels are too noisy to judge one by one.
const MIN_PIXELS_TO_JUDGE: usize = 100;

fn synth_dataset(dir: &Path) -> Dataset {
    let (width, height) = (320, 240);
    let cfg = SynthConfig {
        width,
        height,
        intrinsics: default_intrinsics(width, height),
        scenes: 2,
        frames_per_scene: 3,
        seed: 11,
        split: "train".into(),
        objects_per_frame: (3, 4),
        distractors: (0, 1),
        // No depth noise: the geometric check can then be tight enough to catch a wrong
        // pixel convention of a few pixels.
        sensor: SensorConfig::ideal(),
        ..SynthConfig::default()
    };
    let root = dir.join("ds");
    synth::generate(
        &root,
        &builtin_synth_objects(),
        &cfg,
        OutputMode::Create,
        &|| {},
    )
    .unwrap();
    Dataset::open(&root, None, "train", None).unwrap()
}

/// Area-weighted random points on a mesh's triangles (the vertices when it has none).
fn surface_points(mesh: &Mesh, n: usize) -> Vec<Vec3> {
    if mesh.faces.is_empty() {
        return mesh.vertices_m.clone();
    }
    let v = &mesh.vertices_m;
    let area = |f: &[u32; 3]| {
        let (a, b, c) = (v[f[0] as usize], v[f[1] as usize], v[f[2] as usize]);
        let (u, w) = (sub(b, a), sub(c, a));
        let cr = [
            u[1] * w[2] - u[2] * w[1],
            u[2] * w[0] - u[0] * w[2],
            u[0] * w[1] - u[1] * w[0],
        ];
        0.5 * (cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]).sqrt()
    };
    let cum: Vec<f64> = mesh
        .faces
        .iter()
        .scan(0.0, |acc, f| {
            *acc += area(f);
            Some(*acc)
        })
        .collect();
    let total = *cum.last().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    (0..n)
        .map(|_| {
            let x = rng.random_range(0.0..total);
            let f = mesh.faces[cum.partition_point(|&c| c < x).min(cum.len() - 1)];
            let (mut s, mut t): (f64, f64) = (rng.random(), rng.random());
            if s + t > 1.0 {
                (s, t) = (1.0 - s, 1.0 - t);
            }
            let (a, b, c) = (v[f[0] as usize], v[f[1] as usize], v[f[2] as usize]);
            std::array::from_fn(|k| a[k] + s * (b[k] - a[k]) + t * (c[k] - a[k]))
        })
        .collect()
}

fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median distance of the sample's cloud (minus its translation noise) to the model under
/// the GT pose.
fn cloud_to_model_median(s: &Sample, model_points: &[Vec3]) -> f64 {
    let pose: Pose = s.pose.unwrap();
    let tree = KdTree::new(&pose.transform_all(model_points));
    let d: Vec<f64> = s
        .cloud_m
        .iter()
        .map(|p| {
            let q: Vec3 = std::array::from_fn(|k| f64::from(p[k] - s.add_t_m[k]));
            tree.nearest_sq(&q).sqrt()
        })
        .collect();
    median(d)
}

/// Checks every judged sample of `set` against the surface; returns how many were judged
/// and the median of the samples' medians.
fn check_geometry(
    set: &SampleSet,
    surfaces: &dyn Fn(u32) -> Vec<Vec3>,
    max_m: f64,
    epoch: u64,
) -> (usize, f64) {
    let mut judged = 0;
    let mut all = Vec::new();
    for i in 0..set.len() {
        let SampleOutcome::Sample(s) = set.get(i, epoch).unwrap() else {
            continue;
        };
        assert_eq!(s.cloud_m.len(), set.config().sample.num_points);
        assert_eq!(s.choose.len(), s.cloud_m.len());
        let (h, w) = s.crop_hw;
        assert_eq!(s.image.len(), 3 * (h * w) as usize);
        assert!(s.choose.iter().all(|&c| c >= 0 && c < i64::from(h * w)));
        // The target is the model points under the GT pose, plus the same noise as the cloud.
        let pose = s.pose.unwrap();
        for (m, t) in s.model_points_m.iter().zip(&s.target_m) {
            let want = pose.transform(&m.map(f64::from));
            for k in 0..3 {
                assert!((f64::from(t[k] - s.add_t_m[k]) - want[k]).abs() < 1e-5);
            }
        }
        let med = cloud_to_model_median(&s, &surfaces(s.obj_id));
        all.push(med);
        if s.num_valid >= MIN_PIXELS_TO_JUDGE {
            judged += 1;
            assert!(
                med < max_m,
                "scene {} im {} obj {}: median cloud-to-model distance {:.4} m ({} valid px)",
                s.id.scene_id,
                s.id.im_id,
                s.obj_id,
                med,
                s.num_valid
            );
        }
    }
    let worst = all.iter().copied().fold(0.0, f64::max);
    let typical = median(all.clone());
    println!(
        "{} samples, {judged} judged, median of medians {:.2} mm, worst {:.2} mm",
        all.len(),
        typical * 1e3,
        worst * 1e3
    );
    (judged, typical)
}

fn synth_surfaces(ds: &Dataset) -> impl Fn(u32) -> Vec<Vec3> + '_ {
    move |obj_id| {
        let info = &ds.objects[&obj_id];
        surface_points(
            &load_mesh(&info.eval_model_path, info.eval_model_unit).unwrap(),
            SURFACE_POINTS,
        )
    }
}

fn eval_config(crop: CropMode) -> SampleSetConfig {
    let sample = SampleConfig {
        crop,
        ..SampleConfig::reference(N, M)
    };
    SampleSetConfig::reference(DatasetFormat::Bop, sample, false)
}

fn train_config(crop: CropMode) -> SampleSetConfig {
    let mut cfg = SampleSetConfig::reference(DatasetFormat::Bop, eval_config(crop).sample, true);
    cfg.seed = 3;
    cfg
}

#[test]
fn synthetic_clouds_lie_on_the_posed_model() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synth_dataset(dir.path());
    let surfaces_ds = ds.clone();
    let surfaces = synth_surfaces(&surfaces_ds);
    for crop in [CropMode::Reference, CropMode::Resize { size: 80 }] {
        let set = SampleSet::new(ds.clone(), eval_config(crop)).unwrap();
        assert!(set.len() >= 12, "{} items", set.len());
        assert!(check_geometry(&set, &surfaces, SYNTH_MEDIAN_MAX_M, 0).0 >= 8);
        // Training: occluders, jitter and translation noise change nothing geometric.
        let set = SampleSet::new(ds.clone(), train_config(crop)).unwrap();
        // One item per frame there, so several epochs.
        let judged: usize = (1..=4)
            .map(|epoch| check_geometry(&set, &surfaces, SYNTH_MEDIAN_MAX_M, epoch).0)
            .sum();
        assert!(judged >= 16, "{judged}");
    }
}

fn collect(set: &Arc<SampleSet>, workers: usize, epoch: u64) -> Vec<cfpose_data::sample::Batch> {
    let loader = Loader::new(
        set.clone(),
        LoaderConfig {
            batch_size: 3,
            workers,
            prefetch_batches: 2,
            shuffle: true,
            drop_last: false,
            seed: 9,
        },
    )
    .unwrap();
    let batches: Vec<_> = loader.epoch(epoch).map(Result::unwrap).collect();
    assert_eq!(batches.len(), loader.num_batches());
    batches
}

#[test]
fn loader_is_deterministic_for_any_worker_count() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synth_dataset(dir.path());
    let set = Arc::new(SampleSet::new(ds, train_config(CropMode::Reference)).unwrap());
    let serial = collect(&set, 0, 0);
    assert_eq!(collect(&set, 1, 0), serial);
    assert_eq!(collect(&set, 2, 0), serial);
    // Every item once per epoch, shuffled; another epoch, another order and other noise.
    let mut seen: Vec<usize> = serial.iter().flat_map(|b| b.indices.clone()).collect();
    assert_ne!(seen, (0..set.len()).collect::<Vec<_>>());
    seen.sort_unstable();
    assert_eq!(seen, (0..set.len()).collect::<Vec<_>>());
    // Dropping an epoch early stops its workers (no hang), and a new epoch starts clean.
    let loader = Loader::new(set.clone(), LoaderConfig::default()).unwrap();
    let first = loader.epoch(0).next().unwrap().unwrap();
    assert_eq!(first.len(), 1);
    // A resumed epoch gives the same batches from where it starts.
    let full: Vec<_> = loader.epoch(0).map(Result::unwrap).collect();
    let resumed: Vec<_> = loader.epoch_from(0, 2).map(Result::unwrap).collect();
    assert_eq!(resumed, full[2..]);
    let next = collect(&set, 2, 1);
    assert_ne!(next, serial);
    // Training items are frames; each epoch draws one of the frame's objects.
    assert_eq!(set.len(), set.dataset().frames.len());
    let objects_seen: std::collections::BTreeSet<(u32, u32, Option<usize>)> = (0..8)
        .filter_map(|epoch| set.get(0, epoch).unwrap().sample())
        .map(|s| (s.id.scene_id, s.id.im_id, s.id.gt_index))
        .collect();
    assert!(objects_seen.len() > 1, "{objects_seen:?}");
    // Reference crops: a batch shares the largest snapped size of its items.
    for b in &serial {
        let (h, w) = b.crop_hw().unwrap();
        assert!(h % 40 == 0 || h == 240, "{h}");
        assert!(w % 40 == 0 || w == 320, "{w}");
        assert_eq!(b.images().len(), b.len() * 3 * (h * w) as usize);
        assert_eq!(b.clouds_m().len(), b.len() * N * 3);
        assert_eq!(b.targets_m().len(), b.len() * M * 3);
        // ... the largest height and width of the items' own reference crops.
        let own = b
            .indices
            .iter()
            .filter_map(|&i| set.get(i, 0).unwrap().sample())
            .map(|s| s.crop_hw)
            .reduce(|x, y| (x.0.max(y.0), x.1.max(y.1)));
        assert_eq!(own, Some((h, w)));
        assert!(b.samples.iter().all(|s| s.crop_hw == (h, w)));
    }
    // A batch of one is exactly the single sample.
    let one = set.get(serial[0].indices[0], 0).unwrap().sample().unwrap();
    let again = set.get_batch(&serial[0].indices[..1], 0).unwrap();
    assert_eq!(again.samples[0], one);
    let (h, w) = one.crop_hw;
    let own = snapped_size(&one.crop, 320, 240);
    assert_eq!((h, w), own, "a single sample keeps its reference crop");
}

#[test]
fn augmentation_layers_touch_only_what_they_should() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synth_dataset(dir.path());
    let plain = SampleSet::new(ds.clone(), eval_config(CropMode::Reference)).unwrap();
    // Procedural background on every frame, nothing else: object pixels keep their colour.
    let mut cfg = eval_config(CropMode::Reference);
    cfg.synthetic = SyntheticFrames::All;
    cfg.augment = Some(Augment {
        jitter: None,
        translation_noise_m: 0.0,
        occluder: None,
        background: Background::Procedural,
        synthetic_rgb_noise_sigma: 0.0,
        segment_masks: 0.0,
    });
    let bg = SampleSet::new(ds.clone(), cfg).unwrap();
    let mut changed = 0;
    for i in 0..plain.len() {
        let (Some(a), Some(b)) = (
            plain.get(i, 0).unwrap().sample(),
            bg.get(i, 0).unwrap().sample(),
        ) else {
            continue;
        };
        assert_eq!(a.choose, b.choose);
        assert_eq!(a.cloud_m, b.cloud_m);
        let n = a.image.len() / 3;
        for &c in &a.choose {
            for ch in 0..3 {
                let k = ch * n + c as usize;
                assert_eq!(a.image[k], b.image[k]);
            }
        }
        changed += usize::from(a.image != b.image);
    }
    assert!(changed > 0, "the background never changed");

    // Occluders only: fewer (never more) valid pixels, and some frames do get occluded.
    let mut cfg = train_config(CropMode::Reference);
    let aug = cfg.augment.as_mut().unwrap();
    aug.jitter = None;
    aug.translation_noise_m = 0.0;
    let occ = SampleSet::new(ds, cfg).unwrap();
    let plain_train = SampleSet::new(occ.dataset().clone(), {
        let mut c = occ.config().clone();
        c.augment = None;
        c
    })
    .unwrap();
    let (mut occluded, mut compared) = (0, 0);
    for epoch in 0..3 {
        for i in 0..occ.len() {
            let (Some(a), Some(b)) = (
                plain_train.get(i, epoch).unwrap().sample(),
                occ.get(i, epoch).unwrap().sample(),
            ) else {
                continue;
            };
            // Same seed, same object drawn (the augmentation draws come later).
            assert_eq!(a.id, b.id);
            assert!(b.num_valid <= a.num_valid);
            occluded += usize::from(b.num_valid < a.num_valid);
            compared += 1;
        }
    }
    assert!(compared >= 12, "{compared}");
    assert!(occluded > 0, "no occluder was ever accepted");
}

/// With `segment_masks` every item learns from what depth segmentation keeps of its object:
/// the same items and objects, points still on the posed model, most of each object kept, and
/// the pixels near the table (the feet) lost on some items.
#[test]
fn segment_masks_keep_what_depth_segmentation_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synth_dataset(dir.path());
    let surfaces_ds = ds.clone();
    let surfaces = synth_surfaces(&surfaces_ds);
    let plain = SampleSet::new(ds.clone(), eval_config(CropMode::Reference)).unwrap();
    let mut cfg = eval_config(CropMode::Reference);
    cfg.augment = Some(Augment {
        jitter: None,
        translation_noise_m: 0.0,
        occluder: None,
        background: Background::Keep,
        synthetic_rgb_noise_sigma: 0.0,
        segment_masks: 1.0,
    });
    let seg = SampleSet::new(ds, cfg).unwrap();
    assert_eq!(seg.len(), plain.len());
    let (mut fewer, mut kept, mut total, mut compared) = (0, 0usize, 0usize, 0);
    for i in 0..plain.len() {
        let (Some(a), Some(b)) = (
            plain.get(i, 0).unwrap().sample(),
            seg.get(i, 0).unwrap().sample(),
        ) else {
            continue;
        };
        assert_eq!((a.id, a.obj_id), (b.id, b.obj_id));
        fewer += usize::from(b.num_valid < a.num_valid);
        kept += b.num_valid.min(a.num_valid);
        total += a.num_valid;
        compared += 1;
    }
    assert!(compared >= 12, "{compared}");
    assert!(fewer > 0, "no segment mask lost a pixel of the GT mask");
    assert!(
        kept as f64 >= 0.6 * total as f64,
        "the segment masks kept {kept} of {total} valid pixels"
    );
    // The kept points are the object's: they lie on the posed model.
    assert!(check_geometry(&seg, &surfaces, SYNTH_MEDIAN_MAX_M, 0).0 >= 8);
}

/// The real YCB-Video sample frames' test split and their evaluation setting; `None` (with a
/// printed reason) without `shared/data`.
fn ycbv_sample_eval() -> Option<(Dataset, SampleSetConfig)> {
    let root = shared_data("ycbv_sample")?;
    let ds = Dataset::open(&root, None, "test", None).unwrap();
    let sample = SampleConfig::reference(YCBV_NUM_POINTS, M);
    Some((
        ds,
        SampleSetConfig::reference(DatasetFormat::Ycbv, sample, false),
    ))
}

#[test]
fn ycbv_clouds_lie_on_the_posed_points_xyz() {
    let Some((ds, cfg)) = ycbv_sample_eval() else {
        return;
    };
    let set = SampleSet::new(ds.clone(), cfg).unwrap();
    assert_eq!(set.len(), 7);
    let surfaces = |obj_id: u32| {
        let info = &ds.objects[&obj_id];
        load_mesh(&info.eval_model_path, info.eval_model_unit)
            .unwrap()
            .vertices_m
    };
    let (judged, typical) = check_geometry(&set, &surfaces, YCB_MEDIAN_MAX_M, 0);
    assert_eq!(judged, 7);
    assert!(typical < YCB_TYPICAL_MAX_M, "{typical}");
    // Class index = id - 1 and the reference's symmetric list (foam brick 21, mug 14 not).
    for i in 0..set.len() {
        let s = set.get(i, 0).unwrap().sample().unwrap();
        assert_eq!(s.class_index as u32, s.obj_id - 1);
        assert_eq!(s.symmetric, [13, 16, 19, 20, 21].contains(&s.obj_id));
    }
}

/// The largest distance of a sample's cloud points from their median depth, in metres.
fn depth_spread(s: &Sample) -> f64 {
    let z: Vec<f64> = s.cloud_m.iter().map(|p| f64::from(p[2])).collect();
    let m = median(z.clone());
    z.iter().map(|v| (v - m).abs()).fold(0.0, f64::max)
}

#[test]
fn ycbv_evaluation_drops_background_depth_inside_the_labels() {
    let Some((ds, on)) = ycbv_sample_eval() else {
        return;
    };
    assert!(on.far_depth, "evaluation drops far depth by default");
    assert!(!SampleSetConfig::reference(DatasetFormat::Ycbv, on.sample, true).far_depth);
    let off = SampleSetConfig {
        far_depth: false,
        ..on.clone()
    };
    let (with, without) = (
        SampleSet::new(ds.clone(), on).unwrap(),
        SampleSet::new(ds.clone(), off).unwrap(),
    );
    let mut pitcher = None;
    for i in 0..with.len() {
        let s = with.get(i, 0).unwrap().sample().unwrap();
        let d = ds.objects[&s.obj_id].diameter_m;
        // Every point is within the diameter of the mask's median depth (the cloud's median
        // is a draw of it: a margin of 2 cm).
        assert!(
            depth_spread(&s) < d + 0.02,
            "object {}: {}",
            s.obj_id,
            depth_spread(&s)
        );
        if s.obj_id == 11 {
            let raw = without.get(i, 0).unwrap().sample().unwrap();
            pitcher = Some((depth_spread(&raw), d));
        }
    }
    // The pitcher base's label (frame 2) holds background up to 2.5 m behind its 0.77 m
    // median: without the filter its cloud keeps some of it.
    let (raw, d) = pitcher.expect("the pitcher base is in the sample frames");
    assert!(raw > d + 0.2, "{raw} m against a diameter of {d} m");
}

#[test]
fn lmo_sample_without_depth_is_an_error_naming_the_frame() {
    let Some(root) = shared_data("lmo_bop_sample") else {
        return;
    };
    let ds = Dataset::open(&root, None, "test", None).unwrap();
    let e = SampleSet::new(ds, eval_config(CropMode::Reference))
        .unwrap_err()
        .to_string();
    assert!(e.contains("rgb") && e.contains("depth"), "{e}");
}
