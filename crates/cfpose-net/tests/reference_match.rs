//! The Rust network against our PyTorch reference (`tools/reference/`): the reference writes
//! random weights under DenseFusion's key names (legacy `.pth`, read here by `cfpose_net::pth`)
//! with fixed inputs and its outputs; the Rust estimator and refiner must reproduce them to
//! 1e-4 relative. Needs the project virtualenv's torch (made by scripts/setup.sh); skips with a
//! printed reason without it.
//!
//! Covered at `paper-ycbv`: the `densefusion` variant at B = 1 and B = 2, and every MMCL variant
//! (intra, inter, v1, v2, v3) at B = 1 (v1 also at B = 2) with every λ = 0.5, so the correlation
//! path changes the outputs. The reference's MMCL modules carry the Rust variable names
//! (`feat.mmcl2.{i}.{color,geometry}.{query,key,value}.*`, `feat.mmcl2.{i}.lambda_*`) in both the
//! estimator and the refiner (`refiner_mmcl` is on in the paper presets).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use cfpose_net::model::{Fusion, ModelConfig, PoseNet, PoseRefineNet};
use cfpose_net::pth::load_state_dict;
use cfpose_net::weights::{LoadRules, load_into};
use tch::{Kind, Tensor, nn::VarStore};

fn python() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let candidates = [
        std::env::var_os("VIRTUAL_ENV").map(|v| PathBuf::from(v).join("bin/python")),
        Some(root.join(".venv/bin/python")),
    ];
    for c in candidates.into_iter().flatten() {
        let ok = Command::new(&c)
            .args(["-c", "import torch"])
            .output()
            .is_ok_and(|o| o.status.success());
        if ok {
            return Some(c);
        }
    }
    println!("skipping: no python with torch (run scripts/setup.sh)");
    None
}

/// Runs `make_case.py` into a fresh temporary folder.
fn make_case(py: &Path, args: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/reference/make_case.py");
    let out = Command::new(py)
        .arg(script)
        .args(args)
        .arg("--out")
        .arg(dir.path())
        .env("PYTHONWARNINGS", "ignore")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "make_case.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

/// The tensors of a case (`case.json` + raw little-endian `.bin` files).
fn read_case(dir: &Path) -> BTreeMap<String, Tensor> {
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("case.json")).unwrap()).unwrap();
    let mut out = BTreeMap::new();
    for (name, t) in json["tensors"].as_object().unwrap() {
        let bytes = std::fs::read(dir.join(t["file"].as_str().unwrap())).unwrap();
        let shape: Vec<i64> = t["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        let tensor = match t["dtype"].as_str().unwrap() {
            "float32" => {
                let v: Vec<f32> = bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                Tensor::from_slice(&v)
            }
            "int64" => {
                let v: Vec<i64> = bytes
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                Tensor::from_slice(&v)
            }
            other => panic!("dtype {other}"),
        };
        out.insert(name.clone(), tensor.reshape(shape.as_slice()));
    }
    out
}

/// max |a - b| <= 1e-4 * max(1e-3, max |b|): 1e-4 relative to the tensor's scale.
fn assert_close(name: &str, a: &Tensor, b: &Tensor) {
    assert_eq!(a.size(), b.size(), "{name}: shapes");
    let a = a.to_kind(Kind::Double);
    let b = b.to_kind(Kind::Double);
    let diff = (&a - &b).abs().max().double_value(&[]);
    let scale = b.abs().max().double_value(&[]).max(1e-3);
    assert!(
        diff <= 1e-4 * scale,
        "{name}: max |diff| {diff:e} vs scale {scale:e}"
    );
}

fn check(case: &Path, fusion: Fusion) {
    let t = read_case(case);
    let mut cfg = ModelConfig::paper_ycbv();
    cfg.fusion = fusion;
    let rules = LoadRules::default();

    let mut vs = VarStore::new(tch::Device::Cpu);
    let estimator = PoseNet::new(&vs.root(), &cfg).unwrap();
    let sd = load_state_dict(&case.join("estimator.pth")).unwrap();
    load_into(&mut vs, &sd, &case.join("estimator.pth"), &rules).unwrap();
    let mut rvs = VarStore::new(tch::Device::Cpu);
    let refiner = PoseRefineNet::new(&rvs.root(), &cfg).unwrap();
    let sd = load_state_dict(&case.join("refiner.pth")).unwrap();
    load_into(&mut rvs, &sd, &case.join("refiner.pth"), &rules).unwrap();
    // Strict loading (no missing, no unexpected keys): the MMCL variables exist on both sides
    // under the same names, in the estimator and the refiner alike.
    for store in [&vs, &rvs] {
        let n_mmcl = store
            .variables()
            .keys()
            .filter(|k| k.starts_with("feat.mmcl2."))
            .count();
        assert_eq!(
            n_mmcl > 0,
            fusion != Fusion::DenseFusion,
            "{fusion}: {n_mmcl}"
        );
    }

    let obj = t["obj"].flatten(0, -1);
    let out =
        tch::no_grad(|| estimator.forward(&t["img"], &t["points"], &t["choose"], &obj, false))
            .unwrap();
    assert_close("pred_r", &out.pred_r, &t["pred_r"]);
    assert_close("pred_t", &out.pred_t, &t["pred_t"]);
    assert_close("pred_c", &out.pred_c, &t["pred_c"]);
    assert_close("emb", &out.emb, &t["emb"]);

    let best = out.best_pose(&t["points"]);
    let pose4 = |rot: &Tensor, trans: &Tensor| {
        let b = rot.size()[0];
        Tensor::cat(&[rot.shallow_clone(), trans.view([b, 3, 1])], 2) // [B, 3, 4]
    };
    let top = |m: &Tensor| m.narrow(1, 0, 3); // [B, 3, 4] of a [B, 4, 4]
    assert_close(
        "best_pose",
        &pose4(&best.rot, &best.trans),
        &top(&t["best_pose"]),
    );
    let refined = tch::no_grad(|| refiner.refine(best, &t["points"], &out.emb, &obj, 2)).unwrap();
    assert_close(
        "refined_pose",
        &pose4(&refined.rot, &refined.trans),
        &top(&t["refined_pose"]),
    );
}

#[test]
fn densefusion_variant_matches_the_pytorch_reference_at_batch_1_and_2() {
    let Some(py) = python() else { return };
    for batch in ["1", "2"] {
        let case = make_case(
            &py,
            &[
                "--preset",
                "paper-ycbv",
                "--fusion",
                "densefusion",
                "--batch",
                batch,
                "--seed",
                "3",
            ],
        );
        check(case.path(), Fusion::DenseFusion);
    }
}

#[test]
fn mmcl_variants_match_the_pytorch_reference_with_nonzero_lambda() {
    let Some(py) = python() else { return };
    let cases = [
        (Fusion::Intra, "1"),
        (Fusion::Inter, "1"),
        (Fusion::V1, "1"),
        (Fusion::V1, "2"),
        (Fusion::V2, "1"),
        (Fusion::V3, "1"),
    ];
    for (fusion, batch) in cases {
        let case = make_case(
            &py,
            &[
                "--preset",
                "paper-ycbv",
                "--fusion",
                fusion.name(),
                "--batch",
                batch,
                "--seed",
                "5",
                "--lambda",
                "0.5",
            ],
        );
        check(case.path(), fusion);
    }
}
