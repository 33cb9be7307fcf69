//! Hand-computed evaluation cases on a tiny in-memory dataset.

use std::collections::BTreeMap;
use std::path::PathBuf;

use cfpose_geom::pose::axis_angle;
use cfpose_geom::{ContinuousSymmetry, Intrinsics, Symmetries};
use nalgebra::Vector3;

use super::*;
use crate::mesh::LengthUnit;
use crate::{DatasetFormat, FrameInfo, GtInstance};

/// A 10 x 10 x 10 cm grid of points (diameter ~0.1732 m), written as `points.xyz`.
fn cube_points() -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    for i in 0..6 {
        for j in 0..6 {
            for k in 0..6 {
                pts.push([
                    i as f64 * 0.02 - 0.05,
                    j as f64 * 0.02 - 0.05,
                    k as f64 * 0.02 - 0.05,
                ]);
            }
        }
    }
    pts
}

struct Fixture {
    _dir: tempfile::TempDir,
    dataset: Dataset,
}

fn gt(obj_id: u32, gt_index: usize, pose: Pose) -> GtInstance {
    GtInstance::new(obj_id, gt_index, pose)
}

fn pose_at(x: f64, y: f64, z: f64) -> Pose {
    Pose::new(axis_angle([0.3, 0.5, 0.8], 0.7), Vector3::new(x, y, z))
}

/// Objects: 1 plain cube, 2 a cube with a continuous symmetry about z (symmetric).
/// Frame (0, 1): obj 1 at 0.8 m, obj 2 at 0.9 m. Frame (0, 2): two instances of obj 1.
fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let xyz = dir.path().join("points.xyz");
    let text: String = cube_points()
        .iter()
        .map(|p| format!("{} {} {}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(&xyz, text).unwrap();
    let diameter = (3.0f64 * 0.1 * 0.1).sqrt();
    let object = |obj_id: u32, symmetries: Symmetries| ObjectInfo {
        obj_id,
        name: format!("cube{obj_id}"),
        diameter_m: diameter,
        symmetric: symmetries.is_symmetric(),
        symmetries,
        eval_model_path: xyz.clone(),
        eval_model_unit: LengthUnit::Metre,
        mesh_path: None,
    };
    let mut objects = BTreeMap::new();
    objects.insert(1, object(1, Symmetries::default()));
    objects.insert(
        2,
        object(
            2,
            Symmetries {
                discrete: vec![],
                continuous: vec![ContinuousSymmetry {
                    axis: [0.0, 0.0, 1.0],
                    offset_m: [0.0; 3],
                }],
            },
        ),
    );
    let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0).unwrap();
    let frame = |im_id: u32, instances: Vec<GtInstance>| FrameInfo {
        scene_id: 0,
        im_id,
        intrinsics: k,
        depth_scale_mm: 1.0,
        width: 640,
        height: 480,
        rgb_path: PathBuf::from(format!("{im_id}.png")),
        depth_path: None,
        label_path: None,
        instances,
        rois: vec![],
    };
    let frames = vec![
        frame(
            1,
            vec![
                gt(1, 0, pose_at(0.0, 0.0, 0.8)),
                gt(2, 1, pose_at(0.1, 0.0, 0.9)),
            ],
        ),
        frame(
            2,
            vec![
                gt(1, 0, pose_at(-0.1, 0.0, 0.8)),
                gt(1, 1, pose_at(0.1, 0.05, 0.8)),
            ],
        ),
    ];
    let targets = vec![
        Target {
            scene_id: 0,
            im_id: 1,
            obj_id: 1,
            inst_count: 1,
        },
        Target {
            scene_id: 0,
            im_id: 1,
            obj_id: 2,
            inst_count: 1,
        },
        Target {
            scene_id: 0,
            im_id: 2,
            obj_id: 1,
            inst_count: 2,
        },
    ];
    let dataset = Dataset {
        root: dir.path().to_path_buf(),
        format: DatasetFormat::Bop,
        split: "test".into(),
        objects,
        frames,
        targets,
    };
    Fixture { _dir: dir, dataset }
}

fn est(im_id: u32, obj_id: u32, score: f64, pose: Pose) -> Estimate {
    Estimate {
        scene_id: 0,
        im_id,
        obj_id,
        score,
        pose,
        time_s: -1.0,
    }
}

fn shifted(p: Pose, dx: f64) -> Pose {
    Pose::new(p.r, p.t + Vector3::new(dx, 0.0, 0.0))
}

fn run(f: &Fixture, ests: &[Estimate]) -> (Evaluation, Report) {
    let ev = evaluate(&f.dataset, ests, Path::new("r.csv"), &EvalConfig::default()).unwrap();
    let rep = Report::from_evaluation(&ev);
    (ev, rep)
}

