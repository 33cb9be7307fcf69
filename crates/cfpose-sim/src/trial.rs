//! One grasp trial (issue 14): drop the object at a placement (with optional clutter around
//! it) and let it settle (its true pose), render the camera's RGB-D frame through the sensor
//! model, ask the [`Perception`] for a pose, choose a grasp under that estimate, and run the
//! gripper on the object where it really is. Deterministic for a seed: the same inputs give
//! the same record, bit for bit (timings aside).

use std::time::Instant;

use cfpose_data::RgbdFrame;
use cfpose_data::masks::InstanceMask;
use cfpose_data::mesh::Mesh;
use cfpose_data::render::{Camera, Light, RenderObject, RenderOptions, Shading, render};
use cfpose_data::synth::realism::{YCBV_INTRINSICS, YCBV_SIZE};
use cfpose_data::synth::sensor::{GaussTable, SensorConfig, degrade_rgb, sensor_depth};
use cfpose_geom::metrics::{AdiDirection, add, adi};
use cfpose_geom::pose::{axis_angle, quaternion_to_matrix, re};
use cfpose_geom::{Intrinsics, ModelPoints, Pose, Vec3};
use image::RgbImage;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::SharedShape;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::grasp::{
    ChosenGrasp, DEFAULT_MAX_TILT_RAD, GraspSet, Obstacle, PlannerConfig, choose_grasp_among,
    plan_grasps,
};
use crate::physics::{
    CollisionShape, ExecutionOutcome, FailureReason, PhysicsConfig, SettleOutcome, SimWorld,
    TABLE_HALF_EXTENTS_M, collision_shape,
};

/// Model points used for ADD / ADD-S (an even subsample of the vertices).
pub const ERROR_MODEL_POINTS: usize = 1000;
/// Depth is quantised in units of this many millimetres (YCB-Video's 0.1 mm).
pub const DEPTH_SCALE_MM: f64 = 0.1;
/// Instance id of the target object in a rendered frame (the table is the next one).
pub const TARGET_INSTANCE: u16 = 1;
const TABLE_INSTANCE: u16 = 2;
const HAND_INSTANCE: u16 = 3;
/// Clutter object `k` is instance `CLUTTER_INSTANCE + k` in a rendered frame.
const CLUTTER_INSTANCE: u16 = 10;
const TABLE_COLOR: [u8; 3] = [150, 120, 90];
const HAND_COLOR: [u8; 3] = [60, 60, 70];

/// An object ready for trials: its render mesh, collision shape, model points and grasps.
pub struct SimObject {
    pub obj_id: u32,
    pub name: String,
    /// Metres, model frame (renders; its vertices also place the drop).
    pub mesh: Mesh,
    pub texture: Option<RgbImage>,
    pub collision: CollisionShape,
    pub shape: SharedShape,
    pub model_points: ModelPoints,
    /// ADD-S instead of ADD is the object's error when it has symmetries.
    pub symmetric: bool,
    pub grasps: GraspSet,
    /// The object's real mass, kilograms (the dataset's, e.g. the YCB object set's published
    /// masses; [`SimObject::with_mass_kg`]); `None` takes the mass from
    /// [`PhysicsConfig::density_kg_m3`] times the collision volume.
    pub mass_kg: Option<f64>,
}

impl std::fmt::Debug for SimObject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimObject")
            .field("obj_id", &self.obj_id)
            .field("name", &self.name)
            .field("collision", &self.collision)
            .field("grasps", &self.grasps.grasps.len())
            .field("mass_kg", &self.mass_kg)
            .finish_non_exhaustive()
    }
}

impl SimObject {
    /// Builds the collision shape (`planner.collision`) and the model points of `mesh`, and
    /// plans its grasps unless `grasps` (stored ones, planned with `planner`) are given.
    pub fn new(
        obj_id: u32,
        name: &str,
        mesh: Mesh,
        texture: Option<RgbImage>,
        symmetric: bool,
        planner: &PlannerConfig,
        grasps: Option<GraspSet>,
    ) -> Result<Self> {
        let collision = planner.collision;
        let shape = collision_shape(&mesh, name, collision)?;
        let grasps = match grasps {
            Some(g) => g,
            None => plan_grasps(&mesh, obj_id, name, shape.as_ref(), planner)?,
        };
        let stride = mesh.vertices_m.len().div_ceil(ERROR_MODEL_POINTS).max(1);
        let points: Vec<Vec3> = mesh.vertices_m.iter().step_by(stride).copied().collect();
        let model_points = ModelPoints::new(points, None).map_err(|e| SimError::Mesh {
            name: name.to_string(),
            field: "vertices",
            reason: e.to_string(),
        })?;
        Ok(Self {
            obj_id,
            name: name.to_string(),
            mesh,
            texture,
            collision,
            shape,
            model_points,
            symmetric,
            grasps,
            mass_kg: None,
        })
    }

