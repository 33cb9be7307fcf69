//! Inference over a dataset split: an object with no valid pixel is reported lost while the
//! others of its frame still get poses, and a frame's objects in one batch give what each
//! gives alone.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use cfpose_data::Dataset;
use cfpose_data::sample::{CropMode, LostReason, SampleSet, SampleSetConfig};
use cfpose_net::checkpoint::{Bundle, ModelCard, ObjectEntry};
use cfpose_net::infer::{EstimateOptions, Estimator, MaskInput, infer_dataset};
use cfpose_net::model::{Fusion, ModelConfig};
use tch::Device;

fn random_weights(dir: &std::path::Path, ds: &Dataset) {
    let objects: Vec<ObjectEntry> = ds.objects.values().map(ObjectEntry::from_info).collect();
    let mut cfg = ModelConfig::small().with_fusion(Fusion::V2);
    cfg.num_objects = objects.len() as i64;
    cfg.num_points = 64;
    tch::manual_seed(5);
    let card = ModelCard::new(cfg, objects, "test".into()).unwrap();
    Bundle::new(card, Device::Cpu).unwrap().save(dir).unwrap();
}

/// The tiny test dataset's `test` split in `tmp/data` and fresh weights for its objects in
/// `tmp/w`.
fn dataset_and_weights(tmp: &std::path::Path) -> (Dataset, std::path::PathBuf) {
    let data = tmp.join("data");
    common::make_dataset(&data);
    let ds = Dataset::open(&data, None, "test", None).unwrap();
    let weights = tmp.join("w");
    random_weights(&weights, &ds);
    (ds, weights)
}

#[test]
fn a_lost_object_is_reported_and_the_others_still_get_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    common::make_dataset(&data);
    let ds = Dataset::open(&data, None, "test", None).unwrap();
    let weights = tmp.path().join("w");
    random_weights(&weights, &ds);
    // Blank one instance's visible mask: that object has no pixel left.
    let frame = &ds.frames[0];
    let victim = &frame.instances[1];
    let mask = victim.mask_visib_path.clone().unwrap();
    let (w, h) = (frame.width, frame.height);
    image::GrayImage::new(w, h).save(&mask).unwrap();
    let est = Estimator::load(&weights, Device::Cpu).unwrap();
    let crop = CropMode::Resize { size: 48 };
    let ds = Dataset::open(&data, None, "test", None).unwrap();
    let total: usize = ds.frames.iter().map(|f| f.instances.len()).sum();
    let out = infer_dataset(&est, ds, &MaskInput::Gt, crop, 2, &mut |_, _| {}).unwrap();
    assert_eq!(out.lost.len(), 1, "{:?}", out.lost);
    assert_eq!(out.lost[0].obj_id, victim.obj_id);
    assert!(matches!(
        out.lost[0].reason,
        LostReason::EmptyMask | LostReason::NoValidPixels
    ));
    assert_eq!(out.estimates.len(), total - 1);
    // The lost object's frame-mates are there, with finite orthonormal poses and times.
    let mates = out
        .estimates
        .iter()
        .filter(|e| e.scene_id == frame.scene_id && e.im_id == frame.im_id)
        .count();
    assert_eq!(mates, frame.instances.len() - 1);
    for e in &out.estimates {
        assert!(e.pose.orthonormality_error() < 1e-9);
        assert!(e.pose.t.iter().all(|x| x.is_finite()));
        assert!(e.time_s > 0.0 && (0.0..1.0).contains(&e.score));
    }
}

