//! `cfpose import-densefusion` end to end against the PyTorch reference (`tools/reference/`):
//! `make_case.py` writes random weights under DenseFusion's key names as legacy `.pth` files
//! (as the released checkpoints are) plus the outputs for fixed inputs; the test re-saves them
//! wrapped as a whole-model `DataParallel` (`module.` on every key) and in the zip layout, runs
//! the binary, loads the bundle it wrote and checks the Rust outputs against the reference to
//! 1e-4 relative, for `--fusion densefusion` and for `--fusion v2` (λ = 0: still DenseFusion's
//! outputs). Also: wrong preset, existing output, missing input. Needs the project
//! virtualenv's torch; skips with a printed reason without it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../../cfpose-net/tests/common/mod.rs"]
mod common;
use common::{assert_close, python, read_case};

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

use cfpose_net::checkpoint::{Bundle, ESTIMATOR_FILE, MODEL_CARD_FILE, REFINER_FILE};
use cfpose_net::model::{Fusion, ModelConfig};
use tch::{Device, Tensor};

/// Refiner iterations `make_case.py` runs by default.
const REFINE_ITERS: usize = 2;

fn cfpose(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cfpose"))
        .args(args)
        .output()
        .unwrap()
}

/// `cfpose import-densefusion --estimator EST --preset PRESET EXTRA.. --out OUT`.
fn import(est: &str, preset: &str, extra: &[&str], out: &str) -> Output {
    let args = [
        &["import-densefusion", "--estimator", est, "--preset", preset][..],
        extra,
        &["--out", out],
    ];
    cfpose(&args.concat())
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn run_python(py: &Path, args: &[&std::ffi::OsStr]) {
    let out = Command::new(py)
        .args(args)
        .env("PYTHONWARNINGS", "ignore")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `make_case.py` (paper-lm, DenseFusion weights, B = 2) into a fresh folder.
fn make_case(py: &Path, seed: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/reference/make_case.py");
    let args = [
        "--preset",
        "paper-lm",
        "--fusion",
        "densefusion",
        "--batch",
        "2",
        "--seed",
        seed,
        "--safetensors",
        "off",
        "--out",
    ];
    let mut all: Vec<&std::ffi::OsStr> = vec![script.as_os_str()];
    all.extend(args.iter().map(std::ffi::OsStr::new));
    all.push(dir.path().as_os_str());
    run_python(py, &all);
    dir
}

/// Re-saves the state dict at `src` to `dst`: keys prefixed with `module.` (a model wrapped
/// whole in DataParallel) when `prefix`, in the legacy layout when `legacy`, else zip.
fn resave(py: &Path, src: &Path, dst: &Path, prefix: bool, legacy: bool) {
    let code = "import sys, collections, torch\n\
                src, dst, prefix, legacy = sys.argv[1], sys.argv[2], sys.argv[3] == '1', sys.argv[4] == '1'\n\
                sd = torch.load(src, weights_only=True)\n\
                out = collections.OrderedDict((('module.' if prefix else '') + k, v) for k, v in sd.items())\n\
                torch.save(out, dst, _use_new_zipfile_serialization=not legacy)\n";
    let flag = |b: bool| std::ffi::OsStr::new(if b { "1" } else { "0" });
    run_python(
        py,
        &[
            "-c".as_ref(),
            code.as_ref(),
            src.as_os_str(),
            dst.as_os_str(),
            flag(prefix),
            flag(legacy),
        ],
    );
}

/// The bundle's estimator and refiner on the case inputs; returns (pred_r, best [B,3,4],
/// refined [B,3,4]) after checking all of them against the reference outputs.
fn check_bundle(bundle: &Bundle, t: &BTreeMap<String, Tensor>) -> Vec<Tensor> {
    let obj = t["obj"].flatten(0, -1);
    let out = tch::no_grad(|| {
        bundle
            .estimator
            .net
            .forward(&t["img"], &t["points"], &t["choose"], &obj, false)
    })
    .unwrap();
    assert_close("pred_r", &out.pred_r, &t["pred_r"]);
    assert_close("pred_t", &out.pred_t, &t["pred_t"]);
    assert_close("pred_c", &out.pred_c, &t["pred_c"]);
    assert_close("emb", &out.emb, &t["emb"]);
    let pose34 = |rot: &Tensor, trans: &Tensor| {
        let b = rot.size()[0];
        Tensor::cat(&[rot.shallow_clone(), trans.view([b, 3, 1])], 2) // [B, 3, 4]
    };
    let top = |m: &Tensor| m.narrow(1, 0, 3); // [B, 3, 4] of a [B, 4, 4]
    let best = out.best_pose(&t["points"]);
    let best34 = pose34(&best.rot, &best.trans);
    assert_close("best_pose", &best34, &top(&t["best_pose"]));
    let refiner = &bundle.refiner.as_ref().unwrap().net;
    let refined =
        tch::no_grad(|| refiner.refine(best, &t["points"], &out.emb, &obj, REFINE_ITERS)).unwrap();
    let refined34 = pose34(&refined.rot, &refined.trans);
    assert_close("refined_pose", &refined34, &top(&t["refined_pose"]));
    vec![out.pred_r, out.pred_t, out.pred_c, best34, refined34]
}

#[test]
fn slow_imported_densefusion_weights_reproduce_the_reference_also_as_v2() {
    let Some(py) = python() else { return };
    let case = make_case(&py, "7");
    let t = read_case(case.path());
    // Estimator: a whole-model DataParallel save in the legacy layout; refiner: zip layout.
    let est_dp = case.path().join("estimator_dp.pth");
    resave(&py, &case.path().join("estimator.pth"), &est_dp, true, true);
    let ref_zip = case.path().join("refiner_zip.pth");
    resave(
        &py,
        &case.path().join("refiner.pth"),
        &ref_zip,
        false,
        false,
    );

    let out_dir = tempfile::tempdir().unwrap();
    let df = out_dir.path().join("df");
    let o = import(
        est_dp.to_str().unwrap(),
        "paper-lm",
        &["--refiner", ref_zip.to_str().unwrap()],
        df.to_str().unwrap(),
    );
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("stripped the DataParallel prefix"),
        "{stdout}"
    );
    // Spec §17.2: PoseNet 21,440,800 and PoseRefineNet 1,934,107 parameters on LineMOD.
    assert!(
        stdout.contains("(21,440,800 parameters)") && stdout.contains("(1,934,107 parameters)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("13 objects") && !stdout.contains("kept at init"),
        "{stdout}"
    );
    for f in [MODEL_CARD_FILE, ESTIMATOR_FILE, REFINER_FILE] {
        assert!(df.join(f).is_file(), "{f}");
    }

    let bundle = Bundle::load(&df, Device::Cpu).unwrap();
    assert_eq!(bundle.card.config, ModelConfig::paper_lm());
    assert!(bundle.card.has_refiner);
    assert_eq!(bundle.card.symmetric_classes(), [7, 8]);
    assert!(bundle.card.source.contains("estimator_dp.pth"));
    let df_out = check_bundle(&bundle, &t);

    // The same checkpoints (as make_case wrote them) imported into Fuse_V2.
    let v2 = out_dir.path().join("v2");
    let o = import(
        case.path().join("estimator.pth").to_str().unwrap(),
        "paper-lm",
        &[
            "--refiner",
            case.path().join("refiner.pth").to_str().unwrap(),
            "--fusion",
            "v2",
        ],
        v2.to_str().unwrap(),
    );
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("kept at init (lambda = 0)") && stdout.contains("feat.mmcl2.0."),
        "{stdout}"
    );
    assert!(!stdout.contains("stripped"), "{stdout}");
    let bundle = Bundle::load(&v2, Device::Cpu).unwrap();
    assert_eq!(bundle.card.config.fusion, Fusion::V2);
    for vs in [&bundle.estimator.vs, &bundle.refiner.as_ref().unwrap().vs] {
        let vars = vs.variables();
        let lambdas: Vec<_> = vars.keys().filter(|k| k.contains("lambda")).collect();
        assert!(!lambdas.is_empty(), "v2 has MMCL lambdas");
        for k in lambdas {
            assert_eq!(vars[k].abs().max().double_value(&[]), 0.0, "{k}");
        }
    }
    let v2_out = check_bundle(&bundle, &t);
    // λ = 0 makes each MMCL block the identity: the same numbers as the DenseFusion import.
    for (a, b) in df_out.iter().zip(&v2_out) {
        assert!(a.equal(b), "v2 with lambda = 0 differs from densefusion");
    }
}

#[test]
fn import_refuses_a_wrong_preset_an_existing_model_and_missing_files() {
    let Some(py) = python() else { return };
    let case = make_case(&py, "8");
    let est = case.path().join("estimator.pth");
    let est = est.to_str().unwrap();
    let out_dir = tempfile::tempdir().unwrap();
    let out = out_dir.path().join("m");
    let out_s = out.to_str().unwrap();

    // LineMOD weights (13 objects) into the YCB-Video preset (21): the heads' shapes differ.
    let o = import(est, "paper-ycbv", &[], out_s);
    let (_, stderr) = text(&o);
    assert!(!o.status.success());
    assert!(
        stderr.contains("estimator.pth")
            && stderr.contains("tensor conv4_c.bias")
            && stderr.contains("[21]")
            && stderr.contains("[13]"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing written on failure");

    // Without a refiner: a model with no refiner.
    let o = import(est, "paper-lm", &[], out_s);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("refiner: none given"), "{stdout}");
    let bundle = Bundle::load(&out, Device::Cpu).unwrap();
    assert!(bundle.refiner.is_none() && !bundle.card.has_refiner);
    assert!(!out.join(REFINER_FILE).exists());

    // An existing model is kept unless --overwrite (or its old spelling --force).
    let card_before = std::fs::read(out.join(MODEL_CARD_FILE)).unwrap();
    let o = import(est, "paper-lm", &["--fusion", "inter"], out_s);
    let (_, stderr) = text(&o);
    assert!(
        !o.status.success() && stderr.contains("--overwrite"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(out.join(MODEL_CARD_FILE)).unwrap(),
        card_before
    );
    // The hidden alias of one release.
    let o = import(est, "paper-lm", &["--fusion", "inter", "--force"], out_s);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert_eq!(
        Bundle::load(&out, Device::Cpu).unwrap().card.config.fusion,
        Fusion::Inter
    );
    let mut names: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, [ESTIMATOR_FILE, MODEL_CARD_FILE], "no temporaries");

    // A missing checkpoint and a bad fusion name.
    let missing = case.path().join("nope.pth");
    let o = import(
        missing.to_str().unwrap(),
        "paper-lm",
        &[],
        out_dir.path().join("x").to_str().unwrap(),
    );
    let (_, stderr) = text(&o);
    assert!(
        !o.status.success() && stderr.contains("nope.pth"),
        "{stderr}"
    );
    let o = import(
        est,
        "paper-lm",
        &["--fusion", "v9"],
        out_dir.path().join("y").to_str().unwrap(),
    );
    let (_, stderr) = text(&o);
    assert!(!o.status.success() && stderr.contains("v9"), "{stderr}");
}
