//! Scene sampling: a textured table plane at world `z = 0` (z up), objects resting on it in
//! their stable resting poses ([`crate::mesh::resting`]; or on a random box face, the plain
//! placement) with a random turn about the up axis, or floating above it, non-overlapping footprints, random primitive distractors, per surface a
//! random highlight, and per frame a camera on a hemisphere looking at the scene centre, its
//! (jittered) intrinsics, the lights and a colour gain.
//!
//! Footprints do not overlap: interpenetrating objects would make ground truth no real
//! sensor could see; occlusion still comes from the viewpoint (objects behind others).

use cfpose_geom::pose::axis_angle;
use cfpose_geom::{Intrinsics, Pose, Vec3};
use image::RgbImage;
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand::seq::SliceRandom;

use super::realism::{jitter_intrinsics, sample_lighting, sample_specular};
use super::{Placement, SynthConfig, SynthObject};
use crate::mesh::Mesh;
use crate::mesh::resting::{RestingPose, resting_poses};
use crate::objects::shapes::{grid_box, lathe};
use crate::objects::texture::{self, random_color};
use crate::render::{Light, Lighting, Specular};

/// Tries per object to find a free spot on the table before it is left out.
const PLACEMENT_TRIES: u32 = 60;
/// Gap between footprints, metres.
const FOOTPRINT_GAP_M: f64 = 0.005;
/// Probability of the natural resting face (model -z down) among the six box faces, and of
/// the stable pose nearest to it among the resting poses.
const NATURAL_FACE_PROBABILITY: f64 = 0.5;
/// A stable pose is the natural one only when its down direction is within this cosine
/// (30 degrees) of model -z.
const NATURAL_POSE_MIN_COS: f64 = 0.866;
/// Height range of free-floating objects above the table, metres.
const FLOAT_HEIGHT_M: (f64, f64) = (0.02, 0.25);
/// Side of the square table, metres.
const TABLE_SIDE_M: f64 = 1.4;
/// Side of a procedural table texture, pixels (5.5 mm per pixel on the 1.4 m table).
const PROCEDURAL_TABLE_PX: u32 = 256;
/// Procedural far backgrounds are drawn at this fraction of the image size and scaled up.
const BACKGROUND_DOWNSCALE: u32 = 2;
/// Side lengths of random distractor primitives, metres.
const DISTRACTOR_SIZE_M: (f64, f64) = (0.03, 0.12);
/// Segments of round distractors.
const DISTRACTOR_SEGMENTS: u32 = 24;
/// Share of distractors that get a procedural texture instead of a flat colour, when
/// procedural backgrounds are on.
const DISTRACTOR_TEXTURE_PROBABILITY: f64 = 0.7;
/// Side of a distractor's procedural texture, pixels.
const DISTRACTOR_TEXTURE_PX: u32 = 64;
/// Texture repeats per metre on distractors (one tile per 5 cm).
const DISTRACTOR_TILES_PER_M: f64 = 20.0;

/// One object placed in the world (table frame, metres).
#[derive(Debug, Clone)]
pub struct Placed {
    /// Index into the object list, or into the scene's distractors.
    pub index: usize,
    /// Model -> world.
    pub world_from_model: Pose,
}

/// A distractor: a random primitive with a flat random colour or a procedural texture, not
/// annotated.
#[derive(Debug, Clone)]
pub struct Distractor {
    pub mesh: Mesh,
    pub color: [u8; 3],
    /// Procedural texture on the mesh's UVs (with [`SynthConfig::procedural_background`]);
    /// `None`: the flat `color`.
    pub texture: Option<RgbImage>,
    pub world_from_model: Pose,
}

/// Everything fixed for the frames of one scene.
#[derive(Debug, Clone)]
pub struct Scene {
    pub objects: Vec<Placed>,
    pub distractors: Vec<Distractor>,
    pub table: Mesh,
    pub table_texture: RgbImage,
    pub background: RgbImage,
    /// Point the camera looks at (world).
    pub centre: Vec3,
    /// Highlight per surface in drawing order: objects, distractors, table; empty without
    /// [`SynthConfig::specular`].
    pub specular: Vec<Specular>,
}