#[test]
fn a_frame_batch_equals_its_objects_one_by_one() {
    let tmp = tempfile::tempdir().unwrap();
    let (ds, weights) = dataset_and_weights(tmp.path());
    let est = Estimator::load(&weights, Device::Cpu).unwrap();
    // Resized crops have one size, so batching changes nothing. (Reference crops in a batch
    // share the frame's largest crop, which changes the crop of the smaller objects.)
    for crop in [CropMode::Resize { size: 48 }, CropMode::Resize { size: 64 }] {
        let mut sc = SampleSetConfig::reference(ds.format, est.sample_config(crop), false);
        sc.classes = Some(est.obj_ids());
        let set = SampleSet::new(ds.clone(), sc).unwrap();
        let items: Vec<usize> = (0..set.len())
            .filter(|&i| set.items()[i].frame == 0)
            .collect();
        assert!(items.len() >= 2);
        let batch = set.get_batch(&items, 0).unwrap();
        let together = est.estimate_samples(&batch.samples, 2).unwrap();
        for (s, p) in batch.samples.iter().zip(&together) {
            let alone = est.estimate_samples(std::slice::from_ref(s), 2).unwrap();
            let d = (alone[0].pose.t - p.pose.t).norm();
            assert!(d < 1e-5, "{crop:?}: batched and single differ by {d} m");
            assert!((alone[0].confidence - p.confidence).abs() < 1e-5);
        }
    }
}

/// Every GT instance of the split `ds` as one batch of samples, with `size`×`size` crops.
fn split_batch(ds: &Dataset, est: &Estimator, size: u32) -> cfpose_data::sample::Batch {
    let mut sc = SampleSetConfig::reference(
        ds.format,
        est.sample_config(CropMode::Resize { size }),
        false,
    );
    sc.classes = Some(est.obj_ids());
    let set = SampleSet::new(ds.clone(), sc).unwrap();
    let items: Vec<usize> = (0..set.len()).collect();
    set.get_batch(&items, 0).unwrap()
}

/// Fresh small weights for the nine built-in objects, loaded.
fn builtin_estimator(dir: &std::path::Path) -> Estimator {
    let objects: Vec<ObjectEntry> = ObjectEntry::builtin();
    let cfg = ModelConfig::small().with_objects(objects.len());
    tch::manual_seed(3);
    let card = ModelCard::new(cfg, objects, "test".into()).unwrap();
    Bundle::new(card, Device::Cpu).unwrap().save(dir).unwrap();
    Estimator::load(dir, Device::Cpu).unwrap()
}

#[test]
fn estimate_on_a_frame_reports_lost_masks_and_rejects_bad_ones() {
    use cfpose_data::masks::InstanceMask;
    let tmp = tempfile::tempdir().unwrap();
    let est = builtin_estimator(tmp.path());
    let ex = cfpose_data::synth::example_frame(320, 240, 3, 21).unwrap();
    let (w, h) = (ex.frame.width(), ex.frame.height());
    let mut masks: Vec<InstanceMask> = ex
        .instances
        .iter()
        .map(|i| InstanceMask::new(i.obj_id, w, h, i.mask.clone()).unwrap())
        .collect();
    let all = est
        .estimate_frame(&ex.frame, &ex.intrinsics, Some(&masks))
        .unwrap();
    assert_eq!(all.poses.len(), masks.len());
    assert!(all.lost.is_empty());
    let t = all.timings;
    assert!(t.estimator_s > 0.0 && t.refiner_s > 0.0 && t.sampling_s > 0.0);
    assert!(t.total_s >= t.estimator_s + t.refiner_s + t.sampling_s);
    // The same frame gives the same poses (the pixel choice is seeded).
    let again = est
        .estimate(&ex.frame, &ex.intrinsics, Some(&masks))
        .unwrap();
    assert_eq!(
        again.iter().map(|p| p.pose).collect::<Vec<_>>(),
        all.poses.iter().map(|p| p.pose).collect::<Vec<_>>()
    );

    // Reference crops: each object keeps its own crop, so the frame's batch gives exactly
    // what each object gives alone.
    let reference = builtin_estimator(&tmp.path().join("r")).with_options(EstimateOptions {
        crop: Some(CropMode::Reference),
        ..EstimateOptions::default()
    });
    let together = reference
        .estimate(&ex.frame, &ex.intrinsics, Some(&masks))
        .unwrap();
    for (m, p) in masks.iter().zip(&together) {
        let alone = reference
            .estimate(&ex.frame, &ex.intrinsics, Some(std::slice::from_ref(m)))
            .unwrap();
        let d = (alone[0].pose.t - p.pose.t).norm();
        assert!(d < 1e-5, "batched and single differ by {d} m");
    }

    // A mask that covers nothing: that object is lost, the others keep their poses.
    let blank_id = masks[1].obj_id;
    masks[1].mask.iter_mut().for_each(|m| *m = false);
    let some = est
        .estimate_frame(&ex.frame, &ex.intrinsics, Some(&masks))
        .unwrap();
    assert_eq!(some.poses.len(), masks.len() - 1);
    assert_eq!(some.lost.len(), 1);
    assert_eq!(some.lost[0].obj_id, blank_id);
    assert!(
        some.lost[0].reason.contains("0 pixels"),
        "{}",
        some.lost[0].reason
    );
    // A mask with pixels but no depth under them is lost too.
    let mut no_depth = ex.frame.clone();
    for (d, &m) in no_depth.depth_m.iter_mut().zip(&masks[0].mask) {
        if m {
            *d = 0.0;
        }
    }
    let nd = est
        .estimate_frame(&no_depth, &ex.intrinsics, Some(&masks))
        .unwrap();
    assert!(
        nd.lost.iter().any(|l| l.obj_id == masks[0].obj_id),
        "{:?}",
        nd.lost
    );

    // Errors: another size, an unknown object, no masks without a segmentation network.
    let wrong = [InstanceMask::new(1, 10, 10, vec![true; 100]).unwrap()];
    let e = est
        .estimate(&ex.frame, &ex.intrinsics, Some(&wrong))
        .unwrap_err()
        .to_string();
    assert!(e.contains("10x10") && e.contains("320x240"), "{e}");
    let unknown = [InstanceMask::new(42, w, h, ex.instances[0].mask.clone()).unwrap()];
    let e = est
        .estimate(&ex.frame, &ex.intrinsics, Some(&unknown))
        .unwrap_err()
        .to_string();
    assert!(e.contains("object id 42"), "{e}");
    let e = est
        .estimate(&ex.frame, &ex.intrinsics, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("segmentation"), "{e}");
}

