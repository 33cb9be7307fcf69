//! `cfpose eval` end to end: a tiny BOP dataset written here by hand (so the test needs no
//! download), the LM-O and YCB-V samples when `../shared/data` is present, and bad input.

// Fixture helpers outside #[test] functions may fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

fn cfpose() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cfpose"))
}

/// Two objects (a 100 mm cube; the same cube declared 180-degree symmetric about z), one
/// scene, two images; obj 1 in both, obj 2 in image 1.
fn tiny_bop(root: &Path) {
    let w = |p: &str, s: &str| {
        let path = root.join(p);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, s).unwrap();
    };
    let mut ply = String::from(
        "ply\nformat ascii 1.0\nelement vertex 27\nproperty float x\nproperty float y\n\
         property float z\nend_header\n",
    );
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                ply += &format!("{} {} {}\n", i * 50 - 50, j * 50 - 50, k * 50 - 50);
            }
        }
    }
    w("models_eval/obj_000001.ply", &ply);
    w("models_eval/obj_000002.ply", &ply);
    w(
        "models_eval/models_info.json",
        r#"{"1": {"diameter": 173.205, "min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100, "size_z": 100},
            "2": {"diameter": 173.205, "min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100, "size_z": 100,
                  "symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}}"#,
    );
    w(
        "camera.json",
        r#"{"cx": 320.0, "cy": 240.0, "fx": 600.0, "fy": 600.0, "width": 640, "height": 480, "depth_scale": 1.0}"#,
    );
    let k = r#""cam_K": [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0], "depth_scale": 1.0"#;
    w(
        "test/000000/scene_camera.json",
        &format!(r#"{{"1": {{{k}}}, "2": {{{k}}}}}"#),
    );
    let id = "[1, 0, 0, 0, 1, 0, 0, 0, 1]";
    w(
        "test/000000/scene_gt.json",
        &format!(
            r#"{{"1": [{{"cam_R_m2c": {id}, "cam_t_m2c": [0, 0, 800], "obj_id": 1}},
                      {{"cam_R_m2c": {id}, "cam_t_m2c": [150, 0, 900], "obj_id": 2}}],
                "2": [{{"cam_R_m2c": {id}, "cam_t_m2c": [-100, 50, 700], "obj_id": 1}}]}}"#
        ),
    );
}

