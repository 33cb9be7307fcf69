//! `cfpose predict` on files a user would have: a generated RGB-D frame written as PNGs with
//! a BOP `camera.json`, masks as a label PNG or a boxes file, and a BOP folder of frames; and
//! the errors of bad input (sizes, 8-bit depth, a wrong depth scale, a missing camera file,
//! an object the weights do not know). `cfpose bench` runs on fresh weights.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod cli;
use cli::{fails, ok};
use std::path::{Path, PathBuf};

use cfpose_data::imageio;
use cfpose_net::checkpoint::{Bundle, ModelCard, ObjectEntry};
use cfpose_net::model::ModelConfig;
use image::{GrayImage, ImageBuffer, Luma};

/// Fresh `small` weights for the nine built-in objects (poses are not accurate; the test
/// checks the plumbing, formats and errors, not accuracy).
fn weights(dir: &Path) -> PathBuf {
    let objects = ObjectEntry::builtin();
    let config = ModelConfig::small().with_objects(objects.len());
    let card = ModelCard::new(config, objects, "test".into()).unwrap();
    let w = dir.join("weights");
    Bundle::new(card, tch::Device::Cpu)
        .unwrap()
        .save(&w)
        .unwrap();
    w
}

struct Files {
    rgb: PathBuf,
    depth: PathBuf,
    camera: PathBuf,
    labels: PathBuf,
    boxes: PathBuf,
    ids: Vec<u32>,
}

/// A generated 320x240 frame of three objects, written as a user would have it.
fn frame_files(dir: &Path) -> Files {
    let ex = cfpose_data::synth::example_frame(320, 240, 3, 11).unwrap();
    let (w, h) = (ex.frame.width(), ex.frame.height());
    let rgb = dir.join("a.png");
    imageio::write_rgb(&rgb, &ex.frame.rgb).unwrap();
    let depth = dir.join("a_depth.png");
    let raw: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(w, h, |x, y| {
        let d = ex.frame.depth_m[(y * w + x) as usize];
        Luma([if d.is_finite() && d > 0.0 {
            (d * 1000.0).round() as u16
        } else {
            0
        }])
    });
    imageio::write_depth16(&depth, &raw).unwrap();
    let k = ex.intrinsics;
    let camera = dir.join("camera.json");
    std::fs::write(
        &camera,
        format!(
            r#"{{"fx": {}, "fy": {}, "cx": {}, "cy": {}, "width": {w}, "height": {h}, "depth_scale": 1.0}}"#,
            k.fx, k.fy, k.cx, k.cy
        ),
    )
    .unwrap();
    let mut labels = vec![0u32; (w * h) as usize];
    let mut boxes = Vec::new();
    for inst in &ex.instances {
        for (l, &m) in labels.iter_mut().zip(&inst.mask) {
            if m {
                *l = inst.obj_id;
            }
        }
        let b = cfpose_data::synth::frame::mask_bbox(&inst.mask, w).unwrap();
        boxes.push(format!(
            r#"{{"obj_id": {}, "bbox": [{}, {}, {}, {}]}}"#,
            inst.obj_id, b[0], b[1], b[2], b[3]
        ));
    }
    let label_path = dir.join("a_label.png");
    cfpose_data::masks::LabelMap::new(w, h, labels)
        .unwrap()
        .write_png(&label_path)
        .unwrap();
    let boxes_path = dir.join("boxes.json");
    std::fs::write(&boxes_path, format!("[{}]", boxes.join(","))).unwrap();
    let mut ids: Vec<u32> = ex.instances.iter().map(|i| i.obj_id).collect();
    ids.sort_unstable();
    ids.dedup();
    Files {
        rgb,
        depth,
        camera,
        labels: label_path,
        boxes: boxes_path,
        ids,
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `cfpose predict` on the single frame `f` with `weights`, `masks` and `out`, plus `extra`.
fn predict_frame<'a>(
    weights: &'a str,
    f: &'a Files,
    masks: &'a str,
    out: &'a Path,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut a = vec![
        "predict",
        "--weights",
        weights,
        "--rgb",
        s(&f.rgb),
        "--depth",
        s(&f.depth),
        "--camera",
        s(&f.camera),
        "--masks",
        masks,
        "--out",
        s(out),
    ];
    a.extend_from_slice(extra);
    a
}