/// The per-frame viewpoint, camera and lighting.
#[derive(Debug, Clone)]
pub struct View {
    /// World -> camera.
    pub camera_from_world: Pose,
    /// This frame's intrinsics (the config's, jittered when asked).
    pub intrinsics: Intrinsics,
    /// Lights in the camera frame (the scene's highlights are added when rendering).
    pub lighting: Lighting,
    /// Per-channel multiplier applied to the rendered colour.
    pub gain: [f32; 3],
}

fn uniform(rng: &mut impl Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Rotation taking model axis `face` (0..6: +x, -x, +y, -y, +z, -z) to world down (-z).
fn face_down(face: usize) -> Matrix3<f64> {
    use std::f64::consts::{FRAC_PI_2, PI};
    match face {
        0 => axis_angle([0.0, 1.0, 0.0], FRAC_PI_2),
        1 => axis_angle([0.0, 1.0, 0.0], -FRAC_PI_2),
        2 => axis_angle([1.0, 0.0, 0.0], -FRAC_PI_2),
        3 => axis_angle([1.0, 0.0, 0.0], FRAC_PI_2),
        4 => axis_angle([1.0, 0.0, 0.0], PI),
        _ => Matrix3::identity(),
    }
}

/// A uniformly random rotation (Shoemake's quaternion method).
fn random_rotation(rng: &mut impl Rng) -> Matrix3<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * (tau * u3).cos(),
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
    ));
    *q.to_rotation_matrix().matrix()
}

/// Rotated vertices' box: (min, max) in world axes.
fn rotated_extent(r: &Matrix3<f64>, vertices: &[Vec3]) -> (Vector3<f64>, Vector3<f64>) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for v in vertices {
        let p = r * Vector3::from(*v);
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    (lo, hi)
}

/// Rotation that turns the model direction `down` (unit) to world down (-z).
fn turn_down(down: Vec3) -> Matrix3<f64> {
    let d = Vector3::from(down);
    let world_down = -Vector3::z();
    match nalgebra::Rotation3::rotation_between(&d, &world_down) {
        Some(r) => *r.matrix(),
        // `down` is +z: half a turn about x.
        None => face_down(4),
    }
}

/// A stable resting pose: the natural one (nearest model -z) with
/// [`NATURAL_FACE_PROBABILITY`] when there is one, else one drawn by its probability.
fn sample_resting(rng: &mut impl Rng, poses: &[RestingPose]) -> Option<Matrix3<f64>> {
    let natural = poses
        .iter()
        .min_by(|a, b| a.down[2].total_cmp(&b.down[2]))
        .filter(|p| -p.down[2] >= NATURAL_POSE_MIN_COS);
    let draw: f64 = rng.random();
    if let Some(p) = natural.filter(|_| draw < NATURAL_FACE_PROBABILITY) {
        return Some(turn_down(p.down));
    }
    let mut u = rng.random::<f64>() * poses.iter().map(|p| p.probability).sum::<f64>();
    for p in poses {
        if u < p.probability {
            return Some(turn_down(p.down));
        }
        u -= p.probability;
    }
    poses.last().map(|p| turn_down(p.down))
}

/// A random box face down, model -z with [`NATURAL_FACE_PROBABILITY`].
fn sample_box_face(rng: &mut impl Rng) -> Matrix3<f64> {
    let face = if rng.random::<f64>() < NATURAL_FACE_PROBABILITY {
        5
    } else {
        rng.random_range(0..6)
    };
    face_down(face)
}