/// An object's pose record at `start`, as the networks would leave it (no ICP, no turns).
fn object_pose(obj_id: u32, start: cfpose_geom::Pose) -> cfpose_net::infer::ObjectPose {
    cfpose_net::infer::ObjectPose {
        obj_id,
        name: String::new(),
        pose: start,
        unrefined: start,
        confidence: 0.5,
        refine_iterations: 0,
        estimator_s: 0.0,
        refiner_s: 0.0,
        segmentation_s: 0.0,
        sampling_s: 0.0,
        icp_accepted: None,
        icp_s: 0.0,
        turned: None,
        fit: None,
    }
}

/// A pose off by `dt` metres along x and `deg` degrees about y.
fn nudged(p: &cfpose_geom::Pose, dt: f64, deg: f64) -> cfpose_geom::Pose {
    let r = cfpose_geom::pose::axis_angle([0.0, 1.0, 0.0], deg.to_radians()) * p.r;
    cfpose_geom::Pose::new(r, p.t + nalgebra::Vector3::new(dt, 0.0, 0.0))
}

#[test]
fn the_depth_icp_pulls_a_nudged_pose_back_and_reports_what_it_did() {
    use cfpose_net::infer::{fit_depth, icp_models};
    let tmp = tempfile::tempdir().unwrap();
    let (ds, weights) = dataset_and_weights(tmp.path());
    // Surface points of each object, as training writes them.
    let points: std::collections::BTreeMap<u32, Vec<[f64; 3]>> = ds
        .objects
        .iter()
        .map(|(id, info)| {
            let mesh =
                cfpose_data::mesh::load_mesh(&info.eval_model_path, info.eval_model_unit).unwrap();
            (*id, mesh.surface_points(2000, u64::from(*id)))
        })
        .collect();
    let models = icp_models(Some(&points), None);
    let mut est = Estimator::load(&weights, Device::Cpu).unwrap();
    let batch = split_batch(&ds, &est, 48);
    assert!(batch.samples.len() >= 3);
    let cfg = cfpose_geom::icp::IcpConfig::default();
    let mut best_box = f64::INFINITY;
    for s in &batch.samples {
        let gt = s.pose.unwrap();
        let start = nudged(&gt, 0.01, 5.0);
        let mut p = object_pose(s.obj_id, start);
        fit_depth(&models, s, &mut p, &cfg);
        let err = (p.pose.t - gt.t).norm();
        let turn = cfpose_geom::pose::re(&p.pose.r, &gt.r).to_degrees();
        assert_eq!(p.icp_accepted, Some(true), "object {}", s.obj_id);
        // From 10 mm and 5°, on 64 depth points: the box (all it shows fixes its pose) comes
        // to within 2 mm and 2.5° in one frame; in the other it shows one face and slides.
        // The cans are turned freely about their axes, and the part of the nudge along an
        // axis no visible cap fixes stays; what the depth fixes, the fit takes out.
        assert!(err < 0.0095, "object {}: {err} m from GT", s.obj_id);
        assert!(p.icp_s > 0.0);
        if !s.symmetric {
            assert!(turn < 2.5, "object {}: {turn}° from GT", s.obj_id);
        }
        best_box = best_box.min(if s.symmetric { f64::INFINITY } else { err });
        // An object without surface points is left as it was.
        let mut q = p.clone();
        q.pose = start;
        q.icp_accepted = None;
        fit_depth(&Default::default(), s, &mut q, &cfg);
        assert_eq!((q.pose, q.icp_accepted), (start, None));
    }
    assert!(best_box < 0.002, "{best_box} m");
    // Through the estimator: every pose says whether ICP ran.
    est.object_points = Some(points);
    let plain = est.estimate_samples(&batch.samples, 2).unwrap();
    assert!(plain.iter().all(|p| p.icp_accepted.is_none()));
    est.options.icp = Some(cfg);
    let fitted = est.estimate_samples(&batch.samples, 2).unwrap();
    assert!(
        fitted.iter().all(|p| p.icp_accepted.is_some()),
        "{fitted:?}"
    );
    for (a, b) in plain.iter().zip(&fitted) {
        if b.icp_accepted == Some(false) {
            assert_eq!(a.pose, b.pose, "a refused fit keeps the network's pose");
        }
    }
}