    /// The volume of the collision shape, cubic metres (a decomposition's parts summed).
    pub fn volume_m3(&self) -> f64 {
        f64::from(self.shape.mass_properties(1.0).mass())
    }

    /// The object with its real mass, kilograms, instead of the density's (the physics then
    /// uses the density that gives this mass over the collision volume).
    pub fn with_mass_kg(mut self, mass_kg: f64) -> Result<Self> {
        if !(mass_kg.is_finite() && mass_kg > 0.0) {
            return Err(SimError::Mesh {
                name: self.name,
                field: "mass_kg",
                reason: format!("{mass_kg} is not a positive mass"),
            });
        }
        let volume = self.volume_m3();
        if !(volume.is_finite() && volume > 0.0) {
            return Err(SimError::Mesh {
                name: self.name,
                field: "mass_kg",
                reason: format!("the collision shape has no volume ({volume} m^3) to hold a mass"),
            });
        }
        self.mass_kg = Some(mass_kg);
        Ok(self)
    }

    /// `physics` with this object's density: the one that gives its real mass when it has one.
    pub fn physics(&self, physics: &PhysicsConfig) -> PhysicsConfig {
        let mut p = *physics;
        if let Some(m) = self.mass_kg {
            p.density_kg_m3 = m / self.volume_m3();
        }
        p
    }

    fn shading(&self) -> Shading<'_> {
        match (&self.texture, &self.mesh.uvs, &self.mesh.colors) {
            (Some(t), Some(_), _) => Shading::Texture(t),
            (_, _, Some(_)) => Shading::VertexColors,
            _ => Shading::Flat(cfpose_data::render::DEFAULT_ALBEDO),
        }
    }
}

/// Where and how an object is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    pub location_index: usize,
    pub orientation_index: usize,
    /// Table position, metres.
    pub xy_m: [f64; 2],
    /// Orientation before the drop, (w, x, y, z).
    pub orientation_wxyz: [f64; 4],
}

/// A uniformly random unit quaternion (Shoemake), (w, x, y, z).
pub fn random_quaternion(rng: &mut impl Rng) -> [f64; 4] {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    [
        b * (tau * u3).cos(),
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
    ]
}

fn placement_rng(seed: u64, obj_id: u32, stream: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(cfpose_data::seed::mix(&[seed, u64::from(obj_id), stream]))
}

/// The paper's protocol: `locations` random table positions times `orientations` random
/// orientations (each drawn once per object), every pairing once, location-major.
pub fn protocol_placements(
    locations: usize,
    orientations: usize,
    region_half_m: f64,
    seed: u64,
    obj_id: u32,
) -> Vec<Placement> {
    let mut rng_l = placement_rng(seed, obj_id, 1);
    let xy: Vec<[f64; 2]> = (0..locations)
        .map(|_| {
            [
                rng_l.random_range(-region_half_m..=region_half_m),
                rng_l.random_range(-region_half_m..=region_half_m),
            ]
        })
        .collect();
    let mut rng_o = placement_rng(seed, obj_id, 2);
    let q: Vec<[f64; 4]> = (0..orientations)
        .map(|_| random_quaternion(&mut rng_o))
        .collect();
    let mut out = Vec::with_capacity(locations * orientations);
    for (li, p) in xy.iter().enumerate() {
        for (oi, o) in q.iter().enumerate() {
            out.push(Placement {
                location_index: li,
                orientation_index: oi,
                xy_m: *p,
                orientation_wxyz: *o,
            });
        }
    }
    out
}

/// `n` independent random placements (location and orientation each drawn per trial).
pub fn random_placements(n: usize, region_half_m: f64, seed: u64, obj_id: u32) -> Vec<Placement> {
    let mut rng = placement_rng(seed, obj_id, 3);
    (0..n)
        .map(|i| Placement {
            location_index: i,
            orientation_index: i,
            xy_m: [
                rng.random_range(-region_half_m..=region_half_m),
                rng.random_range(-region_half_m..=region_half_m),
            ],
            orientation_wxyz: random_quaternion(&mut rng),
        })
        .collect()
}

