//! `cfpose synth` → `cfpose train-seg` → `cfpose eval-seg` on a tiny synthetic dataset: the
//! chain runs, writes its weights and reports, prints an mIoU that agrees with the report,
//! and a broken weights folder is an error naming the file.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod cli;
use cli::{fails, ok as cfpose, synth};

#[test]
fn slow_train_seg_then_eval_seg_print_an_miou_and_bad_weights_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    synth(&data, "train", "4", "1", false);
    synth(&data, "test", "2", "2", true);
    let run = tmp.path().join("run");
    let (d, r) = (data.to_str().unwrap(), run.to_str().unwrap());
    let out = cfpose(&[
        "train-seg",
        "--dataset",
        d,
        "--out",
        r,
        "--preset",
        "small",
        "--epochs",
        "3",
        "--batch-size",
        "2",
        "--threads",
        "1",
        "--seed",
        "3",
    ]);
    assert!(out.contains("trained 3 epochs"), "{out}");
    assert!(out.contains("val mIoU"), "{out}");
    for f in [
        "seg_train.toml",
        "seg.toml",
        "segnet.safetensors",
        "log.jsonl",
        "best/seg.toml",
        "best/segnet.safetensors",
        "best/best.json",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    // A second start in the same folder is refused.
    let text = fails(&["train-seg", "--dataset", d, "--out", r]);
    assert!(text.contains("already holds"), "{text}");

    let report_dir = tmp.path().join("eval");
    let labels_dir = tmp.path().join("labels");
    let out = cfpose(&[
        "eval-seg",
        "--dataset",
        d,
        "--split",
        "test",
        "--weights",
        r,
        "--out",
        report_dir.to_str().unwrap(),
        "--save-labels",
        labels_dir.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report_dir.join("seg_report.json")).unwrap())
            .unwrap();
    let miou = report["miou"].as_f64().unwrap();
    assert!(
        out.contains(&format!("mIoU {:.1} %", miou * 100.0)),
        "{out}"
    );
    assert!(out.contains("background") && out.contains("IoU %"), "{out}");
    assert_eq!(report["frames"].as_u64(), Some(2));
    assert!(report_dir.join("seg_report.md").is_file());
    // The label PNGs sit where `cfpose infer --masks` looks (scene 0, images 0 and 1) and
    // hold the ids of the report's predicted pixel counts.
    let mut predicted = std::collections::BTreeMap::<u64, u64>::new();
    for im in 0..2 {
        let p = labels_dir.join("000000").join(format!("{im:06}.png"));
        let map = cfpose_data::masks::LabelMap::read_png(&p, Some((320, 240))).unwrap();
        for l in map.labels {
            *predicted.entry(u64::from(l)).or_default() += 1;
        }
    }
    for c in report["classes"].as_array().unwrap() {
        let id = c["obj_id"].as_u64().unwrap();
        let n = c["predicted_pixels"].as_u64().unwrap();
        assert_eq!(predicted.get(&id).copied().unwrap_or(0), n, "object {id}");
    }
    // eval-seg reads best/, which train-seg picked by this split's mIoU.
    let best: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("best/best.json")).unwrap())
            .unwrap();
    assert!((best["val_miou"].as_f64().unwrap() - miou).abs() < 1e-9);

    // A folder without weights, and one whose card has a bad field.
    let bad = tmp.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::copy(run.join("seg.toml"), bad.join("seg.toml")).unwrap();
    let eval_bad = |w: &std::path::Path| {
        fails(&["eval-seg", "--dataset", d, "--weights", w.to_str().unwrap()])
    };
    let text = eval_bad(&bad);
    assert!(text.contains("segnet.safetensors"), "{text}");
    let card = std::fs::read_to_string(bad.join("seg.toml")).unwrap();
    std::fs::write(
        bad.join("seg.toml"),
        card.replace("input_downscale = 2", "input_downscale = -2"),
    )
    .unwrap();
    let text = eval_bad(&bad);
    assert!(
        text.contains("seg.toml") && text.contains("config.input_downscale"),
        "{text}"
    );
}
