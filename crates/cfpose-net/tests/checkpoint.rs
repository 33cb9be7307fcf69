//! Our weight bundles (`cfpose_net::checkpoint`): bit-exact save/load round trips, strict
//! loading (wrong preset, missing and unexpected tensors), atomic writes, corrupt files and bad
//! model cards. The DenseFusion import against the PyTorch reference is tested end to end in
//! `crates/cfpose/tests/import_cli.rs`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use cfpose_net::NetError;
use cfpose_net::checkpoint::{
    Bundle, ESTIMATOR_FILE, MODEL_CARD_FILE, ModelCard, Network, ObjectEntry, REFINER_FILE,
    load_varstore, paper_card, read_safetensors, save_varstore,
};
use cfpose_net::model::{Fusion, ModelConfig, PoseNet};
use tch::{Device, Kind, Tensor, nn::VarStore};

/// A card for `config` with generic objects 1..=num_objects, the first one symmetric.
fn card_for(config: ModelConfig) -> ModelCard {
    let objects = (1..=config.num_objects as u32)
        .map(|i| ObjectEntry {
            obj_id: i,
            name: format!("obj_{i:06}"),
            symmetric: i == 1,
            diameter_m: (i % 2 == 0).then_some(0.1 * f64::from(i)),
        })
        .collect();
    ModelCard::new(config, objects, "test".into()).unwrap()
}

/// Sets every MMCL λ of `vs` to a distinct non-zero value, so the round trip covers them.
fn set_lambdas(vs: &VarStore) {
    let mut n = 0.0;
    for (name, mut v) in vs.variables() {
        if name.contains("lambda") {
            n += 0.25;
            let _ = tch::no_grad(|| v.fill_(n));
        }
    }
    assert!(n > 0.0, "no lambda variables");
}

/// Asserts both stores hold the same names, shapes, dtypes and bit-identical values.
fn assert_bit_equal(a: &VarStore, b: &VarStore) {
    let (va, vb) = (a.variables(), b.variables());
    let mut ka: Vec<_> = va.keys().collect();
    let mut kb: Vec<_> = vb.keys().collect();
    ka.sort();
    kb.sort();
    assert_eq!(ka, kb);
    for (k, x) in &va {
        let y = &vb[k];
        assert_eq!(x.kind(), y.kind(), "{k}");
        assert!(x.equal(y), "{k} differs");
    }
}

fn variables(vs: &VarStore) -> BTreeMap<String, Tensor> {
    vs.variables()
        .into_iter()
        .map(|(k, v)| (k, v.detach().copy()))
        .collect()
}

fn dir_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn slow_bundle_round_trip_is_bit_exact_for_small_and_paper_lm() {
    for (config, seed) in [
        (ModelConfig::small().with_fusion(Fusion::V1), 11),
        (ModelConfig::paper_lm().with_fusion(Fusion::V2), 12),
    ] {
        tch::manual_seed(seed);
        let bundle = Bundle::new(card_for(config.clone()), Device::Cpu).unwrap();
        set_lambdas(&bundle.estimator.vs);
        set_lambdas(&bundle.refiner.as_ref().unwrap().vs);
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("nested/bundle");
        bundle.save(&out).unwrap();
        assert_eq!(
            dir_names(&out),
            [ESTIMATOR_FILE, MODEL_CARD_FILE, REFINER_FILE],
            "exactly the three files, no temporaries"
        );

        // A fresh bundle (other seed) differs, so the comparison below can fail.
        tch::manual_seed(seed + 100);
        let loaded = Bundle::load(&out, Device::Cpu).unwrap();
        let mut expected_card = bundle.card.clone();
        expected_card.has_refiner = true;
        assert_eq!(loaded.card, expected_card);
        assert_bit_equal(&bundle.estimator.vs, &loaded.estimator.vs);
        assert_bit_equal(
            &bundle.refiner.as_ref().unwrap().vs,
            &loaded.refiner.as_ref().unwrap().vs,
        );
        let other = Network::estimator(&config, Device::Cpu).unwrap();
        let differs = variables(&other.vs)
            .iter()
            .any(|(k, v)| !v.equal(&bundle.estimator.vs.variables()[k]));
        assert!(differs, "a fresh network should not equal the saved one");
    }
}