#[test]
fn the_turn_hypotheses_read_a_box_back_the_right_way_round_by_its_colours() {
    use cfpose_net::checkpoint::{object_surface_samples, save_object_samples};
    use cfpose_net::infer::{icp_models, try_turns};
    let tmp = tempfile::tempdir().unwrap();
    let (ds, weights) = dataset_and_weights(tmp.path());
    // The dataset's models carry the printed box's texture, so its samples get colours, and
    // the weights folder keeps them beside the points.
    let samples = object_surface_samples(&ds.objects).unwrap();
    assert!(
        samples[&2].colours.is_some(),
        "the printed box has no colours"
    );
    save_object_samples(&weights, &samples).unwrap();
    let est = Estimator::load(&weights, Device::Cpu).unwrap();
    let colours = est.point_colours.as_ref().expect("colours not loaded");
    assert_eq!(colours[&2], *samples[&2].colours.as_ref().unwrap());
    let models = icp_models(est.object_points.as_ref(), est.point_colours.as_ref());
    let batch = split_batch(&ds, &est, 64);
    let boxes: Vec<_> = batch.samples.iter().filter(|s| s.obj_id == 2).collect();
    assert!(!boxes.is_empty());
    let icp = cfpose_geom::icp::IcpConfig::default();
    let cfg = cfpose_geom::turns::TurnConfig::default();
    let centre = samples[&2]
        .points
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| {
            a + nalgebra::Vector3::from(*p)
        })
        / samples[&2].points.len() as f64;
    for s in boxes {
        let gt = s.pose.unwrap();
        // Read back to front: half a turn about the box's thin axis (z) through its centre,
        // which the depth of a box cannot tell from the truth.
        let q = cfpose_geom::pose::axis_angle([0.0, 0.0, 1.0], std::f64::consts::PI);
        let r = gt.r * q;
        let start = cfpose_geom::Pose::new(r, gt.t + gt.r * centre - r * centre);
        let mut p = object_pose(s.obj_id, start);
        try_turns(&models, s, &mut p, &icp, &cfg);
        let off = cfpose_geom::pose::re(&p.pose.r, &gt.r).to_degrees();
        assert_eq!(p.turned, Some(true), "{:?}", s.id);
        assert!(off < 10.0, "{:?}: {off:.1}° from GT", s.id);
        assert!((p.pose.t - gt.t).norm() < 0.01);
        assert!(p.icp_s > 0.0);
        // Without surface points nothing is tried.
        let mut q = p.clone();
        q.turned = None;
        try_turns(&Default::default(), s, &mut q, &icp, &cfg);
        assert_eq!((q.pose, q.turned), (p.pose, None));
    }
}

