//! `cfpose train` → `cfpose infer` → `cfpose eval` on a tiny synthetic dataset: the chain
//! runs, writes what it promises, and the evaluated mean ADD(-S) of the estimator agrees with
//! the validation dis the trainer logged on the same split.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod cli;
use cli::{fails, ok as cfpose, synth};

#[test]
fn slow_train_then_infer_then_eval_agree_with_the_logged_validation() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    synth(&data, "train", "4", "1", false);
    synth(&data, "test", "3", "2", true);
    let run = tmp.path().join("run");
    let (d, r) = (data.to_str().unwrap(), run.to_str().unwrap());
    let out = cfpose(&[
        "train",
        "--dataset",
        d,
        "--out",
        r,
        "--preset",
        "small",
        "--fusion",
        "v1",
        "--epochs",
        "2",
        "--batch-size",
        "2",
        "--crop",
        "resize:48",
        "--val-samples",
        "0",
        "--threads",
        "1",
        "--workers",
        "1",
        "--no-refiner",
    ]);
    assert!(out.contains("trained 2 epochs"), "{out}");
    for f in [
        "config.toml",
        "model.toml",
        "estimator.safetensors",
        "log.jsonl",
        "curves.png",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    // A second start in the same folder is refused, nothing overwritten.
    let again = fails(&["train", "--dataset", d, "--out", r]);
    assert!(again.contains("--resume"), "{again}");

    let csv = tmp.path().join("results.csv");
    let out = cfpose(&[
        "infer",
        "--dataset",
        d,
        "--split",
        "test",
        "--weights",
        r,
        "--refine",
        "0",
        "--out",
        csv.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    assert!(out.contains("estimates over 3 frames"), "{out}");
    let ev = tmp.path().join("eval");
    cfpose(&[
        "eval",
        "--dataset",
        d,
        "--results",
        csv.to_str().unwrap(),
        "--out",
        ev.to_str().unwrap(),
    ]);

    // Mean ADD(-S) (ADD-S for symmetric objects) of the evaluated estimates…
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ev.join("report.json")).unwrap()).unwrap();
    let records = std::fs::read_to_string(ev.join("records.csv")).unwrap();
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data.join("models").join("models_info.json")).unwrap(),
    )
    .unwrap();
    let symmetric = |obj: &str| {
        let o = &info[obj];
        o.get("symmetries_discrete").is_some() || o.get("symmetries_continuous").is_some()
    };
    let mut ad = Vec::new();
    for line in records.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let v: f64 = if symmetric(f[2]) { f[6] } else { f[5] }.parse().unwrap();
        ad.push(v);
    }
    assert_eq!(
        ad.len() as u64,
        report["overall"]["count"].as_u64().unwrap()
    );
    let eval_mean = ad.iter().sum::<f64>() / ad.len() as f64;
    // …against the last validation dis of the estimator in log.jsonl (same split, no
    // augmentation; other pixel choices and model point subsets, so not bit-equal).
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    let last = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .rfind(|v| v["kind"] == "epoch")
        .unwrap();
    let val = last["val_dis_estimator_m"].as_f64().unwrap();
    let ratio = eval_mean / val;
    assert!(
        (0.7..1.4).contains(&ratio),
        "eval mean ADD(-S) {eval_mean:.4} m vs logged validation dis {val:.4} m"
    );
}