#[test]
fn bundle_without_refiner_ignores_a_stale_refiner_file() {
    tch::manual_seed(1);
    let mut bundle = Bundle::new(card_for(ModelConfig::small()), Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    bundle.save(dir.path()).unwrap();
    bundle.refiner = None;
    bundle.save(dir.path()).unwrap();
    let card = ModelCard::read(dir.path()).unwrap();
    assert!(!card.has_refiner);
    assert!(dir.path().join(REFINER_FILE).exists(), "never deleted");
    let loaded = Bundle::load(dir.path(), Device::Cpu).unwrap();
    assert!(loaded.refiner.is_none());
}

#[test]
fn model_card_toml_round_trip() {
    let card = paper_card("paper-lm", Fusion::V3, "imported".into()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    card.write(dir.path()).unwrap();
    let text = fs::read_to_string(dir.path().join(MODEL_CARD_FILE)).unwrap();
    assert!(text.contains("fusion = \"v3\""), "{text}");
    assert!(text.contains("[[objects]]"), "{text}");
    assert_eq!(ModelCard::read(dir.path()).unwrap(), card);
    assert_eq!(dir_names(dir.path()), [MODEL_CARD_FILE]);
}

#[test]
fn slow_small_weights_into_a_paper_config_name_a_tensor_and_both_shapes() {
    tch::manual_seed(2);
    let small = Network::estimator(&ModelConfig::small(), Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join(ESTIMATOR_FILE);
    save_varstore(&file, &small.vs).unwrap();

    let mut paper = Network::estimator(&ModelConfig::paper_ycbv(), Device::Cpu).unwrap();
    let before = variables(&paper.vs);
    let e = load_varstore(&file, &mut paper.vs).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, NetError::Checkpoint { .. }), "{msg}");
    assert!(msg.contains(ESTIMATOR_FILE), "{msg}");
    // conv1 of the backbone: 64 output channels in the paper, 16 in small.
    assert!(
        msg.contains("tensor cnn.model.module.feats.conv1.weight")
            && msg.contains("[64, 3, 7, 7]")
            && msg.contains("[16, 3, 7, 7]"),
        "{msg}"
    );
    // The small preset has no auxiliary classifier, which the paper one does.
    assert!(
        msg.contains("missing") && msg.contains("classifier"),
        "{msg}"
    );
    // Nothing was copied.
    for (k, v) in variables(&paper.vs) {
        assert!(v.equal(&before[&k]), "{k} changed by a failed load");
    }

    // The same through a bundle whose card claims another preset.
    let mut card = card_for(ModelConfig::small());
    let bundle_dir = dir.path().join("b");
    Bundle::new(card.clone(), Device::Cpu)
        .unwrap()
        .save(&bundle_dir)
        .unwrap();
    card.config = ModelConfig::paper_lm();
    card.objects.truncate(13);
    card.has_refiner = true;
    card.write(&bundle_dir).unwrap();
    let msg = Bundle::load(&bundle_dir, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains(ESTIMATOR_FILE)
            && msg.contains("expects shape")
            && msg.contains("[64, 3, 7, 7]"),
        "{msg}"
    );
}

#[test]
fn missing_and_unexpected_tensors_are_errors() {
    tch::manual_seed(3);
    let net = Network::refiner(&ModelConfig::small(), Device::Cpu).unwrap();
    let all = variables(&net.vs);
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, tensors: &BTreeMap<String, Tensor>| {
        let path = dir.path().join(name);
        let list: Vec<(&str, &Tensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
        Tensor::write_safetensors(&list, &path).unwrap();
        path
    };
    let mut target = Network::refiner(&ModelConfig::small(), Device::Cpu).unwrap();

    let mut missing = variables(&net.vs);
    let gone = "conv3_t.bias";
    assert!(missing.remove(gone).is_some());
    let msg = load_varstore(&write("missing.safetensors", &missing), &mut target.vs)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("missing.safetensors") && msg.contains("missing") && msg.contains(gone),
        "{msg}"
    );

    let mut extra = variables(&net.vs);
    extra.insert(
        "feat.bogus.weight".into(),
        Tensor::zeros([2], (Kind::Float, Device::Cpu)),
    );
    let msg = load_varstore(&write("extra.safetensors", &extra), &mut target.vs)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("no variable") && msg.contains("feat.bogus.weight"),
        "{msg}"
    );

    // A dtype other than the variable's converts (f64 file into f32 variables).
    let doubles: BTreeMap<String, Tensor> = all
        .iter()
        .map(|(k, v)| (k.clone(), v.to_kind(Kind::Double)))
        .collect();
    load_varstore(&write("f64.safetensors", &doubles), &mut target.vs).unwrap();
    for (k, v) in variables(&target.vs) {
        assert_eq!(v.kind(), Kind::Float);
        assert!(v.equal(&all[&k]), "{k}");
    }
}