/// The camera looking at the table: a pinhole at `eye_m` aimed at `target_m` (world).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraRig {
    pub eye_m: Vec3,
    pub target_m: Vec3,
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
}

impl Default for CameraRig {
    /// The YCB-Video camera 95 cm from a point 5 cm above the table centre, 50 degrees
    /// down (the drop region and the lifted object stay in view).
    fn default() -> Self {
        Self {
            eye_m: [0.0, -0.6, 0.78],
            target_m: [0.0, 0.0, 0.05],
            intrinsics: YCBV_INTRINSICS,
            width: YCBV_SIZE.0,
            height: YCBV_SIZE.1,
        }
    }
}

impl CameraRig {
    /// Camera -> world (OpenCV camera: x right, y down, z forward).
    pub fn world_t_cam(&self) -> Pose {
        let eye = Vector3::from(self.eye_m);
        let z = (Vector3::from(self.target_m) - eye).normalize();
        let x = z
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::x);
        let y = z.cross(&x);
        Pose::new(Matrix3::from_columns(&[x, y, z]), eye)
    }

    pub fn camera(&self) -> Camera {
        Camera {
            intrinsics: self.intrinsics,
            width: self.width,
            height: self.height,
        }
    }
}

/// What the perception sees at a trial.
#[derive(Debug)]
pub struct Observation<'a> {
    pub obj_id: u32,
    /// The rendered RGB-D frame, when [`Perception::needs_frame`].
    pub frame: Option<&'a RgbdFrame>,
    pub intrinsics: &'a Intrinsics,
    /// The object's visible pixels (ground-truth mask), with the frame.
    pub gt_mask: Option<&'a InstanceMask>,
    /// The true pose, model -> camera (for the ground-truth and injected-error rows only).
    pub cam_t_obj_true: Pose,
    /// A per-trial seed for any random choice.
    pub seed: u64,
}

/// Where the pose comes from: a trained estimator (the CLI plugs `cfpose_net::Estimator` in),
/// the ground truth, or the ground truth with injected error.
pub trait Perception {
    /// Row name in reports.
    fn name(&self) -> String;
    /// False when the pose does not come from pixels (no rendering needed).
    fn needs_frame(&self) -> bool;
    /// The estimated pose, model -> camera; `None` when the object was not found.
    fn estimate(&self, obs: &Observation<'_>) -> Result<Option<Pose>>;
}

/// The true pose.
#[derive(Debug, Clone, Copy, Default)]
pub struct GroundTruth;

impl Perception for GroundTruth {
    fn name(&self) -> String {
        "gt".into()
    }
    fn needs_frame(&self) -> bool {
        false
    }
    fn estimate(&self, obs: &Observation<'_>) -> Result<Option<Pose>> {
        Ok(Some(obs.cam_t_obj_true))
    }
}

/// The true pose moved by exactly `translation_m` in a random direction (camera frame) and
/// turned by exactly `rotation_rad` about a random axis through the model origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectedError {
    pub translation_m: f64,
    pub rotation_rad: f64,
}

fn random_unit(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

impl InjectedError {
    /// `pose` with this error, the directions drawn from `seed`.
    pub fn apply(&self, pose: &Pose, seed: u64) -> Pose {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dir = random_unit(&mut rng);
        let axis = random_unit(&mut rng);
        let r = pose.r * axis_angle([axis.x, axis.y, axis.z], self.rotation_rad);
        Pose::new(r, pose.t + dir * self.translation_m)
    }
}

impl Perception for InjectedError {
    fn name(&self) -> String {
        format!(
            "gt+{:.1}cm/{:.1}deg",
            self.translation_m * 100.0,
            self.rotation_rad.to_degrees()
        )
    }
    fn needs_frame(&self) -> bool {
        false
    }
    fn estimate(&self, obs: &Observation<'_>) -> Result<Option<Pose>> {
        Ok(Some(self.apply(&obs.cam_t_obj_true, obs.seed)))
    }
}

/// Trial settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialConfig {
    pub physics: PhysicsConfig,
    pub camera: CameraRig,
    pub sensor: SensorConfig,
    /// Largest lean of the approach from straight down.
    pub max_tilt_rad: f64,
    /// Drop locations are uniform in a square of this half-size around the table centre.
    pub region_half_m: f64,
    /// Render the frame even when the perception does not need it (picture strips).
    pub always_render: bool,
    /// Other objects dropped around the target.
    #[serde(default)]
    pub clutter: ClutterConfig,
}

