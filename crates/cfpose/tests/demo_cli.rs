//! `cfpose demo --rescore` on a demo folder: the evaluation steps rerun on its data and
//! weights without synthesising or training, and a folder that is not a demo's is refused by
//! name.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod cli;
use cli::{fails, ok};

use cfpose_net::checkpoint::{Bundle, ModelCard, ObjectEntry};
use cfpose_net::model::ModelConfig;
use cfpose_net::model::segnet::SegNetConfig;
use cfpose_net::seg::{SegCard, Segmenter};

#[test]
fn rescore_evaluates_an_existing_demo_folder_without_training() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    // Not a demo folder yet: refused, naming what is missing.
    let e = fails(&["demo", "--out", &s(&demo), "--rescore"]);
    assert!(e.contains("--rescore") && e.contains("data"), "{e}");
    // The folder a demo leaves: data/ with its test split, run/ with pose and segmentation
    // weights (fresh ones: the test checks the steps, not the accuracy).
    cli::synth(&demo.join("data"), "test", "2", "5", false);
    let objects = ObjectEntry::builtin();
    let card = ModelCard::new(
        ModelConfig::small().with_objects(objects.len()),
        objects,
        "test".into(),
    )
    .unwrap();
    let run = demo.join("run");
    Bundle::new(card, tch::Device::Cpu)
        .unwrap()
        .save(&run)
        .unwrap();
    let e = fails(&["demo", "--out", &s(&demo), "--rescore"]);
    assert!(e.contains("segmentation"), "{e}");
    let names: Vec<(u32, String)> = cfpose_data::objects::builtin_objects()
        .into_iter()
        .map(|o| (o.obj_id, o.name.to_string()))
        .collect();
    let seg = SegCard::new(SegNetConfig::small(0), &names, "test".into()).unwrap();
    Segmenter::new(seg, tch::Device::Cpu)
        .unwrap()
        .save(&run.join("segmentation"))
        .unwrap();
    let text = ok(&["demo", "--out", &s(&demo), "--rescore", "--threads", "2"]);
    assert!(!text.contains("1/5") && text.contains("4/5"), "{text}");
    assert!(text.contains("test mIoU"), "{text}");
    assert!(text.contains("pixels grown by it"), "{text}");
    for tag in ["refined_segmented", "refined_gt", "refined_turns_segmented"] {
        assert!(
            demo.join(format!("eval_{tag}/report.json")).is_file(),
            "{tag}: {text}"
        );
        assert!(demo.join(format!("results_{tag}.csv")).is_file());
    }
    // Nothing was trained: the weights are the ones given.
    assert!(!run.join("config.toml").exists());
    // --rescore and --overwrite contradict each other.
    fails(&["demo", "--out", &s(&demo), "--rescore", "--overwrite"]);
    // A new run into the folder is refused before anything is written there (the YCB-Video
    // recipe would build its model set first).
    let e = fails(&[
        "demo",
        "--out",
        &s(&demo),
        "--objects",
        "ycbv",
        "--meshes",
        &s(&tmp.path().join("no_meshes")),
    ]);
    assert!(e.contains("--overwrite"), "{e}");
    assert!(!demo.join("models").exists());
}

#[test]
fn out_of_range_shares_are_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    let out = demo.to_str().unwrap();
    for (flag, value) in [
        ("--segment-masks", "1.5"),
        ("--segment-masks", "-0.1"),
        ("--segment-masks", "NaN"),
        ("--seg-share", "1"),
        ("--seg-share", "0"),
        ("--grow-masks-cm", "-1"),
        ("--grow-masks-cm", "inf"),
    ] {
        let e = fails(&["demo", "--out", out, &format!("{flag}={value}")]);
        assert!(e.contains(flag), "{flag} {value}: {e}");
        assert!(!demo.exists(), "{flag} {value}: the folder was created");
    }
    // The built-in demo renders the plain look already: nothing to switch off.
    let e = fails(&["demo", "--out", out, "--disable", "lights"]);
    assert!(e.contains("--disable") && e.contains("ycbv"), "{e}");
    assert!(!demo.exists());
    // An element the generator does not know is refused by clap, naming the flag.
    let e = fails(&[
        "demo",
        "--out",
        out,
        "--objects",
        "ycbv",
        "--disable",
        "fog",
    ]);
    assert!(e.contains("--disable") && e.contains("fog"), "{e}");
    assert!(!demo.exists());
}
