//! The built-in procedural object set (issue 3, "Built-in objects"): nine meshes generated in
//! code, in metres, centred on their 3D-box centre, z up for objects that stand naturally,
//! 5–25 cm, each with its symmetries as BOP's `models_info.json` states them.
//!
//! | id | name | shape | symmetry |
//! | --- | --- | --- | --- |
//! | 1 | can | cylinder, horizontal colour bands | continuous about z |
//! | 2 | printed_box | cuboid with a generated label texture | none (the print breaks it) |
//! | 3 | bowl | thick-walled bowl, radial rings | continuous about z |
//! | 4 | mug | cylinder body + handle | none (the handle) |
//! | 5 | clamp | base plate with two jaws, one colour | discrete: 180° about z |
//! | 6 | screwdriver | handle + shaft along x, side stripe on the handle | none (the stripe) |
//! | 7 | banana | tapering curved tube, differently coloured ends | none |
//! | 8 | brick | cuboid, colour a function of `abs(x), abs(y), abs(z)` | discrete: 180° about x, y, z |
//! | 9 | bottle | bottle with neck and cap, colour bands | continuous about z |
//!
//! Every mesh is closed and wound outward (tested: positive signed volume; every edge, after
//! welding seams, used once in each direction).

use cfpose_geom::pose::axis_angle;
use cfpose_geom::{ContinuousSymmetry, Pose, Symmetries, Vec3};
use image::RgbImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::mesh::Mesh;

pub mod shapes;
pub mod texture;

use shapes::{append, atlas_box, centre_on_box, grid_box, lathe, tube};
use texture::mix;

/// Vertices around a ring of a round object.
const ROUND_SEGMENTS: u32 = 48;
/// Vertices around a thin tube (handles, shafts).
const THIN_SEGMENTS: u32 = 16;
/// Quads per face side of subdivided boxes (for per-vertex colour patterns).
const BOX_CELLS: u32 = 8;
/// Seed of the printed-box label, so the built-in set never changes.
const PRINT_SEED: u64 = 0x5EED_B0C5;

/// One built-in object.
#[derive(Debug, Clone)]
pub struct BuiltinObject {
    /// BOP object id, 1..=N in table order.
    pub obj_id: u32,
    pub name: &'static str,
    /// Metres, centred on the 3D-box centre, per-vertex colours (and UVs when textured).
    pub mesh: Mesh,
    pub symmetries: Symmetries,
    /// Texture for the mesh's UVs (the printed box), when the object has one.
    pub texture: Option<RgbImage>,
}

fn z_axis_continuous() -> Symmetries {
    Symmetries {
        discrete: Vec::new(),
        continuous: vec![ContinuousSymmetry {
            axis: [0.0, 0.0, 1.0],
            offset_m: [0.0; 3],
        }],
    }
}

fn half_turn(axis: Vec3) -> Pose {
    let mut r = axis_angle(axis, std::f64::consts::PI);
    // Exact zeros and ones, so models_info holds clean matrices.
    r.iter_mut().for_each(|x| *x = x.round());
    Pose::new(r, nalgebra::Vector3::zeros())
}

/// Horizontal colour bands by height: `bands` is `(z_from_m, colour)` sorted by z.
fn banded(bands: &'static [(f64, [u8; 3])]) -> impl Fn(Vec3, f64) -> [u8; 3] {
    move |p, _| {
        bands
            .iter()
            .rev()
            .find(|(z, _)| p[2] >= *z - 1e-9)
            .map_or(bands[0].1, |b| b.1)
    }
}

fn can() -> Mesh {
    const R: f64 = 0.033;
    const H: f64 = 0.122;
    const RIM: f64 = 0.004;
    const BANDS: &[(f64, [u8; 3])] = &[
        (-1.0, [170, 170, 175]),
        (0.012, [200, 30, 40]),
        (0.05, [240, 240, 240]),
        (0.07, [200, 30, 40]),
        (0.11, [170, 170, 175]),
    ];
    let mut m = lathe(
        &[
            (0.0, 0.0),
            (R - RIM, 0.0),
            (R, RIM),
            (R, H - RIM),
            (R - RIM, H),
            (0.0, H),
        ],
        ROUND_SEGMENTS,
        &banded(BANDS),
    );
    centre_on_box(&mut m);
    m
}