#[test]
fn ground_truth_as_results_scores_100_everywhere() {
    let f = fixture();
    let (_, rep) = run(&f, &gt_as_results(&f.dataset));
    let s = &rep.overall;
    assert_eq!((s.count, s.missed), (4, 0));
    for v in [
        s.add_auc,
        s.adi_auc,
        s.ad_auc,
        s.adi_lt_2cm,
        s.ad_lt_2cm,
        s.ad_lt_01d,
        s.mssd_recall,
        s.mspd_recall,
    ] {
        assert_eq!(v, Some(100.0));
    }
    assert_eq!(s.add_mean_m, Some(0.0));
    for st in rep.objects.values() {
        assert_eq!(st.mssd_recall, Some(100.0));
    }
}

#[test]
fn misses_count_as_infinite_and_translations_give_hand_computed_numbers() {
    let f = fixture();
    let g = &f.dataset.frames;
    // Frame 1: obj 1 off by 1 cm, obj 2 missed. Frame 2: one instance off by 3 cm, one missed.
    let ests = [
        est(1, 1, 0.9, shifted(g[0].instances[0].pose, 0.01)),
        est(2, 1, 0.8, shifted(g[1].instances[1].pose, 0.03)),
    ];
    let (ev, rep) = run(&f, &ests);
    let o1 = &rep.objects[&1];
    assert_eq!((o1.count, o1.missed), (3, 1));
    // ADD of a pure translation is the translation.
    assert!((o1.add_mean_m.unwrap() - 0.02).abs() < 1e-12);
    // VOCap over [0.01, 0.03, inf], n = 3: 0.01*1/3 + 0.02*2/3 + 0.07*2/3 = 0.0633.. -> 63.33 %.
    let expected = (0.01 / 3.0 + 0.02 * 2.0 / 3.0 + 0.07 * 2.0 / 3.0) / 0.1 * 100.0;
    assert!(
        (o1.add_auc.unwrap() - expected).abs() < 1e-9,
        "{:?}",
        o1.add_auc
    );
    // ADD-S on the 2 cm grid: any 1 cm shift leaves every GT point exactly 1 cm from the
    // nearest shifted point (other grid points are >= 2 - 1 cm away); the 3 cm shift is checked
    // against the brute-force oracle.
    let adi: Vec<f64> = ev
        .records
        .iter()
        .filter(|r| r.obj_id == 1)
        .map(|r| r.adi_m)
        .collect();
    assert!((adi[0] - 0.01).abs() < 1e-12, "{adi:?}");
    let second = if adi[1].is_finite() { adi[1] } else { adi[2] };
    let g1 = g[1].instances[1].pose;
    let oracle = metrics::adi_brute_force(
        &shifted(g1, 0.03),
        &g1,
        &cube_points(),
        AdiDirection::GtToEst,
    );
    assert!(
        (second - oracle).abs() < 1e-12 && second < 0.02,
        "{adi:?} vs {oracle}"
    );
    assert!((o1.adi_lt_2cm.unwrap() - 200.0 / 3.0).abs() < 1e-9);
    // Object 1 is not symmetric: ADD(-S) is ADD = [1 cm, 3 cm, inf], one of three under 2 cm.
    assert!((o1.ad_lt_2cm.unwrap() - 100.0 / 3.0).abs() < 1e-9);
    // 0.1 d = 1.73 cm: only the 1 cm estimate passes.
    assert!((o1.ad_lt_01d.unwrap() - 100.0 / 3.0).abs() < 1e-9);
    let o2 = &rep.objects[&2];
    assert_eq!((o2.count, o2.missed), (1, 1));
    assert_eq!(o2.adi_auc, Some(0.0));
    assert_eq!(o2.adi_mean_m, None);
    // Pooled: 4 slots, 2 found.
    assert_eq!((rep.overall.count, rep.overall.missed), (4, 2));
    assert_eq!(
        ev.records.iter().filter(|r| r.add_m.is_infinite()).count(),
        2
    );
    // JSON: non-finite and undefined values are null, the documented keys exist.
    let j = rep.to_json();
    assert_eq!(j["adi_direction"], "gt_to_est");
    assert!(j["objects"]["2"]["adi_mean_m"].is_null());
    for key in [
        "count",
        "missed",
        "add_mean_m",
        "adi_mean_m",
        "add_auc",
        "adi_auc",
        "adi_lt_2cm",
        "ad_lt_2cm",
        "ad_lt_0.1d",
        "mssd_recall",
        "mspd_recall",
    ] {
        assert!(j["overall"].get(key).is_some(), "missing {key}");
    }
}

#[test]
fn estimates_match_the_nearest_instance_and_only_the_top_inst_count_are_used() {
    let f = fixture();
    let g = &f.dataset.frames[1].instances;
    // Listed in the "wrong" order; the third (lowest score, perfect) must be dropped.
    let ests = [
        est(2, 1, 0.7, shifted(g[1].pose, 0.001)),
        est(2, 1, 0.9, shifted(g[0].pose, 0.002)),
        est(2, 1, 0.1, g[0].pose),
    ];
    let (ev, _) = run(&f, &ests);
    let mut recs: Vec<&EvalRecord> = ev.records.iter().filter(|r| r.im_id == 2).collect();
    recs.sort_by_key(|r| r.gt_index);
    assert_eq!(recs.len(), 2);
    assert!((recs[0].add_m - 0.002).abs() < 1e-12);
    assert!((recs[1].add_m - 0.001).abs() < 1e-12);
}

