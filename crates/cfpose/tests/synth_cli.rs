//! `cfpose synth` end to end: a tiny run reads back as a BOP dataset with the right counts,
//! a rerun without flags is refused, `--overwrite` works, and the output is deterministic.

// Fixture helpers outside #[test] functions may fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use cfpose_data::Dataset;

fn cfpose() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cfpose"))
}

fn synth(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut c = cfpose();
    c.args(["synth", "--out"]).arg(out).args([
        "--split", "test", "--scenes", "1", "--frames", "3", "--size", "160x120",
    ]);
    if !extra.contains(&"--seed") {
        c.args(["--seed", "5"]);
    }
    c.args(extra).output().unwrap()
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_path_buf();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn tiny_run_reads_back_refuses_rerun_and_overwrites() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    let o = synth(&out, &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("3 frames") && stdout.contains("frames/s"),
        "{stdout}"
    );
    assert!(out.join("contact_sheet.png").is_file());

    let ds = Dataset::open(&out, None, "test", None).unwrap();
    assert_eq!(ds.frames.len(), 3);
    assert_eq!(ds.objects.len(), 9);
    let n: usize = ds.frames.iter().map(|f| f.instances.len()).sum();
    assert!(stdout.contains(&format!("{n} instances")), "{stdout}");
    for f in &ds.frames {
        assert_eq!((f.width, f.height), (160, 120));
        assert!(!f.instances.is_empty());
        for i in &f.instances {
            assert!(i.mask_path.is_some() && i.mask_visib_path.is_some());
        }
    }
    assert!(out.join("test_targets_bop19.json").is_file());
    assert!(!ds.targets.is_empty());
    for t in &ds.targets {
        let f = ds.frames.iter().find(|f| f.im_id == t.im_id).unwrap();
        let visible = f
            .instances
            .iter()
            .filter(|i| i.obj_id == t.obj_id && i.visib_fract.unwrap() >= 0.1)
            .count();
        assert_eq!(visible as u32, t.inst_count);
    }

    let first = files(&out);
    let again = synth(&out, &[]);
    assert!(!again.status.success());
    let e = String::from_utf8_lossy(&again.stderr);
    assert!(
        e.contains("already holds a dataset") && e.contains("--overwrite"),
        "{e}"
    );
    assert_eq!(files(&out), first, "a refused run changes nothing");

    let o = synth(&out, &["--overwrite"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(files(&out), first, "same seed, same bytes");

    let other = d.path().join("other");
    assert!(synth(&other, &["--seed", "6"]).status.success());
    assert_ne!(files(&other), first);
    let leftovers: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers.len(),
        2,
        "no temporary folders left: {leftovers:?}"
    );
}

#[test]
fn bad_input_is_named() {
    let d = tempfile::tempdir().unwrap();
    let meshes = d.path().join("meshes");
    std::fs::create_dir_all(&meshes).unwrap();
    std::fs::write(
        meshes.join("cloud.ply"),
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n",
    )
    .unwrap();
    let o = synth(
        &d.path().join("ds"),
        &["--objects", meshes.to_str().unwrap()],
    );
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("cloud.ply") && e.contains("no faces"), "{e}");
    assert!(!d.path().join("ds").exists());

    let o = synth(&d.path().join("ds"), &["--unit", "furlong"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("furlong") && e.contains("mm"), "{e}");
}

#[test]
fn ycbv_camera_plain_and_jittered() {
    let d = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = d.path().join(name);
        let mut c = cfpose();
        c.args(["synth", "--out"]).arg(&out).args([
            "--split", "test", "--scenes", "1", "--frames", "2", "--seed", "3", "--camera", "ycbv",
        ]);
        let o = c.args(extra).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        Dataset::open(&out, None, "test", None).unwrap()
    };
    let ycbv = [1066.778, 1067.487, 312.9869, 241.3109];
    let k = |f: &cfpose_data::FrameInfo| {
        let i = f.intrinsics;
        [i.fx, i.fy, i.cx, i.cy]
    };
    // Plain: YCB-V's K exactly, at 640x480.
    let plain = run("plain", &["--plain"]);
    for f in &plain.frames {
        assert_eq!((f.width, f.height), (640, 480));
        assert_eq!(k(f), ycbv);
    }
    // Randomised: a jittered K per frame, within 1 % / 3 px of YCB-V's.
    let jittered = run("jittered", &[]);
    for f in &jittered.frames {
        let got = k(f);
        assert_ne!(got, ycbv);
        assert!((got[0] / ycbv[0] - 1.0).abs() <= 0.01 && (got[2] - ycbv[2]).abs() <= 3.0);
    }
    // Jitter switched off alone: YCB-V's K again.
    let fixed = run("fixed", &["--disable", "intrinsics-jitter,lights"]);
    assert!(fixed.frames.iter().all(|f| k(f) == ycbv));
    // `--disable all` is the plain look, byte for byte; one element off is not.
    let all = run("all", &["--disable", "all"]);
    let rgb = |ds: &Dataset| std::fs::read(&ds.frames[0].rgb_path).unwrap();
    assert_eq!(rgb(&all), rgb(&plain));
    assert_ne!(rgb(&fixed), rgb(&plain));

    // A size the preset is not calibrated at is refused by name.
    let mut c = cfpose();
    let o = c
        .args(["synth", "--camera", "ycbv", "--size", "320x240", "--out"])
        .arg(d.path().join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--camera ycbv") && e.contains("640x480"), "{e}");
    let o = cfpose()
        .args(["synth", "--distance", "2-1", "--out"])
        .arg(d.path().join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("MIN-MAX"));
}