fn printed_box() -> (Mesh, RgbImage) {
    let mesh = atlas_box([0.16, 0.10, 0.05], [200, 40, 30]);
    let tex = texture::printed_box_atlas(&mut ChaCha8Rng::seed_from_u64(PRINT_SEED));
    (mesh, tex)
}

fn bowl() -> Mesh {
    const R: f64 = 0.08;
    const H: f64 = 0.055;
    const WALL: f64 = 0.006;
    const FOOT_R: f64 = 0.035;
    let ring = |p: Vec3, _: f64| {
        let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
        let t = ((r * 160.0).sin() * 0.5 + 0.5) * 0.35;
        mix(
            [60, 110, 190],
            [240, 240, 230],
            t + if p[2] > H - 0.004 { 0.6 } else { 0.0 },
        )
    };
    // Outer wall from the foot up to the rim, then the inner wall back down.
    let mut profile = vec![(0.0, 0.0), (FOOT_R, 0.0)];
    const STEPS: u32 = 10;
    for i in 1..=STEPS {
        let a = f64::from(i) / f64::from(STEPS) * std::f64::consts::FRAC_PI_2;
        profile.push((FOOT_R + (R - FOOT_R) * a.sin(), H * (1.0 - a.cos())));
    }
    for i in (1..=STEPS).rev() {
        let a = f64::from(i) / f64::from(STEPS) * std::f64::consts::FRAC_PI_2;
        let r = FOOT_R + (R - WALL - FOOT_R) * a.sin();
        profile.push((r, WALL + (H - WALL) * (1.0 - a.cos())));
    }
    profile.push((0.0, WALL));
    let mut m = lathe(&profile, ROUND_SEGMENTS, &ring);
    centre_on_box(&mut m);
    m
}

fn mug() -> Mesh {
    const R: f64 = 0.04;
    const H: f64 = 0.095;
    const HANDLE_R: f64 = 0.006;
    const HANDLE_REACH: f64 = 0.03;
    const BANDS: &[(f64, [u8; 3])] = &[(-1.0, [30, 120, 80]), (0.08, [235, 235, 225])];
    let mut body = lathe(
        &[(0.0, 0.0), (R, 0.0), (R, H), (0.0, H)],
        ROUND_SEGMENTS,
        &banded(BANDS),
    );
    // A half-ring handle on +x, its ends sunk into the body wall.
    const STEPS: u32 = 14;
    let centre: Vec<Vec3> = (0..=STEPS)
        .map(|i| {
            let a = std::f64::consts::PI * f64::from(i) / f64::from(STEPS);
            [
                R - 0.004 + HANDLE_REACH * a.sin(),
                0.0,
                H / 2.0 + 0.03 * a.cos(),
            ]
        })
        .collect();
    let handle = tube(
        &centre,
        &vec![HANDLE_R; centre.len()],
        THIN_SEGMENTS,
        0.0,
        &|_, _| [30, 120, 80],
    );
    append(&mut body, &handle);
    centre_on_box(&mut body);
    body
}

fn clamp() -> Mesh {
    const COLOR: [u8; 3] = [90, 95, 105];
    let solid = |_: Vec3, _: f64| COLOR;
    let mut m = grid_box([0.0, 0.0, 0.005], [0.12, 0.04, 0.01], 1, &solid);
    for sx in [-1.0, 1.0] {
        append(
            &mut m,
            &grid_box([sx * 0.052, 0.0, 0.034], [0.016, 0.038, 0.052], 1, &solid),
        );
        // Jaw lips pointing inwards, symmetric under the half turn. Parts overlap rather
        // than touch, so no two parts share a vertex.
        append(
            &mut m,
            &grid_box([sx * 0.037, 0.0, 0.054], [0.018, 0.03, 0.01], 1, &solid),
        );
    }
    centre_on_box(&mut m);
    m
}

