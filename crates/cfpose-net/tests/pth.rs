#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The PyTorch checkpoint reader against files written by torch 2.11
//! (`tools/reference/make_pth_fixtures.py`), in both layouts, and against truncated, corrupted
//! and hostile files.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use cfpose_net::NetError;
use cfpose_net::pth::{LoadOptions, load_state_dict, load_state_dict_with};
use tch::{Kind, Tensor};

const FIXTURES: [&str; 5] = [
    "tiny_legacy.pth",
    "tiny_zip.pth",
    "views_legacy.pth",
    "views_zip.pth",
    "wrapped_zip.pth",
];

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pth")
}

/// A scratch file of this test process, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let name = format!("cfpose-pth-{}-{tag}.pth", std::process::id());
        Self(std::env::temp_dir().join(name))
    }

    fn write(&self, bytes: &[u8]) -> &Path {
        std::fs::write(&self.0, bytes).unwrap();
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

// ---------------------------------------------------------------------------------------------
// A minimal JSON reader for expected.json (numbers are kept as text so that int64 stays exact).

#[derive(Debug, Clone)]
enum Json {
    Null,
    Bool(bool),
    Num(String),
    Str(String),
    Arr(Vec<Json>),
    Obj(Vec<(String, Json)>),
}

impl Json {
    fn parse(text: &str) -> Json {
        let mut p = JsonParser {
            s: text.as_bytes(),
            i: 0,
        };
        let v = p.value();
        p.ws();
        assert_eq!(p.i, p.s.len(), "trailing JSON");
        v
    }

    fn get(&self, key: &str) -> &Json {
        match self {
            Json::Obj(items) => &items.iter().find(|(k, _)| k == key).unwrap().1,
            _ => panic!("not an object"),
        }
    }

    fn entries(&self) -> &[(String, Json)] {
        match self {
            Json::Obj(items) => items,
            _ => panic!("not an object"),
        }
    }

    fn items(&self) -> &[Json] {
        match self {
            Json::Arr(items) => items,
            _ => panic!("not an array"),
        }
    }

    fn str(&self) -> &str {
        match self {
            Json::Str(s) => s,
            _ => panic!("not a string"),
        }
    }

    fn i64(&self) -> i64 {
        match self {
            Json::Num(n) => n.parse().unwrap(),
            Json::Bool(b) => i64::from(*b),
            _ => panic!("not an integer"),
        }
    }

    fn f64(&self) -> f64 {
        match self {
            Json::Num(n) => n.parse().unwrap(),
            _ => panic!("not a number"),
        }
    }

    fn i64s(&self) -> Vec<i64> {
        self.items().iter().map(Json::i64).collect()
    }
}

struct JsonParser<'a> {
    s: &'a [u8],
    i: usize,
}

impl JsonParser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn eat(&mut self, c: u8) -> bool {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            true
        } else {
            false
        }
    }

    fn string(&mut self) -> String {
        assert!(self.eat(b'"'));
        let start = self.i;
        while self.s[self.i] != b'"' {
            assert_ne!(
                self.s[self.i], b'\\',
                "escapes are not used by the fixtures"
            );
            self.i += 1;
        }
        self.i += 1;
        String::from_utf8(self.s[start..self.i - 1].to_vec()).unwrap()
    }

    fn value(&mut self) -> Json {
        self.ws();
        match self.s[self.i] {
            b'{' => {
                self.i += 1;
                let mut items = Vec::new();
                if !self.eat(b'}') {
                    loop {
                        self.ws();
                        let k = self.string();
                        assert!(self.eat(b':'));
                        items.push((k, self.value()));
                        if self.eat(b'}') {
                            break;
                        }
                        assert!(self.eat(b','));
                    }
                }
                Json::Obj(items)
            }
            b'[' => {
                self.i += 1;
                let mut items = Vec::new();
                if !self.eat(b']') {
                    loop {
                        items.push(self.value());
                        if self.eat(b']') {
                            break;
                        }
                        assert!(self.eat(b','));
                    }
                }
                Json::Arr(items)
            }
            b'"' => Json::Str(self.string()),
            _ => {
                for (word, value) in [
                    ("true", Json::Bool(true)),
                    ("false", Json::Bool(false)),
                    ("null", Json::Null),
                ] {
                    if self.s[self.i..].starts_with(word.as_bytes()) {
                        self.i += word.len();
                        return value;
                    }
                }
                let start = self.i;
                while self.i < self.s.len() && b"+-.eE0123456789".contains(&self.s[self.i]) {
                    self.i += 1;
                }
                assert!(self.i > start, "bad JSON at {start}");
                Json::Num(String::from_utf8(self.s[start..self.i].to_vec()).unwrap())
            }
        }
    }
}