#[test]
fn failed_writes_keep_the_old_file_and_leave_no_temporaries() {
    tch::manual_seed(4);
    let net = Network::refiner(&ModelConfig::small(), Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();

    // Overwriting an existing file replaces it completely, with no temporaries left.
    let file = dir.path().join(REFINER_FILE);
    fs::write(&file, b"previous content").unwrap();
    save_varstore(&file, &net.vs).unwrap();
    assert_eq!(read_safetensors(&file).unwrap().len(), net.vs.len());
    assert_eq!(dir_names(dir.path()), [REFINER_FILE]);

    // The rename onto a non-empty folder fails after the data was written: the folder and
    // its content stay, the temporary file is removed.
    let blocked = dir.path().join("blocked.safetensors");
    fs::create_dir(&blocked).unwrap();
    fs::write(blocked.join("keep.txt"), b"user data").unwrap();
    let e = save_varstore(&blocked, &net.vs).unwrap_err();
    assert!(e.to_string().contains("blocked.safetensors"), "{e}");
    assert_eq!(fs::read(blocked.join("keep.txt")).unwrap(), b"user data");
    assert_eq!(dir_names(dir.path()), ["blocked.safetensors", REFINER_FILE]);

    // A folder that does not exist: an error naming the path, nothing created.
    let e = save_varstore(&dir.path().join("no/such/dir/w.safetensors"), &net.vs).unwrap_err();
    assert!(matches!(e, NetError::CheckpointIo { .. }), "{e}");
    assert!(e.to_string().contains("no/such/dir"), "{e}");

    // A model card that cannot be renamed into place keeps the old one.
    let card_dir = dir.path().join("card");
    fs::create_dir(&card_dir).unwrap();
    let card = card_for(ModelConfig::small());
    card.write(&card_dir).unwrap();
    let old = fs::read(card_dir.join(MODEL_CARD_FILE)).unwrap();
    let mut other = card.clone();
    other.source = "replacement".into();
    // An invalid card is refused before anything is written.
    other.objects.pop();
    let e = other.write(&card_dir).unwrap_err().to_string();
    assert!(e.contains(MODEL_CARD_FILE) && e.contains("objects"), "{e}");
    assert_eq!(fs::read(card_dir.join(MODEL_CARD_FILE)).unwrap(), old);
    assert_eq!(dir_names(&card_dir), [MODEL_CARD_FILE]);
}

#[test]
fn corrupt_or_truncated_safetensors_are_errors_not_panics() {
    tch::manual_seed(5);
    let net = Network::refiner(&ModelConfig::small(), Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.safetensors");
    save_varstore(&good, &net.vs).unwrap();
    let bytes = fs::read(&good).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;

    let mut flipped_header = bytes.clone();
    flipped_header[8] = b'x'; // the JSON header no longer starts with '{'
    let mut huge_header = bytes.clone();
    huge_header[..8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty", Vec::new()),
        ("short", bytes[..5].to_vec()),
        ("truncated_header", bytes[..8 + header_len / 2].to_vec()),
        ("truncated_data", bytes[..bytes.len() - 3].to_vec()),
        ("one_byte_more", [bytes.as_slice(), &[0]].concat()),
        ("flipped_header", flipped_header),
        ("huge_header", huge_header),
        ("text", b"this is not a safetensors file at all".to_vec()),
    ];
    for (name, data) in cases {
        let path = dir.path().join(format!("{name}.safetensors"));
        fs::write(&path, data).unwrap();
        let mut target = Network::refiner(&ModelConfig::small(), Device::Cpu).unwrap();
        let e = load_varstore(&path, &mut target.vs).unwrap_err();
        assert!(matches!(e, NetError::Checkpoint { .. }), "{name}: {e}");
        assert!(
            e.to_string().contains(&format!("{name}.safetensors")),
            "{e}"
        );
    }
    let mut target = Network::refiner(&ModelConfig::small(), Device::Cpu).unwrap();
    let e = load_varstore(&dir.path().join("absent.safetensors"), &mut target.vs).unwrap_err();
    assert!(matches!(e, NetError::CheckpointIo { .. }), "{e}");
    assert!(e.to_string().contains("absent.safetensors"), "{e}");
}

/// Writes a valid card, applies `edit` to its text and returns the read error's message.
fn card_error(edit: impl Fn(&str) -> String) -> String {
    let dir = tempfile::tempdir().unwrap();
    paper_card("paper-lm", Fusion::DenseFusion, "t".into())
        .unwrap()
        .write(dir.path())
        .unwrap();
    let path = dir.path().join(MODEL_CARD_FILE);
    let text = fs::read_to_string(&path).unwrap();
    let edited = edit(&text);
    assert_ne!(edited, text, "the edit must change the card");
    fs::write(&path, edited).unwrap();
    let e = ModelCard::read(dir.path()).unwrap_err();
    assert!(matches!(e, NetError::ModelCard { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    println!("{msg}");
    msg
}

#[test]
fn bad_model_cards_name_the_file_and_the_field() {
    let msg = card_error(|t| t.replace("num_points = 500", "num_points = \"many\""));
    assert!(msg.contains("config.num_points"), "{msg}");
    let msg = card_error(|t| t.replace("fusion = \"densefusion\"", "fusion = \"v9\""));
    assert!(msg.contains("config.fusion") && msg.contains("v9"), "{msg}");
    let msg = card_error(|t| t.replace("psp_bottleneck = 1024", "psp_bottleneck = -4"));
    assert!(msg.contains("config") && msg.contains("-4"), "{msg}");
    let msg = card_error(|t| t.replace("num_objects = 13", "num_objects = 12"));
    assert!(
        msg.contains("objects: 13 entries") && msg.contains("num_objects is 12"),
        "{msg}"
    );
    let msg = card_error(|t| t.replace("obj_id = 2\n", "obj_id = 1\n"));
    assert!(msg.contains("objects[1].obj_id"), "{msg}");
    let msg = card_error(|t| t.replace("obj_id = 15\n", "obj_id = -15\n"));
    assert!(msg.contains("objects[12].obj_id"), "{msg}");
    let msg = card_error(|t| t.replacen("symmetric = false", "symetric = false", 1));
    assert!(msg.contains("symetric"), "{msg}");
    let msg = card_error(|t| t.replace("format_version = 1", "format_version = 7"));
    assert!(msg.contains("format_version") && msg.contains('7'), "{msg}");
    let msg = card_error(|t| t.replace("has_refiner = false\n", ""));
    assert!(msg.contains("missing field `has_refiner`"), "{msg}");
    let msg = card_error(|t| t.replace("mmcl_level = \"conv2\"\n", ""));
    assert!(
        msg.contains("`config`") && msg.contains("missing field `mmcl_level`"),
        "{msg}"
    );
    let msg = card_error(|t| format!("{t}\n[[[not toml"));
    assert!(
        msg.contains("line ") && !msg.contains("field `"),
        "a syntax error names the line only: {msg}"
    );
}

#[test]
fn estimator_of_a_loaded_bundle_runs() {
    tch::manual_seed(6);
    let cfg = ModelConfig::small();
    let bundle = Bundle::new(card_for(cfg.clone()), Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    bundle.save(dir.path()).unwrap();
    let loaded = Bundle::load(dir.path(), Device::Cpu).unwrap();
    let (b, n, side) = (1, cfg.num_points, 80);
    let img = Tensor::rand([b, 3, side, side], (Kind::Float, Device::Cpu));
    let points = Tensor::rand([b, n, 3], (Kind::Float, Device::Cpu));
    let choose = Tensor::arange(n, (Kind::Int64, Device::Cpu)).view([b, 1, n]);
    let obj = Tensor::from_slice(&[3i64]);
    let run =
        |net: &PoseNet| tch::no_grad(|| net.forward(&img, &points, &choose, &obj, false)).unwrap();
    let (x, y) = (run(&bundle.estimator.net), run(&loaded.estimator.net));
    assert!(x.pred_r.equal(&y.pred_r) && x.pred_c.equal(&y.pred_c));
}