fn screwdriver() -> Mesh {
    const HANDLE_L: f64 = 0.09;
    const HANDLE_R: f64 = 0.014;
    const SHAFT_L: f64 = 0.11;
    const SHAFT_R: f64 = 0.0035;
    const STEPS: u32 = 12;
    let xs: Vec<Vec3> = (0..=STEPS)
        .map(|i| [HANDLE_L * f64::from(i) / f64::from(STEPS), 0.0, 0.0])
        .collect();
    let radii: Vec<f64> = (0..=STEPS)
        .map(|i| {
            let t = f64::from(i) / f64::from(STEPS);
            HANDLE_R * (0.75 + 0.25 * (t * std::f64::consts::PI).sin())
        })
        .collect();
    // A yellow stripe on one side of the red handle breaks the symmetry about x.
    let handle_color = |_: Vec3, theta: f64| {
        if theta.sin() > 0.8 {
            [240, 200, 30]
        } else {
            [190, 25, 25]
        }
    };
    let mut m = tube(&xs, &radii, ROUND_SEGMENTS / 2, 0.3, &handle_color);
    let shaft = tube(
        &[[HANDLE_L - 0.01, 0.0, 0.0], [HANDLE_L + SHAFT_L, 0.0, 0.0]],
        &[SHAFT_R, SHAFT_R * 0.6],
        THIN_SEGMENTS,
        0.5,
        &|_, _| [185, 190, 195],
    );
    append(&mut m, &shaft);
    centre_on_box(&mut m);
    m
}

fn banana() -> Mesh {
    const ARC_R: f64 = 0.11;
    const ARC: f64 = 1.6;
    const MAX_R: f64 = 0.017;
    const STEPS: u32 = 24;
    let centre: Vec<Vec3> = (0..=STEPS)
        .map(|i| {
            let a = -ARC / 2.0 + ARC * f64::from(i) / f64::from(STEPS);
            [ARC_R * a.sin(), 0.0, ARC_R * (1.0 - a.cos())]
        })
        .collect();
    // Asymmetric taper: a long thin stem end, a short blunt tip.
    let radii: Vec<f64> = (0..=STEPS)
        .map(|i| {
            let t = f64::from(i) / f64::from(STEPS);
            MAX_R * (t.powf(0.6) * (1.0 - t).powf(0.3)).max(0.12) * 1.6
        })
        .collect();
    let x_end = ARC_R * (ARC / 2.0).sin();
    let color = move |p: Vec3, _: f64| {
        let t = (p[0] / x_end + 1.0) / 2.0;
        if t < 0.06 {
            [95, 75, 30]
        } else if t > 0.96 {
            [40, 35, 20]
        } else {
            mix([235, 205, 50], [150, 180, 40], (0.3 - t).max(0.0) * 2.0)
        }
    };
    let mut m = tube(&centre, &radii, THIN_SEGMENTS + 4, 0.4, &color);
    centre_on_box(&mut m);
    m
}

fn brick() -> Mesh {
    const SIZE: Vec3 = [0.2, 0.095, 0.06];
    let color = |p: Vec3, _: f64| {
        // Darker towards the edges; a function of |x|, |y|, |z| only, so the half turns
        // about the box axes are symmetries of the coloured object.
        let edge = [0, 1, 2]
            .iter()
            .filter(|&&k| p[k].abs() > SIZE[k] / 2.0 - 1e-6)
            .count();
        mix([170, 70, 45], [90, 35, 25], 0.2 * edge as f64)
    };
    grid_box([0.0; 3], SIZE, BOX_CELLS, &color)
}

fn bottle() -> Mesh {
    const R: f64 = 0.035;
    const NECK_R: f64 = 0.012;
    const BANDS: &[(f64, [u8; 3])] = &[
        (-1.0, [40, 150, 60]),
        (0.06, [245, 245, 240]),
        (0.12, [40, 150, 60]),
        (0.2, [230, 180, 20]),
    ];
    let mut m = lathe(
        &[
            (0.0, 0.0),
            (R - 0.004, 0.0),
            (R, 0.004),
            (R, 0.14),
            (R * 0.8, 0.16),
            (NECK_R, 0.18),
            (NECK_R, 0.2),
            (NECK_R + 0.002, 0.2),
            (NECK_R + 0.002, 0.22),
            (0.0, 0.22),
        ],
        ROUND_SEGMENTS,
        &banded(BANDS),
    );
    centre_on_box(&mut m);
    m
}