#[test]
fn single_frame_writes_poses_csv_and_overlay() {
    let tmp = tempfile::tempdir().unwrap();
    let w = weights(tmp.path());
    let f = frame_files(tmp.path());
    let out = tmp.path().join("out");
    let text = ok(&predict_frame(s(&w), &f, s(&f.labels), &out, &[]));
    assert!(text.contains("poses.json"), "{text}");
    // The library's reader takes the file (and checks every rotation).
    let read = cfpose_data::poses_file::PosesFile::read(&out.join("poses.json")).unwrap();
    assert_eq!(read.frames.len(), 1);
    let t = read.frames[0].timings_ms;
    // Masks were given: no segmentation stage; the estimator ran.
    assert!(
        t.segmentation.is_none() && t.estimator.is_some_and(|v| v > 0.0),
        "{t:?}"
    );
    let poses: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("poses.json")).unwrap()).unwrap();
    let frames = poses["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 1);
    let objects = frames[0]["objects"].as_array().unwrap();
    let mut got: Vec<u32> = objects
        .iter()
        .map(|o| o["obj_id"].as_u64().unwrap() as u32)
        .collect();
    got.sort_unstable();
    assert_eq!(got, f.ids, "one pose per object of the label PNG");
    for o in objects {
        let r: Vec<Vec<f64>> = serde_json::from_value(o["R"].clone()).unwrap();
        let t: Vec<f64> = serde_json::from_value(o["t_m"].clone()).unwrap();
        let q: Vec<f64> = serde_json::from_value(o["quaternion_wxyz"].clone()).unwrap();
        // R is a rotation, the quaternion a unit one, t metres in front of the camera.
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                assert!((dot - f64::from(u8::from(i == j))).abs() < 1e-6, "{r:?}");
            }
        }
        assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(t[2] > 0.2 && t[2] < 3.0, "t {t:?} m");
        assert!(!o["name"].as_str().unwrap().is_empty());
        let c = o["confidence"].as_f64().unwrap();
        assert!(c > 0.0 && c < 1.0);
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + objects.len(), "{csv}");
    let overlay = image::open(out.join("overlay.png")).unwrap();
    assert_eq!((overlay.width(), overlay.height()), (320, 240));

    // Only some objects.
    let out2 = tmp.path().join("out2");
    let one = f.ids[0].to_string();
    ok(&predict_frame(
        s(&w),
        &f,
        s(&f.labels),
        &out2,
        &["--objects", &one, "--no-overlay"],
    ));
    let poses: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("poses.json")).unwrap()).unwrap();
    assert_eq!(poses["frames"][0]["objects"].as_array().unwrap().len(), 1);
    assert!(!out2.join("overlay.png").exists());
}

#[test]
fn bad_input_gives_errors_that_say_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let w = weights(tmp.path());
    let f = frame_files(tmp.path());
    let out = tmp.path().join("out");
    let base = |rgb: &Path, depth: &Path| -> Vec<String> {
        [
            "predict",
            "--weights",
            s(&w),
            "--rgb",
            s(rgb),
            "--depth",
            s(depth),
            "--masks",
            s(&f.labels),
            "--out",
            s(&out),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect()
    };
    let with = |mut v: Vec<String>, extra: &[&str]| -> Vec<String> {
        v.extend(extra.iter().map(|x| x.to_string()));
        v
    };
    let call = |v: Vec<String>| fails(&v.iter().map(String::as_str).collect::<Vec<_>>());

    // No camera file.
    let e = call(base(&f.rgb, &f.depth));
    assert!(e.contains("--camera"), "{e}");
    let e = call(with(base(&f.rgb, &f.depth), &["--camera", "nope.json"]));
    assert!(e.contains("nope.json"), "{e}");
    // A depth scale that puts everything beyond 20 m.
    let e = call(with(
        base(&f.rgb, &f.depth),
        &["--camera", s(&f.camera), "--depth-scale", "100"],
    ));
    assert!(
        e.contains("farther than 20 m") && e.contains("depth scale"),
        "{e}"
    );
    // RGB and depth of different sizes.
    let small_depth = tmp.path().join("small_depth.png");
    let raw: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_pixel(160, 120, Luma([800]));
    imageio::write_depth16(&small_depth, &raw).unwrap();
    let e = call(with(
        base(&f.rgb, &small_depth),
        &["--camera", s(&f.camera)],
    ));
    assert!(e.contains("160x120") && e.contains("320x240"), "{e}");
    // 8-bit depth.
    let d8 = tmp.path().join("d8.png");
    imageio::write_mask(&d8, &GrayImage::from_pixel(320, 240, Luma([90]))).unwrap();
    let e = call(with(base(&f.rgb, &d8), &["--camera", s(&f.camera)]));
    assert!(e.contains("8-bit depth"), "{e}");
    // An object the weights do not know, in the masks and in --objects.
    let unknown = tmp.path().join("unknown.png");
    let mut labels = vec![0u32; 320 * 240];
    labels[..2000].iter_mut().for_each(|l| *l = 42);
    cfpose_data::masks::LabelMap::new(320, 240, labels)
        .unwrap()
        .write_png(&unknown)
        .unwrap();
    let e = fails(&predict_frame(s(&w), &f, s(&unknown), &out, &[]));
    assert!(e.contains("object id 42"), "{e}");
    let e = call(with(
        base(&f.rgb, &f.depth),
        &["--camera", s(&f.camera), "--objects", "77"],
    ));
    assert!(e.contains("77"), "{e}");
    // Weights that are not there.
    let e = fails(&predict_frame(
        "no_such_weights",
        &f,
        s(&f.labels),
        &out,
        &[],
    ));
    assert!(e.contains("no_such_weights"), "{e}");
    // Weights whose tensors are another preset's: the card says wider layers than the
    // safetensors hold.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    for f in ["estimator.safetensors", "refiner.safetensors"] {
        std::fs::copy(w.join(f), other.join(f)).unwrap();
    }
    let card = std::fs::read_to_string(w.join("model.toml")).unwrap();
    assert!(card.contains("emb = 32"), "{card}");
    std::fs::write(
        other.join("model.toml"),
        card.replace("emb = 32", "emb = 64"),
    )
    .unwrap();
    let e = fails(&predict_frame(s(&other), &f, s(&f.labels), &out, &[]));
    assert!(
        e.contains("estimator.safetensors") && e.contains("shape"),
        "{e}"
    );
    // Boxes (and the default, `seg`) need segmentation weights.
    let e = fails(&predict_frame(s(&w), &f, s(&f.boxes), &out, &[]));
    assert!(e.contains("train-seg") && e.contains("segmentation"), "{e}");
    // Nothing was written by the failed runs.
    assert!(!out.join("poses.json").exists());
}

