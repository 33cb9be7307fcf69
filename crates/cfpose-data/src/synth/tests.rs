//! End-to-end checks of the generator on tiny frames.

use super::*;

fn tiny_cfg(split: &str) -> SynthConfig {
    let (width, height) = (96, 72);
    SynthConfig {
        width,
        height,
        intrinsics: default_intrinsics(width, height),
        scenes: 2,
        frames_per_scene: 2,
        seed: 7,
        split: split.into(),
        objects_per_frame: (3, 4),
        distractors: (1, 2),
        ..SynthConfig::default()
    }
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
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn writes_a_bop_dataset_that_reads_back_deterministically() {
    let d = tempfile::tempdir().unwrap();
    let objects = builtin_synth_objects();
    let cfg = tiny_cfg("test");
    let a = d.path().join("a");
    let s = generate(&a, &objects, &cfg, OutputMode::Create, &|| {}).unwrap();
    assert_eq!(s.frames, 4);
    assert!(s.instances >= 6);
    let ds = Dataset::open(&a, None, "test", None).unwrap();
    assert_eq!(ds.frames.len(), 4);
    assert_eq!(ds.objects.len(), objects.len());
    assert!(ds.objects[&1].symmetric && !ds.objects[&2].symmetric);
    assert_eq!(ds.objects[&5].symmetries.discrete.len(), 1);
    for f in &ds.frames {
        assert_eq!(f.depth_scale_mm, DEFAULT_DEPTH_SCALE_MM);
        assert!(f.depth_path.is_some());
        for i in &f.instances {
            let c = i.px_counts.unwrap();
            assert!(c.visib <= c.all && c.valid <= c.all);
            assert!(i.mask_path.is_some() && i.mask_visib_path.is_some());
            let v = i.visib_fract.unwrap();
            assert!((0.0..=1.0).contains(&v));
            let mask = imageio::read_mask(i.mask_visib_path.as_ref().unwrap(), None).unwrap();
            let on = mask.pixels().filter(|p| p.0[0] > 0).count() as u64;
            assert_eq!(on, c.visib);
        }
    }
    // Targets: exactly the (im, obj) pairs with visible instances.
    let want = targets_of(&ds.frames);
    assert_eq!(ds.targets, want);
    assert!(a.join(CONTACT_SHEET).is_file());

    // Same seed, same bytes; a different seed differs.
    let b = d.path().join("b");
    generate(&b, &objects, &cfg, OutputMode::Create, &|| {}).unwrap();
    assert_eq!(files(&a), files(&b));
    let serial = d.path().join("serial");
    let cfg_serial = SynthConfig {
        parallel_frames: false,
        ..cfg.clone()
    };
    generate(&serial, &objects, &cfg_serial, OutputMode::Create, &|| {}).unwrap();
    assert_eq!(files(&a), files(&serial), "thread count must not matter");
}

#[test]
fn output_folder_rules() {
    let d = tempfile::tempdir().unwrap();
    let objects = builtin_synth_objects();
    let cfg = SynthConfig {
        scenes: 1,
        ..tiny_cfg("train")
    };
    let out = d.path().join("ds");
    generate(&out, &objects, &cfg, OutputMode::Create, &|| {}).unwrap();
    let e = generate(&out, &objects, &cfg, OutputMode::Create, &|| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("already holds a dataset") && e.contains("--overwrite"),
        "{e}"
    );
    generate(&out, &objects, &cfg, OutputMode::Append, &|| {}).unwrap();
    let ds = Dataset::open(&out, None, "train", None).unwrap();
    let scenes: std::collections::BTreeSet<u32> = ds.frames.iter().map(|f| f.scene_id).collect();
    assert_eq!(scenes.into_iter().collect::<Vec<_>>(), vec![0, 1]);
    generate(&out, &objects, &cfg, OutputMode::Overwrite, &|| {}).unwrap();
    assert_eq!(
        Dataset::open(&out, None, "train", None)
            .unwrap()
            .frames
            .len(),
        2
    );
    // Appending different objects is refused and leaves nothing behind.
    let e = generate(&out, &objects[..3], &cfg, OutputMode::Append, &|| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("different objects"), "{e}");
    let names: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
}

#[test]
fn bad_meshes_are_named_or_repaired() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("m.obj");
    let tri = |v: Vec<Vec3>, f: Vec<[u32; 3]>| Mesh {
        vertices_m: v,
        faces: f,
        ..Mesh::default()
    };
    let e = sanitize_mesh(tri(vec![[0.0; 3]], vec![]), &p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("m.obj") && e.contains("no faces"), "{e}");
    let e = sanitize_mesh(tri(vec![[f64::NAN, 0.0, 0.0]], vec![]), &p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("m.obj") && e.contains("not finite"), "{e}");
    let v = vec![[0.0; 3], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.2, 0.0, 0.0]];
    let m = sanitize_mesh(tri(v, vec![[0, 1, 2], [0, 1, 3], [1, 1, 2]]), &p).unwrap();
    assert_eq!(
        m.faces,
        vec![[0, 1, 2]],
        "collinear and repeated-index faces dropped"
    );

    // A folder: an OBJ with a missing texture falls back; a point cloud is refused by name.
    std::fs::write(
        d.path().join("a.obj"),
        "mtllib a.mtl\nv 0 0 0\nv 100 0 0\nv 0 100 0\nv 0 0 100\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nusemtl m\nf 1/1 3/3 2/2\nf 1/1 2/2 4/4\nf 1/1 4/4 3/3\nf 2/2 3/3 4/4\n",
    )
    .unwrap();
    std::fs::write(d.path().join("a.mtl"), "newmtl m\nmap_Kd missing.png\n").unwrap();
    let objs = load_object_dir(d.path(), LengthUnit::Millimetre).unwrap();
    assert_eq!(objs.len(), 1);
    assert!(objs[0].texture.is_none());
    assert!(matches!(objs[0].shading(), Shading::Flat(_)));
    assert!((model_diameter(&objs[0].mesh.vertices_m) - 0.1 * 2f64.sqrt()).abs() < 1e-9);
    std::fs::write(
        d.path().join("b.ply"),
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n",
    )
    .unwrap();
    let e = load_object_dir(d.path(), LengthUnit::Millimetre)
        .unwrap_err()
        .to_string();
    assert!(e.contains("b.ply") && e.contains("no faces"), "{e}");
}