fn run_eval(args: &[&str]) -> (bool, String, String) {
    let out = cfpose().arg("eval").args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Every overall score of a report at 100 (the ground truth scored against itself).
fn assert_all_100(r: &serde_json::Value, what: &str) {
    for key in [
        "add_auc",
        "adi_auc",
        "adi_lt_2cm",
        "ad_lt_0.1d",
        "mssd_recall",
        "mspd_recall",
    ] {
        assert_eq!(r["overall"][key], 100.0, "{what} {key}");
    }
}

/// `cfpose eval --dataset DS --gt-as-results --out OUT`.
fn run_eval_gt(ds: &Path, out: &Path) -> (bool, String, String) {
    let (ds, out) = (ds.to_str().unwrap(), out.to_str().unwrap());
    run_eval(&["--dataset", ds, "--gt-as-results", "--out", out])
}

/// `cfpose eval --dataset DS --results CSV EXTRA.. --out OUT`.
fn run_eval_csv(ds: &Path, csv: &Path, extra: &[&str], out: &Path) -> (bool, String, String) {
    let (ds, csv, out) = (
        ds.to_str().unwrap(),
        csv.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let args = [
        &["--dataset", ds, "--results", csv][..],
        extra,
        &["--out", out],
    ];
    run_eval(&args.concat())
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn ground_truth_scores_100_and_hand_made_results_score_as_computed() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    tiny_bop(&ds);
    let out = tmp.path().join("gt");
    let (ok, stdout, stderr) = run_eval_gt(&ds, &out);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("ADD-S AUC 100.00"), "{stdout}");
    let r = report(&out);
    assert_all_100(&r, "tiny");
    assert_eq!(r["overall"]["count"], 3);
    for f in ["report.md", "records.csv", "accuracy_curves.png"] {
        assert!(out.join(f).is_file(), "{f}");
    }

    // Image 1: obj 1 off by 10 mm in x, obj 2 turned 180 degrees about z (its symmetry).
    // Image 2: obj 1 missed.
    let csv = tmp.path().join("res.csv");
    std::fs::write(
        &csv,
        "scene_id,im_id,obj_id,score,R,t,time\n\
         0,1,1,0.9,1 0 0 0 1 0 0 0 1,10 0 800,0.5\n\
         0,1,2,0.8,-1 0 0 0 -1 0 0 0 1,150 0 900,0.5\n",
    )
    .unwrap();
    let out2 = tmp.path().join("res");
    let (ok, _, stderr) = run_eval_csv(&ds, &csv, &[], &out2);
    assert!(ok, "{stderr}");
    let r = report(&out2);
    let o1 = &r["objects"]["1"];
    assert_eq!(o1["count"], 2);
    assert_eq!(o1["missed"], 1);
    assert!((o1["add_mean_m"].as_f64().unwrap() - 0.01).abs() < 1e-9);
    // VOCap over [0.01, inf]: 0.01 * 1/2 + 0.09 * 1/2 = 0.05 -> 50 %.
    assert!((o1["add_auc"].as_f64().unwrap() - 50.0).abs() < 1e-9);
    let o2 = &r["objects"]["2"];
    assert_eq!(o2["ad_metric"], "adi");
    // The 180-degree turn maps the cube grid onto itself: ADD-S and MSSD are 0, ADD is not.
    assert_eq!(o2["adi_mean_m"], 0.0);
    assert!(o2["add_mean_m"].as_f64().unwrap() > 0.05);
    assert_eq!(o2["mssd_recall"], 100.0);
    assert_eq!(o2["ad_lt_0.1d"], 100.0);
    // Pooled: 2 of 3 instances within 0.1 d (17.3 mm).
    assert!((r["overall"]["ad_lt_0.1d"].as_f64().unwrap() - 200.0 / 3.0).abs() < 1e-9);

    // The DenseFusion LineMOD direction is selectable and reported.
    let out3 = tmp.path().join("dir");
    let (ok, _, _) = run_eval_csv(
        &ds,
        &csv,
        &["--adi-direction", "est-to-gt", "--metric", "adi"],
        &out3,
    );
    assert!(ok);
    let r = report(&out3);
    assert_eq!(r["adi_direction"], "est_to_gt");
    assert!(r["overall"]["add_auc"].is_null());
}

#[test]
fn bad_results_are_clear_errors_naming_file_line_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    tiny_bop(&ds);
    let cases = [
        ("0,1,1,0.9,1 0 0 0 1 0 0 0 2,0 0 800,0.5\n", "line 1", "R"),
        ("0,1,1,0.9,1 0 0 0 1 0 0 0 1,0 0,0.5\n", "line 1", "t"),
        (
            "0,1,1,NaN,1 0 0 0 1 0 0 0 1,0 0 800,0.5\n",
            "line 1",
            "score",
        ),
        ("0,1,77,0.9,1 0 0 0 1 0 0 0 1,0 0 800,0.5\n", "77", "object"),
    ];
    for (i, (row, where_, what)) in cases.iter().enumerate() {
        let csv = tmp.path().join(format!("bad{i}.csv"));
        std::fs::write(&csv, row).unwrap();
        let out = tmp.path().join(format!("out{i}"));
        let (ok, _, stderr) = run_eval_csv(&ds, &csv, &[], &out);
        assert!(!ok, "case {i} should fail");
        assert!(
            stderr.contains(&format!("bad{i}.csv"))
                && stderr.contains(where_)
                && stderr.contains(what),
            "case {i}: {stderr}"
        );
        assert!(
            !out.join("report.json").exists(),
            "no report after an error"
        );
    }
    let (ok, _, stderr) = run_eval(&[
        "--dataset",
        "/nonexistent/ds",
        "--gt-as-results",
        "--out",
        "x",
    ]);
    assert!(!ok && stderr.contains("/nonexistent/ds"), "{stderr}");
}

#[test]
fn real_samples_score_100_with_their_own_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, instances) in [("lmo_bop_sample", 38), ("ycbv_sample", 7)] {
        let Some(sample) = cfpose_testkit::shared_data(name) else {
            return;
        };
        let out = tmp.path().join(name);
        let (ok, _, stderr) = run_eval_gt(&sample, &out);
        assert!(ok, "{name}: {stderr}");
        let r = report(&out);
        assert_eq!(r["overall"]["count"], instances, "{name}");
        assert_all_100(&r, name);
    }
}