/// Places meshes with rejection sampling in the disc of `radius_m`; returns the world poses
/// of those that fit, in input order. `resting` holds each mesh's stable poses for
/// [`Placement::Resting`] (a mesh without any falls back to box faces).
fn place_all(
    rng: &mut impl Rng,
    meshes: &[(&Mesh, &[RestingPose])],
    radius_m: f64,
    placement: Placement,
    taken: &mut Vec<(f64, f64, f64, f64)>,
) -> Vec<Option<Pose>> {
    let mut out = Vec::with_capacity(meshes.len());
    for &(mesh, resting) in meshes {
        let r = match placement {
            Placement::Resting => {
                let down = sample_resting(rng, resting).unwrap_or_else(|| sample_box_face(rng));
                let yaw = rng.random_range(0.0..std::f64::consts::TAU);
                axis_angle([0.0, 0.0, 1.0], yaw) * down
            }
            Placement::Table => {
                let down = sample_box_face(rng);
                let yaw = rng.random_range(0.0..std::f64::consts::TAU);
                axis_angle([0.0, 0.0, 1.0], yaw) * down
            }
            Placement::FreeFloating => random_rotation(rng),
        };
        let (lo, hi) = rotated_extent(&r, &mesh.vertices_m);
        let half = (hi - lo) / 2.0;
        let foot = (half.x * half.x + half.y * half.y).sqrt();
        let mut placed = None;
        for _ in 0..PLACEMENT_TRIES {
            let rad = radius_m * rng.random::<f64>().sqrt();
            let ang = rng.random_range(0.0..std::f64::consts::TAU);
            let (x, y) = (rad * ang.cos(), rad * ang.sin());
            let base = match placement {
                Placement::Table | Placement::Resting => 0.0,
                Placement::FreeFloating => uniform(rng, FLOAT_HEIGHT_M),
            };
            let z_lo = base;
            let z_hi = base + (hi.z - lo.z);
            let clear = taken.iter().all(|&(ox, oy, orad, oz_hi)| {
                let d = ((x - ox).powi(2) + (y - oy).powi(2)).sqrt();
                // Floating objects may pass over one another when their heights do not meet.
                d >= foot + orad + FOOTPRINT_GAP_M
                    || (placement == Placement::FreeFloating && (z_lo > oz_hi || z_hi < 0.0))
            });
            if clear {
                taken.push((x, y, foot, z_hi));
                let centre = (lo + hi) / 2.0;
                let t = Vector3::new(x - centre.x, y - centre.y, base - lo.z);
                placed = Some(Pose::new(r, t));
                break;
            }
        }
        out.push(placed);
    }
    out
}

/// A random primitive: box, cylinder or sphere-like (a lathe of a half circle).
fn distractor_mesh(rng: &mut impl Rng) -> Mesh {
    let s = [0; 3].map(|_| uniform(rng, DISTRACTOR_SIZE_M));
    let grey = |_: Vec3, _: f64| [128, 128, 128];
    let mut m = match rng.random_range(0..3u32) {
        0 => grid_box([0.0; 3], s, 1, &grey),
        1 => lathe(
            &[
                (0.0, -s[2] / 2.0),
                (s[0] / 2.0, -s[2] / 2.0),
                (s[0] / 2.0, s[2] / 2.0),
                (0.0, s[2] / 2.0),
            ],
            DISTRACTOR_SEGMENTS,
            &grey,
        ),
        _ => {
            const RINGS: u32 = 10;
            let r = s[0] / 2.0;
            let profile: Vec<(f64, f64)> = (0..=RINGS)
                .map(|i| {
                    let a = std::f64::consts::PI * f64::from(i) / f64::from(RINGS);
                    (
                        if i == 0 || i == RINGS {
                            0.0
                        } else {
                            r * a.sin()
                        },
                        -r * a.cos(),
                    )
                })
                .collect();
            lathe(&profile, DISTRACTOR_SEGMENTS, &grey)
        }
    };
    m.colors = None;
    m
}

/// Gives `d` a procedural texture through a planar projection along a random direction
/// (seamless; faces along the direction get the texture stretched, as on a real print).
fn texture_distractor(rng: &mut impl Rng, d: &mut Distractor) {
    let axis = random_rotation(rng);
    let (a, b) = (axis.column(0).into_owned(), axis.column(1).into_owned());
    let uvs = d
        .mesh
        .vertices_m
        .iter()
        .map(|v| {
            let p = Vector3::from(*v);
            [
                (a.dot(&p) * DISTRACTOR_TILES_PER_M) as f32,
                (b.dot(&p) * DISTRACTOR_TILES_PER_M) as f32,
            ]
        })
        .collect();
    d.mesh.uvs = Some(uvs);
    d.texture = Some(texture::procedural(
        rng,
        DISTRACTOR_TEXTURE_PX,
        DISTRACTOR_TEXTURE_PX,
    ));
}