/// The built-in set, ids 1..=N in the order of the module table.
pub fn builtin_objects() -> Vec<BuiltinObject> {
    let (box_mesh, box_tex) = printed_box();
    let clamp_sym = Symmetries {
        discrete: vec![half_turn([0.0, 0.0, 1.0])],
        continuous: Vec::new(),
    };
    let brick_sym = Symmetries {
        discrete: vec![
            half_turn([1.0, 0.0, 0.0]),
            half_turn([0.0, 1.0, 0.0]),
            half_turn([0.0, 0.0, 1.0]),
        ],
        continuous: Vec::new(),
    };
    let entries: Vec<(&'static str, Mesh, Symmetries, Option<RgbImage>)> = vec![
        ("can", can(), z_axis_continuous(), None),
        (
            "printed_box",
            box_mesh,
            Symmetries::default(),
            Some(box_tex),
        ),
        ("bowl", bowl(), z_axis_continuous(), None),
        ("mug", mug(), Symmetries::default(), None),
        ("clamp", clamp(), clamp_sym, None),
        ("screwdriver", screwdriver(), Symmetries::default(), None),
        ("banana", banana(), Symmetries::default(), None),
        ("brick", brick(), brick_sym, None),
        ("bottle", bottle(), z_axis_continuous(), None),
    ];
    entries
        .into_iter()
        .enumerate()
        .map(|(i, (name, mesh, symmetries, texture))| BuiltinObject {
            obj_id: i as u32 + 1,
            name,
            mesh,
            symmetries,
            texture,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::bop::ModelBox;
    use shapes::{is_closed_consistent, signed_volume};

    /// Mesh components: meshes made of several closed parts are closed too.
    #[test]
    fn builtins_are_closed_outward_centred_and_sized() {
        let objects = builtin_objects();
        assert!(objects.len() >= 8);
        let mut names = std::collections::HashSet::new();
        for (i, o) in objects.iter().enumerate() {
            assert_eq!(o.obj_id, i as u32 + 1);
            assert!(names.insert(o.name));
            let m = &o.mesh;
            assert!(signed_volume(m) > 0.0, "{}", o.name);
            assert!(is_closed_consistent(m), "{} is not closed", o.name);
            let b = ModelBox::from_points(&m.vertices_m).unwrap();
            for k in 0..3 {
                let c = b.min_m[k] + b.size_m[k] / 2.0;
                assert!(c.abs() < 1e-9, "{} box centre {k} = {c}", o.name);
            }
            let largest = b.size_m.iter().cloned().fold(0.0, f64::max);
            assert!((0.05..=0.25).contains(&largest), "{}: {largest}", o.name);
            assert_eq!(m.colors.as_ref().map(Vec::len), Some(m.vertices_m.len()));
            if o.texture.is_some() {
                assert_eq!(m.uvs.as_ref().map(Vec::len), Some(m.vertices_m.len()));
            }
        }
    }

    /// Each stated symmetry maps the vertex set onto itself (checked by nearest vertex).
    #[test]
    fn discrete_symmetries_map_the_mesh_onto_itself() {
        for o in builtin_objects() {
            for s in &o.symmetries.discrete {
                for v in &o.mesh.vertices_m {
                    let p = s.transform(v);
                    let nearest = o
                        .mesh
                        .vertices_m
                        .iter()
                        .map(|q| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>())
                        .fold(f64::INFINITY, f64::min);
                    assert!(nearest < 1e-12, "{}: {v:?}", o.name);
                }
            }
        }
        let names: Vec<_> = builtin_objects()
            .into_iter()
            .filter(|o| o.symmetries.is_symmetric())
            .map(|o| o.name)
            .collect();
        assert_eq!(names, ["can", "bowl", "clamp", "brick", "bottle"]);
    }
}