#[test]
fn boxes_and_the_default_use_the_segmentation_weights_beside_the_pose_weights() {
    use cfpose_net::model::segnet::SegNetConfig;
    use cfpose_net::seg::{SegCard, Segmenter};
    let tmp = tempfile::tempdir().unwrap();
    let w = weights(tmp.path());
    let objects: Vec<(u32, String)> = cfpose_data::objects::builtin_objects()
        .into_iter()
        .map(|o| (o.obj_id, o.name.to_string()))
        .collect();
    let card = SegCard::new(SegNetConfig::small(0), &objects, "test".into()).unwrap();
    Segmenter::new(card, tch::Device::Cpu)
        .unwrap()
        .save(&w.join("segmentation"))
        .unwrap();
    let f = frame_files(tmp.path());
    for (masks, name) in [(s(&f.boxes), "boxes"), ("seg", "seg")] {
        let out = tmp.path().join(name);
        ok(&predict_frame(
            s(&w),
            &f,
            masks,
            &out,
            &["--min-mask-pixels", "1"],
        ));
        let poses: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("poses.json")).unwrap())
                .unwrap();
        let fr = &poses["frames"][0];
        let posed = fr["objects"].as_array().unwrap().len();
        let lost = fr["lost"].as_array().unwrap().len();
        if name == "boxes" {
            // One mask per box: each object is posed or reported lost, none vanishes.
            assert_eq!(posed + lost, f.ids.len(), "{fr}");
        }
        assert!(
            fr["timings_ms"]["segmentation"].as_f64().unwrap() > 0.0,
            "{fr}"
        );
    }
}

#[test]
fn folder_mode_reads_a_bop_dataset_with_its_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let w = weights(tmp.path());
    let data = tmp.path().join("data");
    ok(&[
        "synth",
        "--out",
        s(&data),
        "--split",
        "test",
        "--scenes",
        "1",
        "--frames",
        "2",
        "--size",
        "320x240",
        "--seed",
        "5",
    ]);
    let out = tmp.path().join("out");
    ok(&[
        "predict",
        "--weights",
        s(&w),
        "--frames",
        s(&data),
        "--split",
        "test",
        "--masks",
        "gt",
        "--out",
        s(&out),
    ]);
    let poses: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("poses.json")).unwrap()).unwrap();
    let frames = poses["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    let ds = cfpose_data::Dataset::open(&data, None, "test", None).unwrap();
    for (fj, fi) in frames.iter().zip(&ds.frames) {
        assert_eq!(fj["im_id"].as_u64().unwrap() as u32, fi.im_id);
        let n = fj["objects"].as_array().unwrap().len() + fj["lost"].as_array().unwrap().len();
        assert_eq!(
            n,
            fi.instances.len(),
            "every GT instance is posed or reported lost"
        );
        let name = fj["name"].as_str().unwrap();
        assert!(out.join("overlays").join(format!("{name}.png")).is_file());
    }
}