/// A far background of `width x height`: a procedural texture at
/// 1/[`BACKGROUND_DOWNSCALE`] of the size, scaled up bilinearly. The far background is out of
/// focus in a real camera anyway, and the noise octaves per pixel were a third of the cost of a
/// scene.
fn procedural_background(rng: &mut impl Rng, width: u32, height: u32) -> RgbImage {
    let small = texture::procedural(
        rng,
        width.div_ceil(BACKGROUND_DOWNSCALE).max(1),
        height.div_ceil(BACKGROUND_DOWNSCALE).max(1),
    );
    image::imageops::resize(&small, width, height, image::imageops::FilterType::Triangle)
}

/// The table: one textured square at world z = 0, facing up.
fn table_mesh() -> Mesh {
    let h = TABLE_SIDE_M / 2.0;
    Mesh {
        vertices_m: vec![[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]],
        uvs: Some(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
        faces: vec![[0, 1, 2], [0, 2, 3]],
        ..Mesh::default()
    }
}

/// Each object's stable resting poses when `cfg` places objects on them, else none (computed
/// once per dataset: a hull per mesh).
pub fn resting_poses_of(objects: &[SynthObject], cfg: &SynthConfig) -> Vec<Vec<RestingPose>> {
    objects
        .iter()
        .map(|o| match cfg.placement {
            Placement::Resting => resting_poses(&o.mesh.vertices_m, &o.mesh.faces),
            Placement::Table | Placement::FreeFloating => Vec::new(),
        })
        .collect()
}

/// Samples the fixed part of a scene. `resting` is [`resting_poses_of`] the objects (or empty:
/// box faces).
pub fn sample_scene(
    rng: &mut impl Rng,
    objects: &[SynthObject],
    resting: &[Vec<RestingPose>],
    cfg: &SynthConfig,
) -> Scene {
    let (lo, hi) = cfg.objects_per_frame;
    let count = rng.random_range(lo.min(hi)..=hi.max(lo));
    // Without replacement while the set lasts, then repeated instances.
    let mut order: Vec<usize> = (0..objects.len()).collect();
    order.shuffle(rng);
    let chosen: Vec<usize> = (0..count)
        .map(|i| {
            if i < order.len() {
                order[i]
            } else {
                rng.random_range(0..objects.len().max(1))
            }
        })
        .filter(|&i| i < objects.len())
        .collect();
    let meshes: Vec<(&Mesh, &[RestingPose])> = chosen
        .iter()
        .map(|&i| {
            (
                &objects[i].mesh,
                resting.get(i).map_or(&[][..], Vec::as_slice),
            )
        })
        .collect();
    let mut taken = Vec::new();
    let poses = place_all(rng, &meshes, cfg.scene_radius_m, cfg.placement, &mut taken);
    let placed: Vec<Placed> = chosen
        .iter()
        .zip(poses)
        .filter_map(|(&index, p)| {
            p.map(|world_from_model| Placed {
                index,
                world_from_model,
            })
        })
        .collect();

    let (dlo, dhi) = cfg.distractors;
    let n_d = rng.random_range(dlo.min(dhi)..=dhi.max(dlo));
    let d_meshes: Vec<Mesh> = (0..n_d).map(|_| distractor_mesh(rng)).collect();
    let d_resting: Vec<Vec<RestingPose>> = d_meshes
        .iter()
        .map(|m| match cfg.placement {
            Placement::Resting => resting_poses(&m.vertices_m, &m.faces),
            Placement::Table | Placement::FreeFloating => Vec::new(),
        })
        .collect();
    let d_refs: Vec<(&Mesh, &[RestingPose])> = d_meshes
        .iter()
        .zip(&d_resting)
        .map(|(m, r)| (m, r.as_slice()))
        .collect();
    let d_poses = place_all(
        rng,
        &d_refs,
        cfg.scene_radius_m * 1.3,
        cfg.placement,
        &mut taken,
    );
    let distractors: Vec<Distractor> = d_meshes
        .into_iter()
        .zip(d_poses)
        .filter_map(|(mesh, p)| {
            p.map(|world_from_model| Distractor {
                mesh,
                color: random_color(rng, 10, 245),
                texture: None,
                world_from_model,
            })
        })
        .collect();
    let (table_texture, background) = if cfg.procedural_background {
        (
            texture::procedural(rng, PROCEDURAL_TABLE_PX, PROCEDURAL_TABLE_PX),
            procedural_background(rng, cfg.width, cfg.height),
        )
    } else {
        (
            texture::table_texture(rng),
            texture::background(rng, cfg.width, cfg.height),
        )
    };
    // Drawn last, and only when asked, so the plain configuration's draws stay as they were.
    let surfaces = placed.len() + distractors.len() + 1;
    let specular = match &cfg.specular {
        Some(sp) => (0..surfaces).map(|_| sample_specular(rng, sp)).collect(),
        None => Vec::new(),
    };
    let mut distractors = distractors;
    if cfg.procedural_background {
        for d in &mut distractors {
            if rng.random::<f64>() < DISTRACTOR_TEXTURE_PROBABILITY {
                texture_distractor(rng, d);
            }
        }
    }
    Scene {
        objects: placed,
        distractors,
        table: table_mesh(),
        table_texture,
        background,
        centre: [0.0, 0.0, 0.03],
        specular,
    }
}

/// World -> camera for a camera at `eye` looking at `target`, world z up, rolled by `roll`
/// radians about its optical axis (OpenCV axes: x right, y down, z forward).
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>, roll: f64) -> Pose {
    let z = (target - eye).normalize();
    let up = Vector3::new(0.0, 0.0, 1.0);
    let x_raw = z.cross(&up);
    let x = if x_raw.norm() < 1e-9 {
        Vector3::new(1.0, 0.0, 0.0)
    } else {
        x_raw.normalize()
    };
    let y = z.cross(&x);
    let r_cw = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let r = axis_angle([0.0, 0.0, 1.0], roll) * r_cw;
    Pose::new(r, -(r * eye))
}