/// Clutter (issue 14, "one target object plus optional clutter"): `count` other objects of
/// the set dropped around the target, each clear of the target and of each other by a gap
/// drawn between `gap_min_m` and `gap_max_m` (between bounding spheres about the model
/// origins), settled with it. They occlude it in the frame, the planner keeps the hand clear
/// of them (the robot's planning scene knows where they are), and the hand running into one
/// fails the trial as collided.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClutterConfig {
    pub count: usize,
    pub gap_min_m: f64,
    pub gap_max_m: f64,
}

impl Default for ClutterConfig {
    fn default() -> Self {
        Self {
            count: 0,
            gap_min_m: 0.005,
            gap_max_m: 0.05,
        }
    }
}

/// Placement tries per clutter object before it is left out.
const CLUTTER_TRIES: usize = 30;

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            physics: PhysicsConfig::default(),
            camera: CameraRig::default(),
            sensor: SensorConfig::plain(),
            max_tilt_rad: DEFAULT_MAX_TILT_RAD,
            region_half_m: 0.12,
            always_render: false,
            clutter: ClutterConfig::default(),
        }
    }
}

/// Seconds of each stage of a trial (wall clock on one thread).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    pub settle_s: f64,
    pub render_s: f64,
    pub estimate_s: f64,
    pub plan_s: f64,
    pub execute_s: f64,
}

impl StageTimes {
    pub fn total_s(&self) -> f64 {
        self.settle_s + self.render_s + self.estimate_s + self.plan_s + self.execute_s
    }
}

/// Everything about one trial, as the JSON report writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub obj_id: u32,
    pub name: String,
    pub perception: String,
    pub trial: usize,
    pub seed: u64,
    pub placement: Placement,
    pub settle: SettleOutcome,
    pub mass_kg: f64,
    /// Model -> world: where the object rests, and where the perception put it.
    pub world_t_obj_true: Pose,
    pub world_t_obj_est: Option<Pose>,
    /// ADD and ADD-S of the estimate, metres; translation and rotation errors.
    pub add_m: Option<f64>,
    pub adds_m: Option<f64>,
    pub te_m: Option<f64>,
    pub re_rad: Option<f64>,
    pub grasp: Option<ChosenGrasp>,
    pub execution: Option<ExecutionOutcome>,
    /// The clutter around the target, where it rested.
    #[serde(default)]
    pub clutter: Vec<ClutterRecord>,
    pub success: bool,
    pub failure: Option<FailureReason>,
    pub timings: StageTimes,
}

impl TrialRecord {
    /// The error of the object's row: ADD-S for symmetric objects, ADD otherwise.
    pub fn pose_error_m(&self, symmetric: bool) -> Option<f64> {
        if symmetric { self.adds_m } else { self.add_m }
    }
}

/// A clutter object of a trial: which, and where it rested (model -> world).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClutterRecord {
    pub obj_id: u32,
    pub name: String,
    pub world_t_obj: Pose,
}

/// A record and, when it was rendered, the frame the perception saw.
#[derive(Debug, Clone)]
pub struct TrialOutput {
    pub record: TrialRecord,
    pub frame: Option<RgbdFrame>,
}

/// The per-trial seed.
pub fn trial_seed(seed: u64, obj_id: u32, trial: usize) -> u64 {
    cfpose_data::seed::mix(&[seed, u64::from(obj_id), trial as u64])
}

fn table_mesh() -> Mesh {
    let [hx, hy, _] = TABLE_HALF_EXTENTS_M;
    Mesh {
        vertices_m: vec![
            [-hx, -hy, 0.0],
            [hx, -hy, 0.0],
            [hx, hy, 0.0],
            [-hx, hy, 0.0],
        ],
        // Both windings, so the top shows whichever way the renderer culls.
        faces: vec![[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]],
        ..Mesh::default()
    }
}