#[test]
fn bench_reports_every_stage_and_the_batch_gain() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("bench.json");
    let text = ok(&[
        "bench",
        "--preset",
        "small",
        "--reps",
        "2",
        "--objects",
        "3",
        "--json",
        s(&json),
    ]);
    for stage in ["estimator", "refiner", "total", "one by one"] {
        assert!(text.contains(stage), "{stage}: {text}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["frames"], 2);
    assert!(v["estimator"]["mean_ms"].as_f64().unwrap() > 0.0);
    assert!(
        v["estimator"]["p95_ms"].as_f64().unwrap()
            >= v["estimator"]["mean_ms"].as_f64().unwrap() * 0.5
    );
    assert!(v["batch_over_one_by_one"].as_f64().unwrap() > 0.0);
}

#[test]
fn icp_runs_on_request_says_when_it_cannot_and_checks_its_settings() {
    let tmp = tempfile::tempdir().unwrap();
    let w = weights(tmp.path());
    let f = frame_files(tmp.path());
    // `predict --icp` (or FLAG) into `out/NAME`: what it printed and the poses it wrote.
    let run_with = |name: &str, flag: &str| {
        let out = tmp.path().join(name);
        let text = ok(&predict_frame(
            s(&w),
            &f,
            s(&f.labels),
            &out,
            &[flag, "--no-overlay"],
        ));
        let poses = cfpose_data::poses_file::PosesFile::read(&out.join("poses.json")).unwrap();
        (text, poses.frames.into_iter().next().unwrap())
    };
    let run = |name: &str| run_with(name, "--icp");
    // Weights without surface points: a warning, and the poses are the networks'.
    let (text, bare) = run("bare");
    assert!(
        text.contains("no surface points") && text.contains("points.safetensors"),
        "{text}"
    );
    assert!(bare.objects.iter().all(|o| o.icp_accepted.is_none()));
    // With the built-in objects' surface points beside the weights, every object is fitted
    // (or its fit refused) and the stage is timed.
    let points: std::collections::BTreeMap<u32, Vec<[f64; 3]>> =
        cfpose_data::objects::builtin_objects()
            .into_iter()
            .map(|o| (o.obj_id, o.mesh.surface_points(2000, u64::from(o.obj_id))))
            .collect();
    cfpose_net::checkpoint::save_object_points(&w, &points).unwrap();
    let (text, frame) = run("icp");
    assert!(!text.contains("no surface points"), "{text}");
    assert!(
        frame.objects.iter().all(|o| o.icp_accepted.is_some()),
        "{frame:?}"
    );
    assert!(
        frame.timings_ms.icp.is_some_and(|v| v > 0.0),
        "{:?}",
        frame.timings_ms
    );
    assert!(frame.objects.iter().all(|o| o.turned.is_none()));
    // `--turns` (implies the ICP): every object says whether a turn was taken, and weights
    // without point colours get a warning that the depth alone judges.
    let (text, turned) = run_with("turns", "--turns");
    assert!(
        text.contains("no point colours") && text.contains("point_colours.safetensors"),
        "{text}"
    );
    assert!(
        turned
            .objects
            .iter()
            .all(|o| o.turned.is_some() && o.icp_accepted.is_some()),
        "{turned:?}"
    );
    let samples: std::collections::BTreeMap<u32, cfpose_data::mesh::SurfaceSamples> =
        cfpose_data::objects::builtin_objects()
            .into_iter()
            .map(|o| {
                let s = o
                    .mesh
                    .surface_samples(2000, u64::from(o.obj_id), o.texture.as_ref());
                (o.obj_id, s)
            })
            .collect();
    cfpose_net::checkpoint::save_object_samples(&w, &samples).unwrap();
    let (text, _) = run_with("turns_coloured", "--turns");
    assert!(!text.contains("no point colours"), "{text}");
    // Settings out of range name the flag and the field.
    let out = tmp.path().join("bad");
    let e = fails(&predict_frame(
        s(&w),
        &f,
        s(&f.labels),
        &out,
        &["--icp", "--icp-max-distance-cm=-1"],
    ));
    assert!(
        e.contains("--icp") && e.contains("max_correspondence_m"),
        "{e}"
    );
}