#[test]
fn continuous_symmetry_forgives_rotation_about_the_axis_in_adi_and_mssd_only() {
    let f = fixture();
    let g = f.dataset.frames[0].instances[1].pose;
    // Rotate by 90 degrees about the model z axis: the cube grid maps onto itself.
    let turned = Pose::new(
        g.r * axis_angle([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2),
        g.t,
    );
    let (ev, rep) = run(&f, &[est(1, 2, 1.0, turned)]);
    let r = ev.records.iter().find(|r| r.obj_id == 2).unwrap();
    assert!(r.adi_m < 1e-9, "ADD-S {}", r.adi_m);
    assert!(r.add_m > 0.02, "ADD {}", r.add_m);
    // MSSD: 90 degrees is 78.5 of the 314 discrete steps away, so within half a step
    // (pi/314 rad of a 8.7 cm radius, ~0.9 mm).
    assert!(r.mssd_m < 1e-3, "MSSD {}", r.mssd_m);
    assert_eq!(rep.objects[&2].ad_lt_01d, Some(100.0));
    assert_eq!(rep.objects[&2].mssd_recall, Some(100.0));
}

#[test]
fn bop_matching_needs_error_strictly_below_threshold() {
    let errors = vec![vec![PairErrors {
        add_m: 1.0,
        adi_m: 1.0,
        ad_m: 1.0,
        mssd_m: 1.0,
        mspd_px: 1.0,
    }]];
    assert_eq!(bop_match(&errors, 1, |p| p.ad_m, 1.0), 0);
    assert_eq!(bop_match(&errors, 1, |p| p.ad_m, 1.0 + 1e-12), 1);
    // Two estimates cannot both take the one GT instance.
    let two = vec![errors[0].clone(), errors[0].clone()];
    assert_eq!(bop_match(&two, 1, |p| p.ad_m, 2.0), 1);
}

#[test]
fn mspd_is_scaled_to_a_640_pixel_width() {
    let mut f = fixture();
    for fr in &mut f.dataset.frames {
        fr.width = 1280;
    }
    let g = f.dataset.frames[0].instances[0].pose;
    let (ev, _) = run(&f, &[est(1, 1, 1.0, shifted(g, 0.01))]);
    let r = ev
        .records
        .iter()
        .find(|r| r.obj_id == 1 && r.im_id == 1)
        .unwrap();
    let raw = metrics::mspd(
        &shifted(g, 0.01),
        &g,
        &cube_points(),
        &f.dataset.frames[0].intrinsics,
        &[Pose::identity()],
    );
    assert!((r.mspd_px - raw * 0.5).abs() < 1e-9);
}

#[test]
fn unknown_object_in_results_is_an_error_naming_the_file() {
    let f = fixture();
    let err = evaluate(
        &f.dataset,
        &[est(1, 99, 1.0, Pose::identity())],
        Path::new("res.csv"),
        &EvalConfig::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("res.csv") && err.contains("99"), "{err}");
}

#[test]
fn metric_selection_leaves_the_others_null() {
    let f = fixture();
    let cfg = EvalConfig {
        metrics: [Metric::Adi].into_iter().collect(),
        ..EvalConfig::default()
    };
    let ev = evaluate(
        &f.dataset,
        &gt_as_results(&f.dataset),
        Path::new("r.csv"),
        &cfg,
    )
    .unwrap();
    let rep = Report::from_evaluation(&ev);
    assert_eq!(rep.overall.adi_auc, Some(100.0));
    assert_eq!(rep.overall.add_auc, None);
    assert_eq!(rep.overall.mssd_recall, None);
    // Object 1 is not symmetric, so ADD(-S) needs ADD, which was not computed.
    assert_eq!(rep.overall.ad_lt_01d, None);
    assert_eq!(rep.objects[&2].ad_lt_01d, Some(100.0));
    assert!("bogus".parse::<Metric>().is_err());
    assert_eq!("add-s-auc".parse::<Metric>(), Ok(Metric::Adi));
}

#[test]
fn report_files_are_written() {
    let f = fixture();
    let ev = evaluate(
        &f.dataset,
        &gt_as_results(&f.dataset),
        Path::new("r.csv"),
        &EvalConfig::default(),
    )
    .unwrap();
    let out = tempfile::tempdir().unwrap();
    let (_, paths) = write_report(&ev, out.path()).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&paths.json).unwrap()).unwrap();
    assert_eq!(json["overall"]["adi_auc"], 100.0);
    let md = std::fs::read_to_string(&paths.markdown).unwrap();
    assert!(md.contains("| **ALL** | 4 | 0 | 100.0 |"), "{md}");
    assert!(md.contains("2 cube2*"));
    let csv = std::fs::read_to_string(&paths.records_csv).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(image::open(&paths.curves_png).is_ok());
}