/// A closed box mesh of half extents `h` centred at the origin.
pub fn box_mesh(h: Vec3) -> Mesh {
    let mut vertices_m = Vec::with_capacity(8);
    for i in 0..8 {
        let s = |bit: usize| if i >> bit & 1 == 1 { 1.0 } else { -1.0 };
        vertices_m.push([s(0) * h[0], s(1) * h[1], s(2) * h[2]]);
    }
    // Each face twice (both windings): cheap, and it cannot be culled away.
    let quads = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    let mut faces = Vec::new();
    for [a, b, c, d] in quads {
        faces.extend([[a, b, c], [a, c, d], [a, c, b], [a, d, c]]);
    }
    Mesh {
        vertices_m,
        faces,
        ..Mesh::default()
    }
}

/// A box to draw into a frame: mesh (model frame) and model -> world.
#[derive(Debug, Clone)]
pub struct ExtraBox {
    pub mesh: Mesh,
    pub world_t_box: Pose,
}

/// Renders the table, the object at `world_t_obj`, the `clutter` objects at their poses and
/// `extra` boxes (the hand), then applies the sensor model (`sensor`, with `seed`) to depth
/// and colour. Returns the frame and the object's visible mask.
pub fn render_scene(
    obj: &SimObject,
    world_t_obj: &Pose,
    clutter: &[(&SimObject, Pose)],
    rig: &CameraRig,
    sensor: Option<&SensorConfig>,
    extra: &[ExtraBox],
    seed: u64,
) -> Result<(RgbdFrame, InstanceMask)> {
    let cam_t_world = rig.world_t_cam().inverse();
    let table = table_mesh();
    let mut objects = vec![
        RenderObject {
            mesh: &obj.mesh,
            pose: cam_t_world.compose(world_t_obj),
            shading: obj.shading(),
            instance_id: TARGET_INSTANCE,
        },
        RenderObject {
            mesh: &table,
            pose: cam_t_world,
            shading: Shading::Flat(TABLE_COLOR),
            instance_id: TABLE_INSTANCE,
        },
    ];
    for (k, (c, world_t_c)) in clutter.iter().enumerate() {
        objects.push(RenderObject {
            mesh: &c.mesh,
            pose: cam_t_world.compose(world_t_c),
            shading: c.shading(),
            instance_id: CLUTTER_INSTANCE.saturating_add(k as u16),
        });
    }
    for b in extra {
        objects.push(RenderObject {
            mesh: &b.mesh,
            pose: cam_t_world.compose(&b.world_t_box),
            shading: Shading::Flat(HAND_COLOR),
            instance_id: HAND_INSTANCE,
        });
    }
    let camera = rig.camera();
    let light = Light {
        direction_cam: [0.3, -1.0, -1.0],
        ..Light::default()
    };
    let out = render(&camera, &objects, &light, &RenderOptions::default());
    let mask = InstanceMask::new(
        obj.obj_id,
        out.width,
        out.height,
        out.mask_of(TARGET_INSTANCE),
    )?;
    let mut rgb = out
        .rgb
        .clone()
        .unwrap_or_else(|| RgbImage::new(out.width, out.height));
    let depth_m = match sensor {
        Some(cfg) => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let gauss = GaussTable::new();
            let raw = sensor_depth(&out.depth_m, &camera, DEPTH_SCALE_MM, cfg, &gauss, &mut rng);
            degrade_rgb(
                &mut rgb,
                cfg.rgb_noise_sigma,
                cfg.rgb_blur_passes,
                &gauss,
                &mut rng,
            );
            let scale = (DEPTH_SCALE_MM / cfpose_data::MM_PER_M) as f32;
            raw.iter().map(|&r| f32::from(r) * scale).collect()
        }
        None => out.depth_m.clone(),
    };
    Ok((RgbdFrame::new(rgb, depth_m)?, mask))
}

/// The hand's boxes at the end of an execution, for drawing.
pub fn hand_boxes(obj: &SimObject, exec: &ExecutionOutcome) -> Vec<ExtraBox> {
    let g = &obj.grasps.planner.gripper;
    g.boxes(exec.final_half_opening_m)
        .iter()
        .map(|b| ExtraBox {
            mesh: box_mesh(b.half_extents_m),
            world_t_box: exec
                .final_world_t_gripper
                .compose(&Pose::new(Matrix3::identity(), Vector3::from(b.centre_m))),
        })
        .collect()
}