/// Samples one frame's viewpoint, intrinsics, lights and colour gain.
pub fn sample_view(rng: &mut impl Rng, scene: &Scene, cfg: &SynthConfig) -> View {
    let el = uniform(rng, cfg.elevation_deg).to_radians();
    let az = rng.random_range(0.0..std::f64::consts::TAU);
    let dist = uniform(rng, cfg.distance_m);
    let roll = uniform(rng, (-cfg.max_roll_deg, cfg.max_roll_deg)).to_radians();
    let target = Vector3::from(scene.centre);
    let eye = target + dist * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let camera_from_world = look_at(eye, target, roll);
    // Light from a random direction of the upper hemisphere, in world, then camera frame.
    let l_el = rng.random_range(0.3..1.5f64);
    let l_az = rng.random_range(0.0..std::f64::consts::TAU);
    let l_world = Vector3::new(l_el.cos() * l_az.cos(), l_el.cos() * l_az.sin(), l_el.sin());
    let l_cam = camera_from_world.r * l_world;
    let g = cfg.color_gain;
    let plain_light = Light {
        direction_cam: [l_cam.x, l_cam.y, l_cam.z],
        ambient: rng.random_range(0.2..0.45),
        diffuse: rng.random_range(0.5..0.85),
    };
    let gain = [0; 3].map(|_| uniform(rng, (1.0 - g, 1.0 + g)) as f32);
    // The issue-13 draws come after the plain ones, and only when enabled, so the plain
    // configuration renders what it always did.
    let lighting = match &cfg.lights {
        Some(l) => sample_lighting(rng, l, &camera_from_world, target),
        None => Lighting::from(&plain_light),
    };
    let intrinsics = match &cfg.intrinsics_jitter {
        Some(j) => jitter_intrinsics(rng, &cfg.intrinsics, j),
        None => cfg.intrinsics,
    };
    View {
        camera_from_world,
        intrinsics,
        lighting,
        gain,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis_and_world_up_up() {
        let eye = Vector3::new(0.5, 0.2, 0.6);
        let target = Vector3::new(0.0, 0.0, 0.03);
        let p = look_at(eye, target, 0.0);
        let t = p.transform(&[target.x, target.y, target.z]);
        assert!(t[0].abs() < 1e-12 && t[1].abs() < 1e-12 && t[2] > 0.0);
        // A point above the target appears higher in the image (smaller y).
        let above = p.transform(&[target.x, target.y, target.z + 0.1]);
        assert!(above[1] < 0.0);
        assert!((p.r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn face_down_rotations_put_that_face_at_the_bottom() {
        let axes: [Vec3; 6] = [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
        ];
        for (f, a) in axes.iter().enumerate() {
            let d = face_down(f) * Vector3::from(*a);
            assert!(
                (d - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12,
                "face {f}"
            );
        }
    }

    #[test]
    fn resting_placement_puts_each_object_on_a_stable_facet_of_its_hull() {
        use rand::SeedableRng;
        let objects = super::super::builtin_synth_objects();
        let cfg = SynthConfig::default();
        assert_eq!(cfg.placement, Placement::Resting);
        let resting = resting_poses_of(&objects, &cfg);
        assert!(
            resting.iter().all(|r| !r.is_empty()),
            "every built-in object has poses"
        );
        let mut upright = 0;
        let mut placed = 0;
        for seed in 0..40u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let scene = sample_scene(&mut rng, &objects, &resting, &cfg);
            for p in &scene.objects {
                let mesh = &objects[p.index].mesh;
                let world: Vec<Vector3<f64>> = mesh
                    .vertices_m
                    .iter()
                    .map(|v| Vector3::from(p.world_from_model.transform(v)))
                    .collect();
                let lowest = world.iter().map(|v| v.z).fold(f64::INFINITY, f64::min);
                assert!(
                    lowest.abs() < 1e-9,
                    "object {} floats or sinks: {lowest}",
                    p.index
                );
                // The model direction now pointing down is one of the object's stable poses.
                let down_model = p.world_from_model.r.transpose() * -Vector3::z();
                let pose = resting[p.index]
                    .iter()
                    .find(|r| Vector3::from(r.down).dot(&down_model) > 1.0 - 1e-9)
                    .unwrap_or_else(|| panic!("object {} rests on no stable facet", p.index));
                // ...with its centre of mass at that pose's height above the table.
                assert!(pose.com_height_m > 0.0);
                placed += 1;
                if down_model.z < -0.98 {
                    upright += 1;
                }
            }
        }
        // Half of the objects take their natural pose (model -z down), plus the draws that
        // land on it: well over a third stand upright, and not all of them.
        let share = f64::from(upright) / f64::from(placed);
        assert!(
            placed > 100 && share > 0.4 && share < 0.9,
            "{upright}/{placed}"
        );
    }

    #[test]
    fn most_distractors_are_textured_only_with_procedural_backgrounds() {
        use rand::SeedableRng;
        let objects = super::super::builtin_synth_objects();
        let count = |cfg: &SynthConfig| {
            let resting = resting_poses_of(&objects, cfg);
            let (mut textured, mut all) = (0, 0);
            for seed in 0..20u64 {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let scene = sample_scene(&mut rng, &objects, &resting, cfg);
                for d in &scene.distractors {
                    all += 1;
                    if let Some(t) = &d.texture {
                        textured += 1;
                        let uvs = d.mesh.uvs.as_ref().expect("a textured distractor has UVs");
                        assert_eq!(uvs.len(), d.mesh.vertices_m.len());
                        assert!(uvs.iter().flatten().all(|c| c.is_finite()));
                        assert_eq!(
                            t.dimensions(),
                            (DISTRACTOR_TEXTURE_PX, DISTRACTOR_TEXTURE_PX)
                        );
                    }
                }
            }
            (textured, all)
        };
        let cfg = SynthConfig {
            distractors: (3, 3),
            ..SynthConfig::default()
        };
        let (textured, all) = count(&cfg);
        assert!(
            all > 30 && textured * 2 > all && textured < all,
            "{textured}/{all}"
        );
        let plain = SynthConfig {
            distractors: (3, 3),
            ..SynthConfig::plain()
        };
        assert_eq!(count(&plain).0, 0);
    }
}
