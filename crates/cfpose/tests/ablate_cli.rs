//! `cfpose ablate` with several seeds (issue 17) on a tiny synthetic dataset, in the
//! equal-samples mode: every (variant, seed) run trains, the statistics in `ablation.json`
//! are those of each run's own `report.json`, and the table, chart and run folders appear;
//! `--resume` keeps the runs and trains only the missing ones.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod cli;
use cli::{fails, ok as cfpose, synth};

#[test]
fn slow_two_variants_two_seeds_give_intervals_that_match_the_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    synth(&data, "train", "4", "1", false);
    synth(&data, "test", "3", "2", true);
    let config = tmp.path().join("train.toml");
    std::fs::write(
        &config,
        "batch_size = 2\nval_samples = 0\nworkers = 1\nthreads = 1\n",
    )
    .unwrap();
    let out_dir = tmp.path().join("ablation");
    let (d, o, c) = (
        data.to_str().unwrap(),
        out_dir.to_str().unwrap(),
        config.to_str().unwrap(),
    );
    let args = |seeds: &'static str, epochs: &'static str, resume: bool| {
        let mut a = vec![
            "ablate",
            "--dataset",
            d,
            "--out",
            o,
            "--fusions",
            "densefusion,v1",
            "--epochs",
            epochs,
            "--seeds",
            seeds,
            "--seed",
            "3",
            "--replicates",
            "200",
            "--config",
            c,
        ];
        if resume {
            a.push("--resume");
        }
        a
    };
    let out = cfpose(&args("2", "2", false));
    assert!(out.contains("difference from densefusion"), "{out}");
    for run in [
        "densefusion/seed3",
        "densefusion/seed4",
        "v1/seed3",
        "v1/seed4",
    ] {
        assert!(
            out_dir.join(run).join("estimator.safetensors").is_file(),
            "{run} not trained"
        );
    }
    for f in ["ablation.md", "ablation.json", "ablation.png"] {
        assert!(out_dir.join(f).is_file(), "{f} missing");
    }
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(j["seeds"], serde_json::json!([3, 4]));
    for (what, eval_dir) in [("estimator", "eval"), ("refined", "eval_refined")] {
        let c = &j[what];
        assert_eq!(c["variants"], serde_json::json!(["densefusion", "v1"]));
        assert_eq!(c["baseline"], 0);
        assert_eq!(c["seeds"], 2);
        for (v, variant) in ["densefusion", "v1"].iter().enumerate() {
            for key in ["ad_auc", "ad_lt_2cm", "adi_auc", "adi_lt_2cm", "ad_lt_0.1d"] {
                let s = &c["stats"][v][key];
                for (k, seed) in ["seed3", "seed4"].iter().enumerate() {
                    let report_path = out_dir
                        .join(variant)
                        .join(seed)
                        .join(eval_dir)
                        .join("report.json");
                    let r: serde_json::Value =
                        serde_json::from_slice(&std::fs::read(&report_path).unwrap()).unwrap();
                    let want = r["overall"][key].as_f64().unwrap_or_else(|| {
                        panic!("{key} in {}: {}", report_path.display(), r["overall"])
                    });
                    let got = s["per_seed"][k].as_f64().unwrap();
                    assert!(
                        (want - got).abs() < 1e-9,
                        "{what} {variant} {seed} {key}: report {want}, statistics {got}"
                    );
                }
                let (lo, hi, mean) = (
                    s["interval"]["lo"].as_f64().unwrap(),
                    s["interval"]["hi"].as_f64().unwrap(),
                    s["mean"].as_f64().unwrap(),
                );
                assert!(
                    lo <= hi && (0.0..=100.0).contains(&mean),
                    "{what} {key}: {s}"
                );
            }
        }
        let d = &c["diffs"][1]["ad_auc"];
        let diff = d["diff"]["value"].as_f64().unwrap();
        let want = c["stats"][1]["ad_auc"]["mean"].as_f64().unwrap()
            - c["stats"][0]["ad_auc"]["mean"].as_f64().unwrap();
        assert!((diff - want).abs() < 1e-9, "{d}");
        let p = d["p_value"].as_f64().unwrap();
        assert!(p > 0.0 && p <= 1.0, "{d}");
        assert!(c["diffs"][0].as_object().unwrap().is_empty());
    }

    // The runs are kept: a second ablation into the same folder refuses without --resume,
    // refuses a changed schedule with it, and with it trains only the missing seed.
    let out = fails(&args("2", "2", false));
    assert!(
        out.contains("already holds a run") && out.contains("--resume"),
        "{out}"
    );
    let out = fails(&args("2", "3", true));
    assert!(out.contains("another training schedule"), "{out}");
    let weights = |run: &str| out_dir.join(run).join("estimator.safetensors");
    let before = std::fs::read(weights("v1/seed4")).unwrap();
    // A run stopped before its first checkpoint: its config and nothing else.
    let stopped = out_dir.join("densefusion/seed5");
    std::fs::create_dir_all(&stopped).unwrap();
    let config3 = std::fs::read_to_string(out_dir.join("densefusion/seed3/config.toml")).unwrap();
    assert_eq!(config3.matches("seed = 3").count(), 1, "{config3}");
    std::fs::write(
        stopped.join("config.toml"),
        config3.replace("seed = 3", "seed = 5"),
    )
    .unwrap();
    let out = cfpose(&args("3", "2", true));
    assert!(
        out.contains("densefusion seed 3: already trained, kept")
            && out.contains("v1 seed 4: already trained, kept")
            && out.contains("densefusion seed 5: no checkpoint yet")
            && out.contains("v1 seed 5: training"),
        "{out}"
    );
    assert_eq!(std::fs::read(weights("v1/seed4")).unwrap(), before);
    assert!(weights("densefusion/seed5").is_file() && weights("v1/seed5").is_file());
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(j["seeds"], serde_json::json!([3, 4, 5]));
    assert_eq!(j["refined"]["seeds"], 3);
}

#[test]
fn bad_seeds_are_refused() {
    for (seeds, want) in [("0", "a count N"), ("1,x", "a count N"), ("2,2", "twice")] {
        let out = fails(&[
            "ablate",
            "--dataset",
            "/nonexistent",
            "--epochs",
            "1",
            "--seeds",
            seeds,
        ]);
        assert!(out.contains(want), "--seeds {seeds}: {out}");
    }
    let out = fails(&["ablate", "--dataset", "/nonexistent"]);
    assert!(out.contains("--minutes"), "{out}");
}