/// Where the object starts: rotated by the placement, its lowest vertex `drop_height_m` above
/// the table.
pub fn drop_pose(obj: &SimObject, placement: &Placement, drop_height_m: f64) -> Result<Pose> {
    let r = quaternion_to_matrix(placement.orientation_wxyz).map_err(|e| SimError::Config {
        field: "placement.orientation_wxyz",
        reason: e.to_string(),
    })?;
    let low = obj
        .mesh
        .vertices_m
        .iter()
        .map(|p| (r * Vector3::from(*p)).z)
        .fold(f64::INFINITY, f64::min);
    Ok(Pose::new(
        r,
        Vector3::new(placement.xy_m[0], placement.xy_m[1], drop_height_m - low),
    ))
}

/// Largest distance of a vertex from the model origin, metres.
fn bounding_radius_m(obj: &SimObject) -> f64 {
    obj.mesh
        .vertices_m
        .iter()
        .map(|v| Vector3::from(*v).norm())
        .fold(0.0, f64::max)
}

/// Where the clutter of a trial starts: `cfg.count` objects of `pool` other than `target`
/// (drawn with replacement), each at a random direction from the target's drop point and a
/// random orientation, clear of the target and of the clutter placed before it. Objects that
/// find no clear spot in [`CLUTTER_TRIES`] draws are left out. Deterministic for `seed`.
pub fn clutter_drops<'a>(
    target: &SimObject,
    placement: &Placement,
    pool: &'a [SimObject],
    cfg: &ClutterConfig,
    drop_height_m: f64,
    seed: u64,
) -> Result<Vec<(&'a SimObject, Pose)>> {
    let others: Vec<&SimObject> = pool.iter().filter(|o| o.obj_id != target.obj_id).collect();
    let mut out: Vec<(&SimObject, Pose)> = Vec::new();
    if cfg.count == 0 || others.is_empty() {
        return Ok(out);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfpose_data::seed::mix(&[seed, 0xC1u64]));
    let r_target = bounding_radius_m(target);
    let mut placed: Vec<([f64; 2], f64)> = vec![(placement.xy_m, r_target)];
    for _ in 0..cfg.count {
        let c = others[rng.random_range(0..others.len())];
        let r = bounding_radius_m(c);
        for _ in 0..CLUTTER_TRIES {
            let angle = rng.random_range(0.0..std::f64::consts::TAU);
            let gap = rng.random_range(cfg.gap_min_m..=cfg.gap_max_m.max(cfg.gap_min_m));
            let d = r_target + r + gap;
            let xy = [
                placement.xy_m[0] + d * angle.cos(),
                placement.xy_m[1] + d * angle.sin(),
            ];
            let clear = placed
                .iter()
                .all(|(p, rp)| (p[0] - xy[0]).hypot(p[1] - xy[1]) >= rp + r + cfg.gap_min_m);
            if clear {
                let p = Placement {
                    xy_m: xy,
                    orientation_wxyz: random_quaternion(&mut rng),
                    ..*placement
                };
                out.push((c, drop_pose(c, &p, drop_height_m)?));
                placed.push((xy, r));
                break;
            }
        }
    }
    Ok(out)
}

/// One trial of `obj` at `placement` with `perception`, alone on the table.
pub fn run_trial(
    obj: &SimObject,
    placement: &Placement,
    trial: usize,
    seed: u64,
    cfg: &TrialConfig,
    perception: &dyn Perception,
) -> Result<TrialOutput> {
    run_trial_among(obj, &[], placement, trial, seed, cfg, perception)
}

