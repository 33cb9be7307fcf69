//! `cfpose models` end to end: a tiny generated mesh folder (always), and the 21 real YCB
//! meshes of `../shared/data/ycb_textured` checked against YCB-Video's `points.xyz` models
//! (skipped when the shared data is absent; required under CI).

// Fixture helpers outside #[test] functions may fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use cfpose_data::dataset::bop::MODELS_INFO;
use cfpose_data::dataset::ycbv::YCBV_CLASSES;
use cfpose_data::mesh::{LengthUnit, load_mesh, load_points_xyz};
use cfpose_data::model_set::{MODEL_NAMES, read_model_names};
use cfpose_data::synth::load_object_dir;
use cfpose_geom::kdtree::KdTree;

/// Objects whose google_16k OBJ holds `vn nan nan nan` lines.
const NAN_NORMAL_CLASSES: [&str; 3] = ["007_tuna_fish_can", "025_mug", "051_large_clamp"];
/// Largest relative diameter difference to YCB-Video's `points.xyz` models.
const MAX_DIAMETER_DIFF: f64 = 0.05;
/// Largest median distance (m) from a `points.xyz` point to the written model's vertices.
const MAX_MEDIAN_SURFACE_DIST_M: f64 = 0.003;

fn models(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cfpose"))
        .arg("models")
        .args(args)
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn a_generated_mesh_becomes_a_model_set_and_a_rerun_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("meshes");
    std::fs::create_dir_all(&src).unwrap();
    // A 60 mm tetrahedron in millimetres, one NaN normal.
    std::fs::write(
        src.join("tet.obj"),
        "v 0 0 0\nv 60 0 0\nv 0 60 0\nv 0 0 60\nvn 0 0 -1\nvn nan nan nan\n\
         f 1//1 3//1 2//2\nf 1//1 2//2 4//1\nf 1//1 4//1 3//1\nf 2//2 3//1 4//1\n",
    )
    .unwrap();
    let out = d.path().join("models");
    let (s, o) = (src.to_str().unwrap(), out.to_str().unwrap());
    let r = models(&["--from", s, "--out", o]);
    let (stdout, stderr) = (text(&r.stdout), text(&r.stderr));
    assert!(r.status.success(), "{stderr}");
    assert!(
        stdout.contains("tet") && stdout.contains("84.9"),
        "{stdout}"
    );
    assert!(stdout.contains("unit Millimetre (detected)"), "{stdout}");
    assert!(stderr.contains("tet.obj: repaired"), "{stderr}");
    assert!(out.join("obj_000001.ply").is_file() && out.join(MODELS_INFO).is_file());
    let objects = load_object_dir(&out, LengthUnit::Millimetre).unwrap();
    assert_eq!(objects[0].name, "tet");

    let r = models(&["--from", s, "--out", o]);
    assert!(!r.status.success());
    assert!(
        text(&r.stderr).contains("--overwrite"),
        "{}",
        text(&r.stderr)
    );
    let r = models(&["--from", s, "--out", o, "--overwrite", "--symmetric", "7"]);
    assert!(!r.status.success());
    assert!(
        text(&r.stderr).contains("object id 7"),
        "{}",
        text(&r.stderr)
    );
    let r = models(&["--from", s, "--out", o, "--overwrite", "--unit", "inch"]);
    assert!(!r.status.success());
}

/// Median distance from each of `points` to the nearest of `vertices`.
fn median_nearest(points: &[[f64; 3]], vertices: &[[f64; 3]]) -> f64 {
    let tree = KdTree::new(vertices);
    let mut d: Vec<f64> = tree.nearest_each(points).map(|(_, d2)| d2.sqrt()).collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn the_21_ycb_meshes_match_ycbv_models() {
    let Some(data) = cfpose_testkit::shared_data("ycb_textured") else {
        return;
    };
    let Some(ycbv) = cfpose_testkit::shared_data("ycbv_sample/models") else {
        return;
    };
    let Some(config) = cfpose_testkit::shared_data("densefusion_config") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("models");
    let transforms = data.join("to_ycbv_frame.txt");
    let ids = config.join("ycb_classes.txt");
    let r = models(&[
        "--from",
        data.to_str().unwrap(),
        "--transforms",
        transforms.to_str().unwrap(),
        "--ids",
        ids.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, stderr) = (text(&r.stdout), text(&r.stderr));
    assert!(r.status.success(), "{stderr}");
    assert!(
        stdout.contains("21 models (21 textured, 8 symmetric"),
        "{stdout}"
    );
    for class in NAN_NORMAL_CLASSES {
        let warned = stderr
            .lines()
            .any(|l| l.contains(class) && l.contains("repaired") && l.contains("normal"));
        assert!(warned, "{class}: no repair warning in\n{stderr}");
    }

    let names = read_model_names(&out.join(MODEL_NAMES)).unwrap();
    let want: Vec<(u32, String)> = YCBV_CLASSES
        .iter()
        .enumerate()
        .map(|(i, c)| (i as u32 + 1, c.to_string()))
        .collect();
    assert_eq!(names.into_iter().collect::<Vec<_>>(), want);

    let objects = load_object_dir(&out, LengthUnit::Millimetre).unwrap();
    assert_eq!(objects.len(), 21);
    let symmetric: Vec<u32> = objects
        .iter()
        .filter(|o| o.symmetries.is_symmetric())
        .map(|o| o.obj_id)
        .collect();
    assert_eq!(symmetric, vec![1, 13, 14, 16, 18, 19, 20, 21]);
    for (o, class) in objects.iter().zip(YCBV_CLASSES) {
        assert_eq!(o.name, class);
        assert!(o.texture.is_some(), "{class}: no texture");
        let png = out.join(format!("obj_{:06}.png", o.obj_id));
        assert_eq!(
            std::fs::read(&png).unwrap(),
            std::fs::read(data.join(class).join("texture_map.png")).unwrap(),
            "{class}"
        );
        let xyz = load_points_xyz(&ycbv.join(class).join("points.xyz")).unwrap();
        let want_d = cfpose_geom::model::diameter(&xyz);
        let got_d = cfpose_data::synth::model_diameter(&o.mesh.vertices_m);
        assert!(
            (got_d - want_d).abs() / want_d < MAX_DIAMETER_DIFF,
            "{class}: diameter {got_d} m vs points.xyz {want_d} m"
        );
    }
    for class in ["005_tomato_soup_can", "006_mustard_bottle", "025_mug"] {
        let id = YCBV_CLASSES.iter().position(|c| *c == class).unwrap() + 1;
        let ply = load_mesh(
            &out.join(format!("obj_{id:06}.ply")),
            LengthUnit::Millimetre,
        )
        .unwrap();
        let xyz = load_points_xyz(&ycbv.join(class).join("points.xyz")).unwrap();
        let m = median_nearest(&xyz, &ply.vertices_m);
        assert!(
            m < MAX_MEDIAN_SURFACE_DIST_M,
            "{class}: median {m} m from points.xyz"
        );
    }
}
