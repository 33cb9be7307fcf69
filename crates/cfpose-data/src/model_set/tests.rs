//! Model sets from tiny hand-written meshes: every validation error, the repairs, units,
//! symmetries and the round trip through synth's loader.

use super::*;
use crate::synth::load_object_dir;

/// A closed box `sx` x `sy` x `sz` (file units) centred at the origin, 8 vertices, 12
/// triangles, with UVs; `normal` is the `vn` line every vertex uses.
fn box_obj(sx: f64, sy: f64, sz: f64, normal: &str, mtl: Option<&str>) -> String {
    let mut s = String::new();
    if let Some(m) = mtl {
        s.push_str(&format!("mtllib {m}\nusemtl mat\n"));
    }
    for i in 0..8 {
        let x = if i & 1 == 0 { -sx / 2.0 } else { sx / 2.0 };
        let y = if i & 2 == 0 { -sy / 2.0 } else { sy / 2.0 };
        let z = if i & 4 == 0 { -sz / 2.0 } else { sz / 2.0 };
        s.push_str(&format!("v {x} {y} {z}\n"));
    }
    for i in 0..8 {
        s.push_str(&format!(
            "vt {} {}\n",
            f64::from(i & 1) * 1.5,
            f64::from(i >> 1) * 0.25
        ));
    }
    s.push_str(&format!("vn {normal}\n"));
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    for q in quads {
        let [a, b, c, d] = q.map(|i| i + 1);
        s.push_str(&format!(
            "f {a}/{a}/1 {b}/{b}/1 {c}/{c}/1\nf {a}/{a}/1 {c}/{c}/1 {d}/{d}/1\n"
        ));
    }
    s
}

fn write_textured(dir: &Path, name: &str, obj: &str) {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("textured.obj"), obj).unwrap();
    std::fs::write(
        d.join("textured.mtl"),
        "newmtl mat\nmap_Kd texture_map.png\n",
    )
    .unwrap();
    let img = image::RgbImage::from_pixel(4, 4, image::Rgb([200, 20, 20]));
    img.save(d.join("texture_map.png")).unwrap();
}

fn cfg(source: &Path) -> ModelSetConfig {
    ModelSetConfig {
        source: source.to_path_buf(),
        transforms: None,
        ids: None,
        unit: UnitChoice::Auto,
        symmetric_obj_ids: Some(Vec::new()),
        overwrite: false,
    }
}

fn err(cfg: &ModelSetConfig, out: &Path) -> String {
    build_model_set(cfg, out).unwrap_err().to_string()
}

