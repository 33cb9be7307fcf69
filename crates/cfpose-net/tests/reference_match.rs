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

mod common;
use common::{assert_close, python, read_case};

use std::path::Path;
use std::process::Command;

use cfpose_net::checkpoint::{LoadRules, load_into};
use cfpose_net::model::{Fusion, ModelConfig, PoseNet, PoseRefineNet};
use cfpose_net::pth::load_state_dict;
use tch::{Tensor, nn::VarStore};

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
fn slow_densefusion_variant_matches_the_pytorch_reference_at_batch_1_and_2() {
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
fn slow_mmcl_variants_match_the_pytorch_reference_with_nonzero_lambda() {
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