#[test]
fn the_fit_tells_an_objects_own_depth_from_another_objects() {
    use cfpose_net::checkpoint::{object_surface_samples, save_object_samples};
    use cfpose_net::infer::{fit_depth, icp_models, measure_fit, try_turns};
    let tmp = tempfile::tempdir().unwrap();
    let (ds, weights) = dataset_and_weights(tmp.path());
    save_object_samples(&weights, &object_surface_samples(&ds.objects).unwrap()).unwrap();
    let est = Estimator::load(&weights, Device::Cpu).unwrap();
    let models = icp_models(est.object_points.as_ref(), est.point_colours.as_ref());
    let batch = split_batch(&ds, &est, 64);
    // Turned as the choice between an object's components turns them
    // (`keep_best_fitting`: one round, no global search); more rounds can fit a bowl's base
    // to a can seen from above.
    let (icp, cfg) = (
        cfpose_geom::icp::IcpConfig::default(),
        cfpose_geom::turns::TurnConfig {
            rounds: cfpose_net::infer::COMPONENT_CHOICE_TURN_ROUNDS,
            global_below: 0.0,
            ..Default::default()
        },
    );
    let centroid = |pts: &mut dyn Iterator<Item = nalgebra::Vector3<f64>>| {
        let (sum, n) = pts.fold((nalgebra::Vector3::zeros(), 0.0), |(a, n), p| {
            (a + p, n + 1.0)
        });
        sum / n
    };
    let mut pairs = 0;
    for s in &batch.samples {
        let gt = s.pose.unwrap();
        let mut right = object_pose(s.obj_id, gt);
        measure_fit(&models, s, &mut right, &cfg);
        let right = right.fit.unwrap();
        assert!(right > 0.8, "object {}: {right} at its GT pose", s.obj_id);
        for o in batch.samples.iter().filter(|o| o.obj_id != s.obj_id) {
            // The object's model on the other's depth, from its centre, fitted and turned
            // as the pipeline does: the best it can do there still explains less.
            let mut fake = o.clone();
            fake.obj_id = s.obj_id;
            let c = centroid(
                &mut o
                    .cloud_m
                    .iter()
                    .zip(std::iter::repeat(o.add_t_m))
                    .map(|(p, t)| {
                        nalgebra::Vector3::from([0, 1, 2].map(|k| f64::from(p[k] - t[k])))
                    }),
            );
            let m = centroid(
                &mut models[&s.obj_id]
                    .points()
                    .iter()
                    .map(|p| nalgebra::Vector3::from(*p)),
            );
            let mut p = object_pose(s.obj_id, cfpose_geom::Pose::new(gt.r, c - gt.r * m));
            fit_depth(&models, &fake, &mut p, &icp);
            try_turns(&models, &fake, &mut p, &icp, &cfg);
            measure_fit(&models, &fake, &mut p, &cfg);
            let wrong = p.fit.unwrap();
            assert!(
                right > wrong + 0.1,
                "object {} fits object {}'s depth at {wrong} against {right} on its own",
                s.obj_id,
                o.obj_id
            );
            pairs += 1;
        }
    }
    assert!(pairs >= 10, "{pairs} pairs");
}