/// One trial of `obj` at `placement` with `perception`, with `cfg.clutter` objects of
/// `pool` around it (none when the pool holds no other object).
pub fn run_trial_among(
    obj: &SimObject,
    pool: &[SimObject],
    placement: &Placement,
    trial: usize,
    seed: u64,
    cfg: &TrialConfig,
    perception: &dyn Perception,
) -> Result<TrialOutput> {
    let mut times = StageTimes::default();
    let t = Instant::now();
    let start = drop_pose(obj, placement, cfg.physics.drop_height_m)?;
    let mut world = SimWorld::new(&obj.shape, &start, &obj.physics(&cfg.physics))?;
    let drops = clutter_drops(
        obj,
        placement,
        pool,
        &cfg.clutter,
        cfg.physics.drop_height_m,
        seed,
    )?;
    for (c, pose) in &drops {
        world.add_clutter(&c.shape, pose, c.physics(&cfg.physics).density_kg_m3);
    }
    let settle = world.settle();
    let world_t_obj_true = world.object_pose();
    let clutter: Vec<(&SimObject, Pose)> = drops
        .iter()
        .map(|(c, _)| *c)
        .zip(world.clutter_poses())
        .collect();
    times.settle_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let world_t_cam = cfg.camera.world_t_cam();
    let cam_t_obj_true = world_t_cam.inverse().compose(&world_t_obj_true);
    let rendered = if perception.needs_frame() || cfg.always_render {
        Some(render_scene(
            obj,
            &world_t_obj_true,
            &clutter,
            &cfg.camera,
            Some(&cfg.sensor),
            &[],
            seed,
        )?)
    } else {
        None
    };
    times.render_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let obs = Observation {
        obj_id: obj.obj_id,
        frame: rendered.as_ref().map(|r| &r.0),
        intrinsics: &cfg.camera.intrinsics,
        gt_mask: rendered.as_ref().map(|r| &r.1),
        cam_t_obj_true,
        seed,
    };
    let est = perception.estimate(&obs)?;
    times.estimate_s = t.elapsed().as_secs_f64();
    let world_t_obj_est = est.map(|p| world_t_cam.compose(&p));
    let (add_m, adds_m, te_m, re_rad) = match &world_t_obj_est {
        Some(e) => (
            Some(add(e, &world_t_obj_true, obj.model_points.points())),
            Some(adi(
                e,
                &world_t_obj_true,
                &obj.model_points,
                AdiDirection::GtToEst,
            )),
            Some((e.t - world_t_obj_true.t).norm()),
            Some(re(&e.r, &world_t_obj_true.r)),
        ),
        None => (None, None, None, None),
    };

    let t = Instant::now();
    let obstacles: Vec<Obstacle> = clutter
        .iter()
        .map(|(c, pose)| Obstacle {
            shape: c.shape.clone(),
            world_t_shape: *pose,
        })
        .collect();
    let grasp = world_t_obj_est.as_ref().and_then(|e| {
        choose_grasp_among(
            &obj.grasps,
            e,
            cfg.max_tilt_rad,
            &obstacles,
            cfg.physics.approach_distance_m,
        )
    });
    times.plan_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let execution = grasp
        .as_ref()
        .map(|g| world.execute(g, &obj.grasps.planner.gripper));
    times.execute_s = t.elapsed().as_secs_f64();
    let failure = match (&world_t_obj_est, &grasp, &execution) {
        (None, _, _) => Some(FailureReason::NotDetected),
        (Some(_), None, _) => Some(FailureReason::NoReachableGrasp),
        (_, _, Some(e)) => e.failure,
        (_, Some(_), None) => Some(FailureReason::Missed),
    };
    let record = TrialRecord {
        obj_id: obj.obj_id,
        name: obj.name.clone(),
        perception: perception.name(),
        trial,
        seed,
        placement: *placement,
        settle,
        mass_kg: world.object_mass_kg(),
        world_t_obj_true,
        world_t_obj_est,
        add_m,
        adds_m,
        te_m,
        re_rad,
        grasp,
        clutter: clutter
            .iter()
            .map(|(c, pose)| ClutterRecord {
                obj_id: c.obj_id,
                name: c.name.clone(),
                world_t_obj: *pose,
            })
            .collect(),
        success: execution.as_ref().is_some_and(|e| e.success),
        execution,
        failure,
        timings: times,
    };
    Ok(TrialOutput {
        record,
        frame: rendered.map(|r| r.0),
    })
}

/// Every placement of `obj` with `perception`; trial `i` uses [`trial_seed`]`(seed, obj, i)`.
pub fn run_trials(
    obj: &SimObject,
    placements: &[Placement],
    seed: u64,
    cfg: &TrialConfig,
    perception: &dyn Perception,
) -> Result<Vec<TrialOutput>> {
    run_trials_among(obj, &[], placements, seed, cfg, perception)
}

/// [`run_trials`] with clutter drawn from `pool` ([`run_trial_among`]).
pub fn run_trials_among(
    obj: &SimObject,
    pool: &[SimObject],
    placements: &[Placement],
    seed: u64,
    cfg: &TrialConfig,
    perception: &dyn Perception,
) -> Result<Vec<TrialOutput>> {
    placements
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let seed = trial_seed(seed, obj.obj_id, i);
            run_trial_among(obj, pool, p, i, seed, cfg, perception)
        })
        .collect()
}