/// The google_16k OBJs of the tuna can, mug and large clamp hold `vn nan nan nan`: synth
/// repairs them at load, so it renders and writes its models instead of failing after the
/// last frame.
#[test]
fn a_flat_folder_with_nan_normals_synthesises_and_writes_its_models() {
    let d = tempfile::tempdir().unwrap();
    let objs_dir = d.path().join("objects");
    std::fs::create_dir_all(&objs_dir).unwrap();
    std::fs::write(
        objs_dir.join("tet.obj"),
        "v 0 0 0\nv 60 0 0\nv 0 60 0\nv 0 0 60\nvn 0 0 -1\nvn nan nan nan\n\
         f 1//1 3//1 2//2\nf 1//1 2//2 4//1\nf 1//1 4//1 3//1\nf 2//2 3//1 4//1\n",
    )
    .unwrap();
    let objects = load_object_dir(&objs_dir, LengthUnit::Millimetre).unwrap();
    let normals = objects[0].mesh.normals.as_ref().unwrap();
    assert!(normals.iter().flatten().all(|c| c.is_finite()));
    let (width, height) = (48, 36);
    let cfg = SynthConfig {
        width,
        height,
        intrinsics: default_intrinsics(width, height),
        scenes: 1,
        frames_per_scene: 1,
        objects_per_frame: (1, 1),
        distractors: (0, 0),
        ..SynthConfig::default()
    };
    let out = d.path().join("ds");
    let s = generate(&out, &objects, &cfg, OutputMode::Create, &|| {}).unwrap();
    assert_eq!(s.frames, 1);
    let back = load_mesh(
        &out.join(MODELS_DIR).join("obj_000001.ply"),
        LengthUnit::Millimetre,
    )
    .unwrap();
    assert_eq!(back.faces.len(), 4);
    assert!(
        back.normals
            .unwrap()
            .iter()
            .flatten()
            .all(|c| c.is_finite())
    );
}

#[test]
fn approximate_diameter_is_close() {
    let pts: Vec<Vec3> = (0..20_000)
        .map(|i| {
            let a = i as f64 * 0.001;
            [0.1 * a.cos(), 0.05 * a.sin(), 0.02 * (3.0 * a).sin()]
        })
        .collect();
    let exact = cfpose_geom::model::diameter(&pts[..6000]);
    let approx = model_diameter(&pts);
    assert!(
        approx >= exact * 0.999 && approx <= 0.2 + 1e-9,
        "{approx} {exact}"
    );
}

/// FNV-1a over every file's path and bytes, in path order.
fn tree_hash(root: &Path) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (p, bytes) in files(root) {
        for b in p.to_string_lossy().bytes().chain(bytes) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// [`tree_hash`] of `tiny_cfg("test")` without randomisation, as the generator wrote it before
/// issue 13 (measured on the commit before it).
const PLAIN_TREE_HASH: u64 = 0xd90d_d1bf_9bab_2717;

#[test]
fn the_plain_configuration_renders_what_the_generator_did_before() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a");
    let cfg = tiny_cfg("test").without_randomisation();
    generate(
        &a,
        &builtin_synth_objects(),
        &cfg,
        OutputMode::Create,
        &|| {},
    )
    .unwrap();
    // Since then the printed box's texture is written beside its model, named by a
    // `TextureFile` comment (BOP's way); take both out and the rest is byte for byte as before.
    let models = a.join(MODELS_DIR);
    std::fs::remove_file(models.join("obj_000002.png")).expect("the box's texture");
    let ply = models.join("obj_000002.ply");
    let text = std::fs::read(&ply).unwrap();
    let line = b"comment TextureFile obj_000002.png\n";
    let at = text
        .windows(line.len())
        .position(|w| w == line)
        .expect("the TextureFile comment");
    std::fs::write(&ply, [&text[..at], &text[at + line.len()..]].concat()).unwrap();
    assert_eq!(tree_hash(&a), PLAIN_TREE_HASH);
    // And the randomised default does not.
    let b = d.path().join("b");
    generate(
        &b,
        &builtin_synth_objects(),
        &tiny_cfg("test"),
        OutputMode::Create,
        &|| {},
    )
    .unwrap();
    assert_ne!(tree_hash(&b), PLAIN_TREE_HASH);
}