fn expected() -> Json {
    let text = std::fs::read_to_string(fixture_dir().join("expected.json")).unwrap();
    Json::parse(&text)
}

fn kind_of(name: &str) -> Kind {
    match name {
        "float32" => Kind::Float,
        "float64" => Kind::Double,
        "float16" => Kind::Half,
        "bfloat16" => Kind::BFloat16,
        "int64" => Kind::Int64,
        "int32" => Kind::Int,
        "int16" => Kind::Int16,
        "int8" => Kind::Int8,
        "uint8" => Kind::Uint8,
        "bool" => Kind::Bool,
        other => panic!("unknown dtype {other}"),
    }
}

fn load(name: &str) -> BTreeMap<String, Tensor> {
    let path = fixture_dir().join(name);
    load_state_dict(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Keys, shapes, strides, dtypes and every value as the JSON says.
fn check_against_expected(name: &str, got: &BTreeMap<String, Tensor>) {
    let all = expected();
    let want = all.get(name);
    let want_keys: Vec<&str> = want.entries().iter().map(|(k, _)| k.as_str()).collect();
    let got_keys: Vec<&str> = got.keys().map(String::as_str).collect();
    let mut want_sorted = want_keys.clone();
    want_sorted.sort_unstable();
    assert_eq!(got_keys, want_sorted, "{name}: keys");
    for (key, spec) in want.entries() {
        let t = &got[key];
        let ctx = format!("{name} `{key}`");
        assert_eq!(t.size(), spec.get("shape").i64s(), "{ctx}: shape");
        assert_eq!(t.stride(), spec.get("stride").i64s(), "{ctx}: stride");
        let kind = kind_of(spec.get("dtype").str());
        assert_eq!(t.kind(), kind, "{ctx}: dtype");
        assert_eq!(t.device(), tch::Device::Cpu, "{ctx}: device");
        let flat = t.contiguous().view(-1);
        let values = spec.get("values").items();
        assert_eq!(flat.numel(), values.len(), "{ctx}: numel");
        if matches!(
            kind,
            Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16
        ) {
            let got = Vec::<f64>::try_from(&flat.to_kind(Kind::Double)).unwrap();
            let want: Vec<f64> = values.iter().map(Json::f64).collect();
            // Every stored value is exact in f64, so equality is exact.
            assert_eq!(got, want, "{ctx}: values");
        } else {
            let got = Vec::<i64>::try_from(&flat.to_kind(Kind::Int64)).unwrap();
            let want: Vec<i64> = values.iter().map(Json::i64).collect();
            assert_eq!(got, want, "{ctx}: values");
        }
    }
}

#[test]
fn every_fixture_matches_expected_json() {
    for name in FIXTURES {
        check_against_expected(name, &load(name));
    }
}

#[test]
fn legacy_and_zip_layouts_agree() {
    for (legacy, zip) in [
        ("tiny_legacy.pth", "tiny_zip.pth"),
        ("views_legacy.pth", "views_zip.pth"),
        ("tiny_legacy.pth", "wrapped_zip.pth"),
    ] {
        let a = load(legacy);
        let b = load(zip);
        assert_eq!(
            a.keys().collect::<Vec<_>>(),
            b.keys().collect::<Vec<_>>(),
            "{legacy} vs {zip}"
        );
        for (key, ta) in &a {
            let tb = &b[key];
            assert_eq!(ta.size(), tb.size(), "{key}");
            assert_eq!(ta.stride(), tb.stride(), "{key}");
            assert_eq!(ta.kind(), tb.kind(), "{key}");
            assert!(ta.equal(tb), "{key}: values differ");
        }
    }
}

#[test]
fn data_parallel_keys_keep_their_module_prefix() {
    let sd = load("tiny_legacy.pth");
    let keys: Vec<&str> = sd.keys().map(String::as_str).collect();
    assert_eq!(
        keys,
        [
            "module.conv.bias",
            "module.conv.weight",
            "module.fc.bias",
            "module.fc.weight",
            "module.prelu.weight",
        ]
    );
    assert_eq!(sd["module.conv.weight"].size(), [4, 3, 3, 3]);
    assert_eq!(sd["module.fc.weight"].size(), [5, 6]);
}

#[test]
fn views_share_storage_like_torch_load() {
    for name in ["views_legacy.pth", "views_zip.pth"] {
        let sd = load(name);
        let base = sd["base"].data_ptr() as usize;
        let elem = size_of::<f32>();
        let all = expected();
        for key in ["base", "transposed", "slice"] {
            let offset = all.get(name).get(key).get("storage_offset").i64();
            let ptr = sd[key].data_ptr() as usize;
            assert_eq!(ptr, base + offset as usize * elem, "{name} `{key}`");
        }
        assert!(!sd["transposed"].is_contiguous(), "{name}");
        // Writing through the base shows through the views, as in PyTorch.
        let _ = sd["base"].get(1).get(2).fill_(100.0);
        assert_eq!(sd["slice"].double_value(&[0, 0]), 100.0, "{name}");
        assert_eq!(sd["transposed"].double_value(&[2, 1]), 100.0, "{name}");
    }
}

#[test]
fn wrapped_state_dict_by_rule_and_by_option() {
    let path = fixture_dir().join("wrapped_zip.pth");
    let by_rule = load_state_dict(&path).unwrap();
    let options = LoadOptions {
        state_dict_key: Some("state_dict".into()),
    };
    let by_key = load_state_dict_with(&path, &options).unwrap();
    assert_eq!(by_rule.len(), 5);
    assert_eq!(
        by_rule.keys().collect::<Vec<_>>(),
        by_key.keys().collect::<Vec<_>>()
    );
    let missing = LoadOptions {
        state_dict_key: Some("optimizer".into()),
    };
    let err = load_state_dict_with(&path, &missing)
        .unwrap_err()
        .to_string();
    assert!(err.contains("optimizer"), "{err}");
    let not_a_dict = LoadOptions {
        state_dict_key: Some("epoch".into()),
    };
    let err = load_state_dict_with(&path, &not_a_dict)
        .unwrap_err()
        .to_string();
    assert!(err.contains("epoch") && err.contains("not a dict"), "{err}");
}

#[test]
fn slow_truncated_files_are_errors_naming_the_file() {
    let scratch = Scratch::new("truncated");
    for name in FIXTURES {
        let bytes = std::fs::read(fixture_dir().join(name)).unwrap();
        for cut in 0..bytes.len() {
            let path = scratch.write(&bytes[..cut]);
            match load_state_dict(path) {
                Ok(_) => panic!("{name} cut at {cut} of {} loaded", bytes.len()),
                Err(NetError::Checkpoint { path: p, reason }) => {
                    assert_eq!(p, path, "{name} cut at {cut}");
                    assert!(!reason.is_empty());
                }
                Err(other) => panic!("{name} cut at {cut}: unexpected {other}"),
            }
        }
    }
}

#[test]
fn slow_corrupted_files_never_panic() {
    let scratch = Scratch::new("flipped");
    for name in FIXTURES {
        let bytes = std::fs::read(fixture_dir().join(name)).unwrap();
        let mut errors = 0;
        // Every byte inverted, and a low bit flipped in every third byte.
        for (mask, step) in [(0xff_u8, 1), (0x01, 3)] {
            for i in (0..bytes.len()).step_by(step) {
                let mut corrupt = bytes.clone();
                corrupt[i] ^= mask;
                // Ok is fine where a flip hits tensor data (or a zip field nobody reads);
                // what matters is that nothing panics.
                if load_state_dict(scratch.write(&corrupt)).is_err() {
                    errors += 1;
                }
            }
        }
        assert!(errors > 0, "{name}: no flip was noticed");
    }
}

#[test]
fn flips_in_zip_storage_data_fail_the_checksum() {
    let bytes = std::fs::read(fixture_dir().join("tiny_zip.pth")).unwrap();
    let want = load("tiny_zip.pth");
    // The conv weight's first value, stored little-endian in `data/<key>`.
    let first = want["module.conv.weight"].double_value(&[0, 0, 0, 0]) as f32;
    let pattern = first.to_le_bytes();
    let at = bytes
        .windows(4)
        .position(|w| w == pattern)
        .expect("conv weight bytes in the archive");
    let mut corrupt = bytes.clone();
    corrupt[at] ^= 0x01;
    let scratch = Scratch::new("crc");
    let err = load_state_dict(scratch.write(&corrupt))
        .unwrap_err()
        .to_string();
    assert!(err.contains("checksum") || err.contains("CRC"), "{err}");
}

/// The three legacy header pickles: magic number, protocol version 1001, empty sys_info.
fn legacy_header() -> Vec<u8> {
    let mut out = vec![0x80, 0x02, 0x8a, 0x0a];
    out.extend_from_slice(&0x1950_a86a_20f9_469c_fc6c_u128.to_le_bytes()[..10]);
    out.push(b'.');
    out.extend_from_slice(&[0x80, 0x02, b'M', 0xe9, 0x03, b'.']);
    out.extend_from_slice(&[0x80, 0x02, b'}', b'.']);
    out
}

/// `os.system('echo pwned')`, as `pickle.dumps` of a `__reduce__` exploit writes it.
const OS_SYSTEM: &[u8] =
    b"\x80\x02cos\nsystem\nq\x00X\x0a\x00\x00\x00echo pwnedq\x01\x85q\x02Rq\x03.";
/// `builtins.eval('1')` through STACK_GLOBAL (protocol 4).
const BUILTINS_EVAL: &[u8] = b"\x80\x04\x95\x1a\x00\x00\x00\x00\x00\x00\x00\
    \x8c\x08builtins\x94\x8c\x04eval\x94\x93\x94\x8c\x011\x94\x85\x94R\x94.";

#[test]
fn disallowed_globals_are_rejected_in_legacy_files() {
    let scratch = Scratch::new("evil-legacy");
    for (evil, global) in [(OS_SYSTEM, "os.system"), (BUILTINS_EVAL, "builtins.eval")] {
        let mut bytes = legacy_header();
        bytes.extend_from_slice(evil);
        let path = scratch.write(&bytes);
        let err = load_state_dict(path).unwrap_err().to_string();
        assert!(err.contains(global) && err.contains("not allowed"), "{err}");
        assert!(err.contains(&*path.to_string_lossy()), "{err}");
    }
}

#[test]
fn disallowed_globals_are_rejected_in_zip_files() {
    let scratch = Scratch::new("evil-zip");
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut zip = zip::ZipWriter::new(&mut buf);
        let stored =
            zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
        zip.start_file("evil/data.pkl", stored).unwrap();
        zip.write_all(OS_SYSTEM).unwrap();
        zip.start_file("evil/byteorder", stored).unwrap();
        zip.write_all(b"little").unwrap();
        zip.finish().unwrap();
    }
    let err = load_state_dict(scratch.write(buf.get_ref()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("os.system") && err.contains("not allowed"),
        "{err}"
    );
}

#[test]
fn other_files_are_not_checkpoints() {
    let scratch = Scratch::new("other");
    for bytes in [&b""[..], b"hello", b"PK\x03\x04garbage", b"\x80\x02K\x01."] {
        let err = load_state_dict(scratch.write(bytes)).unwrap_err();
        assert!(matches!(err, NetError::Checkpoint { .. }), "{err}");
    }
    let missing = fixture_dir().join("no-such-file.pth");
    let err = load_state_dict(&missing).unwrap_err();
    assert!(matches!(err, NetError::CheckpointIo { .. }), "{err}");
    assert!(err.to_string().contains("no-such-file.pth"), "{err}");
}