#[test]
fn of_two_segments_named_as_one_object_only_one_is_kept() {
    use cfpose_data::masks::{BACKGROUND, LabelMap};
    let tmp = tempfile::tempdir().unwrap();
    let mut est = builtin_estimator(tmp.path());
    let ex = cfpose_data::synth::example_frame(320, 240, 3, 21).unwrap();
    let (w, h) = (ex.frame.width(), ex.frame.height());
    let [a, b] = [&ex.instances[0], &ex.instances[1]];
    // Both segments named as object a; b's has no depth, so it gets no pose and goes.
    let mut frame = ex.frame.clone();
    let mut labels = vec![BACKGROUND; (w * h) as usize];
    for (i, l) in labels.iter_mut().enumerate() {
        if a.mask[i] || b.mask[i] {
            *l = a.obj_id;
        }
        if b.mask[i] && !a.mask[i] {
            frame.depth_m[i] = 0.0;
        }
    }
    let map = LabelMap::new(w, h, labels).unwrap();
    // Without surface points nothing can be checked, and the map stays as it was.
    let (same, none) = est
        .keep_best_fitting(&frame, &ex.intrinsics, map.clone(), None)
        .unwrap();
    assert_eq!((&same, none.cleared), (&map, 0));
    est.object_points = Some(
        cfpose_data::objects::builtin_objects()
            .iter()
            .map(|o| (o.obj_id, o.mesh.surface_points(500, u64::from(o.obj_id))))
            .collect(),
    );
    est.icp_index = std::sync::OnceLock::new();
    let (kept, checks) = est
        .keep_best_fitting(&frame, &ex.intrinsics, map.clone(), None)
        .unwrap();
    assert_eq!((checks.cleared, checks.renamed), (1, 0));
    for (i, &l) in kept.labels.iter().enumerate() {
        let expected = if b.mask[i] && !a.mask[i] {
            BACKGROUND
        } else {
            map.labels[i]
        };
        assert_eq!(l, expected, "pixel {i}");
    }
    // A map with one segment per object is left as it is.
    let (again, none) = est
        .keep_best_fitting(&frame, &ex.intrinsics, kept.clone(), None)
        .unwrap();
    assert_eq!((again, none.cleared), (kept, 0));
}

#[test]
fn a_duplicated_segment_is_either_cleared_or_renamed_its_runner_up_and_nothing_else_changes() {
    use cfpose_data::masks::{BACKGROUND, LabelMap};
    // Which of the two a fit prefers is `renamings`' unit test; these weights are random, so
    // this checks what holds whichever fits better.
    let tmp = tempfile::tempdir().unwrap();
    let mut est = builtin_estimator(tmp.path());
    est.object_points = Some(
        cfpose_data::objects::builtin_objects()
            .iter()
            .map(|o| (o.obj_id, o.mesh.surface_points(500, u64::from(o.obj_id))))
            .collect(),
    );
    est.options.icp = Some(cfpose_geom::icp::IcpConfig::default());
    est.options.turns = Some(cfpose_geom::turns::TurnConfig::default());
    let ex = cfpose_data::synth::example_frame(320, 240, 3, 21).unwrap();
    let (w, h) = (ex.frame.width(), ex.frame.height());
    let n = (w * h) as usize;
    let [a, b, c] = [&ex.instances[0], &ex.instances[1], &ex.instances[2]];
    // a's and b's segments (b's without a's pixels) both named a; c's background or b.
    let on_b = |i: usize| b.mask[i] && !a.mask[i];
    let on_c = |i: usize| c.mask[i] && !a.mask[i] && !b.mask[i];
    let labels = |c_as: u32| {
        let l = (0..n)
            .map(|i| {
                if a.mask[i] || on_b(i) {
                    a.obj_id
                } else if on_c(i) {
                    c_as
                } else {
                    BACKGROUND
                }
            })
            .collect();
        LabelMap::new(w, h, l).unwrap()
    };
    // The classifier's second choice: b on b's segment, c on a's.
    let second = (0..n)
        .map(|i| {
            if a.mask[i] {
                c.obj_id
            } else if b.mask[i] {
                b.obj_id
            } else {
                BACKGROUND
            }
        })
        .collect();
    let runner_up = LabelMap::new(w, h, second).unwrap();
    // What changed from `map` to `out`: whether it is a's segment (else b's), every pixel of
    // that segment and nothing else, and the labels it now has.
    let taken_off = |map: &LabelMap, out: &LabelMap| {
        let changed: Vec<usize> = (0..n).filter(|&i| out.labels[i] != map.labels[i]).collect();
        let of_a = changed.first().is_some_and(|&i| a.mask[i]);
        let whole: Vec<usize> = (0..n)
            .filter(|&i| if of_a { a.mask[i] } else { on_b(i) })
            .collect();
        assert_eq!(changed, whole, "exactly one whole segment changes");
        let now: std::collections::BTreeSet<u32> = changed.iter().map(|&i| out.labels[i]).collect();
        (of_a, now)
    };
    let map = labels(BACKGROUND);
    let (out, checks) = est
        .keep_best_fitting(&ex.frame, &ex.intrinsics, map.clone(), Some(&runner_up))
        .unwrap();
    // One of the two is taken off a: painted background, or renamed the object second on it.
    assert_eq!(checks.cleared + checks.renamed, 1, "{checks:?}");
    let (of_a, now) = taken_off(&map, &out);
    let second_there = if of_a { c.obj_id } else { b.obj_id };
    let expected = if checks.renamed == 1 {
        second_there
    } else {
        BACKGROUND
    };
    assert_eq!(now, [expected].into(), "{checks:?}");
    // Without the runner-up map the same one is painted background, as before.
    let (plain, none) = est
        .keep_best_fitting(&ex.frame, &ex.intrinsics, map.clone(), None)
        .unwrap();
    assert_eq!((none.cleared, none.renamed), (1, 0));
    assert_eq!(taken_off(&map, &plain), (of_a, [BACKGROUND].into()));
    // With b already in the map (on c's segment), b's segment cannot be renamed b.
    let with_b = labels(b.obj_id);
    let (out, checks) = est
        .keep_best_fitting(&ex.frame, &ex.intrinsics, with_b.clone(), Some(&runner_up))
        .unwrap();
    assert_eq!(checks.cleared + checks.renamed, 1);
    let (of_a, now) = taken_off(&with_b, &out);
    if !of_a {
        assert_eq!((now, checks.renamed), ([BACKGROUND].into(), 0));
    }
}