#[test]
fn builds_a_set_that_synth_loads_back_with_ids_textures_and_symmetries() {
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("src");
    // Millimetres: a 40 x 60 x 80 mm box, and a 20 mm cube with NaN normals.
    write_textured(
        &src,
        "b_box",
        &box_obj(40.0, 60.0, 80.0, "0 0 1", Some("textured.mtl")),
    );
    write_textured(
        &src,
        "a_cube",
        &box_obj(20.0, 20.0, 20.0, "nan nan nan", Some("textured.mtl")),
    );
    let transforms = d.path().join("t.txt");
    std::fs::write(
        &transforms,
        "# name tx ty tz\nb_box 0.1 0 0 9.9\na_cube 0 0 0.5\n",
    )
    .unwrap();
    let ids = d.path().join("ids.txt");
    std::fs::write(&ids, "zz_unused\nb_box\na_cube\n").unwrap();
    let out = d.path().join("models");
    let c = ModelSetConfig {
        transforms: Some(transforms),
        ids: Some(ids),
        symmetric_obj_ids: Some(vec![2]),
        ..cfg(&src)
    };
    let s = build_model_set(&c, &out).unwrap();
    assert_eq!(s.unit, LengthUnit::Millimetre);
    assert!(s.unit_detected);
    let ids: Vec<(u32, &str)> = s
        .models
        .iter()
        .map(|m| (m.obj_id, m.name.as_str()))
        .collect();
    assert_eq!(ids, vec![(2, "b_box"), (3, "a_cube")]);
    let cube = &s.models[1];
    assert_eq!(cube.repairs.recomputed_normals, 8);
    assert_eq!(s.models[0].repairs, MeshRepairs::default());
    assert!(cube.textured && s.models[0].textured);
    // A 40 x 60 x 80 box has three 180-degree turns.
    assert_eq!(s.models[0].symmetry, SymmetryFit::Discrete(3));
    assert_eq!(cube.symmetry, SymmetryFit::None);
    let diag = (40f64.powi(2) + 60f64.powi(2) + 80f64.powi(2)).sqrt() / 1e3;
    assert!((s.models[0].diameter_m - diag).abs() < 1e-9);

    for f in [
        "obj_000002.ply",
        "obj_000002.png",
        "obj_000003.ply",
        "obj_000003.png",
        MODELS_INFO,
        MODEL_NAMES,
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let names = read_model_names(&out.join(MODEL_NAMES)).unwrap();
    assert_eq!(names[&2], "b_box");

    let objects = load_object_dir(&out, LengthUnit::Millimetre).unwrap();
    assert_eq!(objects.len(), 2);
    let (b, a) = (&objects[0], &objects[1]);
    assert_eq!((b.obj_id, b.name.as_str()), (2, "b_box"));
    assert_eq!((a.obj_id, a.name.as_str()), (3, "a_cube"));
    assert!(b.texture.is_some() && a.texture.is_some());
    assert_eq!(b.symmetries.discrete.len(), 3);
    assert!(!a.symmetries.is_symmetric());
    // Transformed: the box centre moved by t = (0.1, 0, 0) m, the cube's by (0, 0, 0.5).
    let mean = |m: &Mesh, k: usize| {
        m.vertices_m.iter().map(|v| v[k]).sum::<f64>() / m.vertices_m.len() as f64
    };
    assert!((mean(&b.mesh, 0) - 0.1).abs() < 1e-6);
    assert!((mean(&a.mesh, 2) - 0.5).abs() < 1e-6);
    // Repaired normals are unit and point out of the cube.
    for (v, n) in a
        .mesh
        .vertices_m
        .iter()
        .zip(a.mesh.normals.as_ref().unwrap())
    {
        let c = [v[0], v[1], v[2] - 0.5];
        assert!(((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-6);
        assert!(c[0] * n[0] + c[1] * n[1] + c[2] * n[2] > 0.0, "{v:?} {n:?}");
    }
    let info = bop::read_models_info_symmetries(&out.join(MODELS_INFO)).unwrap();
    assert_eq!(info[&2].discrete.len(), 3);

    // An existing set is refused unless overwriting.
    let e = err(&c, &out);
    assert!(e.contains("--overwrite"), "{e}");
    let again = ModelSetConfig {
        overwrite: true,
        ..c
    };
    build_model_set(&again, &out).unwrap();
    assert!(out.join("obj_000002.ply").is_file());
}

#[test]
fn a_cylinder_gets_a_continuous_symmetry_about_its_axis() {
    // A closed cylinder of radius 30 mm and height 100 mm along x, 360 sides, 2 rings.
    let (sides, r, h) = (360, 30.0, 100.0);
    let mut s = String::new();
    for ring in 0..2 {
        for i in 0..sides {
            let a = (i as f64) * std::f64::consts::TAU / sides as f64;
            s.push_str(&format!(
                "v {} {} {}\n",
                ring as f64 * h,
                r * a.cos(),
                r * a.sin()
            ));
        }
    }
    for i in 0..sides {
        let j = (i + 1) % sides;
        let (a, b, c, d) = (i + 1, j + 1, j + 1 + sides, i + 1 + sides);
        s.push_str(&format!("f {a} {b} {c}\nf {a} {c} {d}\n"));
    }
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("src");
    std::fs::create_dir_all(&src).unwrap();
    std::fs::write(src.join("can.obj"), s).unwrap();
    let out = d.path().join("out");
    let s = build_model_set(
        &ModelSetConfig {
            symmetric_obj_ids: Some(vec![1]),
            unit: UnitChoice::Stated(LengthUnit::Millimetre),
            ..cfg(&src)
        },
        &out,
    )
    .unwrap();
    let m = &s.models[0];
    assert_eq!(m.symmetry, SymmetryFit::Continuous);
    let c = &m.symmetries.continuous[0];
    assert!(c.axis[0].abs() > 0.999, "{:?}", c.axis);
    assert!(c.offset_m[1].abs() < 1e-6 && c.offset_m[2].abs() < 1e-6);
    assert!(!m.textured);
    // No normals in the file: all computed.
    assert_eq!(m.repairs.recomputed_normals, 2 * sides);
}

#[test]
fn every_validation_error_names_the_file_and_the_field() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    let case = |name: &str, obj: &str| {
        let src = d.path().join(name);
        std::fs::create_dir_all(&src).unwrap();
        let p = src.join("m.obj");
        std::fs::write(&p, obj).unwrap();
        (src, p.display().to_string())
    };
    // No faces.
    let (src, p) = case("nofaces", "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n");
    let e = err(&cfg(&src), &out);
    assert!(
        e.starts_with(&p) && e.contains("faces") && e.contains("no faces"),
        "{e}"
    );
    // Non-finite vertex.
    let (src, p) = case("nanv", "v 0 0 0\nv nan 0 0\nv 0 0.1 0\nf 1 2 3\n");
    let e = err(&cfg(&src), &out);
    assert!(e.starts_with(&p) && e.contains("v[1]"), "{e}");
    // Non-finite UV; UVs outside [0, 1] are fine (the box has u up to 1.5).
    let (src, p) = case(
        "nanuv",
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nvt 0 0\nvt nan 0\nvt 0 1\nf 1/1 2/2 3/3\n",
    );
    let e = err(&cfg(&src), &out);
    assert!(
        e.starts_with(&p) && e.contains("uvs") && e.contains("not finite"),
        "{e}"
    );
    // Missing texture named by the MTL.
    let (src, p) = case("notex", &box_obj(0.1, 0.1, 0.1, "0 0 1", Some("m.mtl")));
    std::fs::write(src.join("m.mtl"), "newmtl mat\nmap_Kd gone.png\n").unwrap();
    let e = err(&cfg(&src), &out);
    assert!(
        e.starts_with(&p) && e.contains("map_Kd") && e.contains("gone.png"),
        "{e}"
    );
    // Non-manifold: one triangle soup edge shared by 3 of 3 triangles (every edge counted:
    // 1 of 7 edges = 14 %, above the 5 % limit).
    let (src, p) = case(
        "fin",
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 -0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 2 5\n",
    );
    let e = err(&cfg(&src), &out);
    assert!(
        e.starts_with(&p) && e.contains("faces") && e.contains("more than two"),
        "{e}"
    );
    // Nothing was written by any of the failures.
    assert!(!out.exists());
}

#[test]
fn a_few_non_manifold_edges_warn_but_pass() {
    let mut mesh = Mesh {
        vertices_m: vec![[0.0; 3]; 40],
        ..Mesh::default()
    };
    // A strip of 36 triangles (manifold) plus one fin on edge (0, 1).
    for i in 0..36u32 {
        mesh.faces.push([i, i + 1, i + 2]);
    }
    mesh.faces.push([0, 1, 39]);
    mesh.faces.push([0, 1, 38]);
    assert_eq!(check_manifold(&mesh, Path::new("x.ply")).unwrap(), 1);
}

#[test]
fn transforms_and_ids_files_are_checked_against_the_meshes() {
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("src");
    std::fs::create_dir_all(&src).unwrap();
    std::fs::write(src.join("one.obj"), box_obj(0.1, 0.1, 0.1, "0 0 1", None)).unwrap();
    std::fs::write(src.join("two.obj"), box_obj(0.1, 0.2, 0.1, "0 0 1", None)).unwrap();
    let out = d.path().join("out");
    let t = d.path().join("t.txt");
    let with_t = ModelSetConfig {
        transforms: Some(t.clone()),
        ..cfg(&src)
    };
    std::fs::write(&t, "# c\none 0 0 0\ntwo 0 0 0\nthree 1 2 3\n").unwrap();
    let e = err(&with_t, &out);
    assert!(
        e.starts_with(&t.display().to_string()) && e.contains("line 4") && e.contains("three"),
        "{e}"
    );
    std::fs::write(&t, "one 0 0 0\n").unwrap();
    let e = err(&with_t, &out);
    assert!(e.contains("t.txt") && e.contains("\"two\""), "{e}");
    std::fs::write(&t, "one 0 0 0\ntwo 0 x 0\n").unwrap();
    let e = err(&with_t, &out);
    assert!(e.contains("line 2") && e.contains("ty"), "{e}");
    std::fs::write(&t, "one 0 0\n").unwrap();
    assert!(err(&with_t, &out).contains("line 1"));

    let ids = d.path().join("ids.txt");
    let with_ids = ModelSetConfig {
        ids: Some(ids.clone()),
        ..cfg(&src)
    };
    std::fs::write(&ids, "one\nthree\n").unwrap();
    let e = err(&with_ids, &out);
    assert!(
        e.contains("ids.txt") && e.contains("meshes not listed: two"),
        "{e}"
    );
    std::fs::write(&ids, "one\n\ntwo\n").unwrap();
    assert!(err(&with_ids, &out).contains("line 2"));
    std::fs::write(&ids, "one\ntwo\none\n").unwrap();
    assert!(err(&with_ids, &out).contains("listed twice"));

    // No ids file: 1.. in name order; metres detected.
    let s = build_model_set(&cfg(&src), &out).unwrap();
    assert_eq!(s.unit, LengthUnit::Metre);
    let got: Vec<(u32, &str)> = s
        .models
        .iter()
        .map(|m| (m.obj_id, m.name.as_str()))
        .collect();
    assert_eq!(got, vec![(1, "one"), (2, "two")]);
    // A symmetric id that is not there.
    let e = err(
        &ModelSetConfig {
            symmetric_obj_ids: Some(vec![9]),
            overwrite: true,
            ..cfg(&src)
        },
        &out,
    );
    assert!(e.contains("symmetric") && e.contains('9'), "{e}");
}

#[test]
fn units_are_detected_from_the_diagonal() {
    let mesh = |s: f64| Mesh {
        vertices_m: vec![[0.0; 3], [s, s, s]],
        ..Mesh::default()
    };
    let src = Path::new("src");
    // A 10 cm object written in m, cm and mm.
    assert_eq!(detect_unit(src, &[mesh(0.1)]).unwrap(), LengthUnit::Metre);
    assert_eq!(
        detect_unit(src, &[mesh(10.0)]).unwrap(),
        LengthUnit::Centimetre
    );
    assert_eq!(
        detect_unit(src, &[mesh(100.0)]).unwrap(),
        LengthUnit::Millimetre
    );
    // 1.7 km in any unit is not an object.
    let e = detect_unit(src, &[mesh(1e6)]).unwrap_err().to_string();
    assert!(e.starts_with("src") && e.contains("unit"), "{e}");
    assert_eq!("auto".parse::<UnitChoice>(), Ok(UnitChoice::Auto));
    assert_eq!(
        "cm".parse::<UnitChoice>(),
        Ok(UnitChoice::Stated(LengthUnit::Centimetre))
    );
    assert!("inch".parse::<UnitChoice>().unwrap_err().contains("auto"));
}

#[test]
fn ycbv_names_get_the_ycbv_symmetric_ids() {
    let ids: BTreeMap<String, u32> = YCBV_CLASSES
        .iter()
        .enumerate()
        .map(|(i, n)| (n.to_string(), i as u32 + 1))
        .collect();
    assert!(are_ycbv_classes(&ids));
    let mut off = ids.clone();
    off.insert("002_master_chef_can".into(), 2);
    assert!(!are_ycbv_classes(&off));
}