#[test]
fn jittered_intrinsics_are_written_per_frame_and_match_the_masks() {
    let d = tempfile::tempdir().unwrap();
    let objects = builtin_synth_objects();
    let cfg = SynthConfig {
        intrinsics_jitter: Some(IntrinsicsJitter {
            focal_fraction: 0.05,
            principal_px: 4.0,
        }),
        ..tiny_cfg("test")
    };
    let out = d.path().join("ds");
    generate(&out, &objects, &cfg, OutputMode::Create, &|| {}).unwrap();
    let ds = Dataset::open(&out, None, "test", None).unwrap();
    let ks: Vec<Intrinsics> = ds.frames.iter().map(|f| f.intrinsics).collect();
    assert!(
        ks.iter().all(|k| *k != cfg.intrinsics),
        "every frame jittered"
    );
    assert!(ks.windows(2).all(|w| w[0] != w[1]), "a new K per frame");
    let camera = |intrinsics| crate::render::Camera {
        intrinsics,
        width: cfg.width,
        height: cfg.height,
    };
    let options = crate::render::RenderOptions {
        color: false,
        cull_back_faces: false,
        ..crate::render::RenderOptions::default()
    };
    let (mut same, mut nominal_diff, mut checked) = (0u64, 0u64, 0);
    for f in &ds.frames {
        for i in &f.instances {
            let Some(o) = objects.iter().find(|o| o.obj_id == i.obj_id) else {
                panic!("unknown object {}", i.obj_id)
            };
            let written = imageio::read_mask(i.mask_path.as_ref().unwrap(), None).unwrap();
            let obj = crate::render::RenderObject {
                mesh: &o.mesh,
                pose: i.pose,
                shading: Shading::Flat([0; 3]),
                instance_id: 1,
            };
            let light = crate::render::Light::default();
            let from_gt = crate::render::render(&camera(f.intrinsics), &[obj], &light, &options);
            let nominal = crate::render::render(&camera(cfg.intrinsics), &[obj], &light, &options);
            for (idx, p) in written.pixels().enumerate() {
                let on = p.0[0] > 0;
                same += u64::from(on == (from_gt.depth_m[idx] > 0.0));
                nominal_diff += u64::from(on != (nominal.depth_m[idx] > 0.0));
            }
            checked += 1;
        }
    }
    assert!(checked >= 6);
    let px = checked as u64 * u64::from(cfg.width * cfg.height);
    assert_eq!(same, px, "GT K and pose reproduce every mask pixel");
    assert!(
        nominal_diff > 50,
        "the nominal K would not ({nominal_diff} px off)"
    );
}

#[test]
fn bad_config_fields_are_named() {
    let d = tempfile::tempdir().unwrap();
    let objects = builtin_synth_objects();
    let out = d.path().join("ds");
    let err = |cfg: SynthConfig| {
        generate(&out, &objects, &cfg, OutputMode::Create, &|| {})
            .unwrap_err()
            .to_string()
    };
    let e = err(SynthConfig {
        lights: Some(LightsConfig {
            count: (0, 2),
            ..LightsConfig::default()
        }),
        ..tiny_cfg("train")
    });
    assert!(e.contains("lights.count"), "{e}");
    let e = err(SynthConfig {
        distance_m: (1.0, 0.5),
        ..tiny_cfg("train")
    });
    assert!(e.contains("distance_m"), "{e}");
    let e = err(SynthConfig {
        specular: Some(SpecularConfig {
            shininess_log2: (3, 40),
            ..SpecularConfig::default()
        }),
        ..tiny_cfg("train")
    });
    assert!(e.contains("specular.shininess_log2"), "{e}");
    let e = err(SynthConfig {
        sensor: SensorConfig {
            hole_dropout: -0.1,
            ..SensorConfig::default()
        },
        ..tiny_cfg("train")
    });
    assert!(e.contains("sensor.hole_dropout"), "{e}");
    assert!(!out.exists(), "nothing written");
}

#[test]
fn the_ycbv_preset_and_config_round_trip() {
    let cfg = SynthConfig::default().with_camera(CameraPreset::Ycbv);
    assert_eq!((cfg.width, cfg.height), (640, 480));
    assert_eq!(cfg.intrinsics.fx, 1066.778);
    assert_eq!(cfg.intrinsics.cy, 241.3109);
    assert_eq!(cfg.distance_m, (0.5, 1.5));
    let json = serde_json::to_string(&cfg).unwrap();
    let back: SynthConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    // Fields left out take the (randomised) defaults.
    let partial: SynthConfig = serde_json::from_str(r#"{"scenes": 3}"#).unwrap();
    assert_eq!(partial.scenes, 3);
    assert_eq!(partial.lights, Some(LightsConfig::default()));
}