#[test]
fn background_depth_inside_a_mask_is_dropped_before_the_networks_see_it() {
    use cfpose_data::masks::InstanceMask;
    let tmp = tempfile::tempdir().unwrap();
    let est = builtin_estimator(tmp.path());
    let mut ex = cfpose_data::synth::example_frame(320, 240, 3, 21).unwrap();
    let (w, h) = (ex.frame.width(), ex.frame.height());
    let inst = &ex.instances[0];
    let clean = InstanceMask::new(inst.obj_id, w, h, inst.mask.clone()).unwrap();
    // A label that also covers 40 pixels of no object, 1.5 m behind: the background a real
    // label rendered from the model sees at its edges.
    let taken: Vec<bool> = (0..clean.mask.len())
        .map(|i| ex.instances.iter().any(|o| o.mask[i]))
        .collect();
    let z: Vec<f32> = (0..clean.mask.len())
        .filter(|&i| clean.mask[i] && ex.frame.depth_valid(i))
        .map(|i| ex.frame.depth_m[i])
        .collect();
    let far = z.iter().sum::<f32>() / z.len() as f32 + 1.5;
    let mut dirty = clean.clone();
    let mut added = 0;
    for i in (0..clean.mask.len()).step_by(37) {
        if added < 40 && !taken[i] {
            ex.frame.depth_m[i] = far;
            dirty.mask[i] = true;
            added += 1;
        }
    }
    assert_eq!(added, 40);
    let poses = |e: &Estimator, m: &InstanceMask| {
        e.estimate(&ex.frame, &ex.intrinsics, Some(std::slice::from_ref(m)))
            .unwrap()[0]
            .pose
    };
    // On by default: the label with background gives exactly the clean label's pose.
    assert!(EstimateOptions::default().far_depth);
    assert_eq!(poses(&est, &dirty), poses(&est, &clean));
    // Off, the background reaches the networks and the pose changes.
    // The same weights loaded again (a second `builtin_estimator` would draw its weights
    // from the global RNG that the tests running beside this one draw from too).
    let raw = Estimator::load(tmp.path(), Device::Cpu)
        .unwrap()
        .with_options(EstimateOptions {
            far_depth: false,
            ..EstimateOptions::default()
        });
    assert_eq!(poses(&raw, &clean), poses(&est, &clean));
    assert_ne!(poses(&raw, &dirty), poses(&raw, &clean));
}
