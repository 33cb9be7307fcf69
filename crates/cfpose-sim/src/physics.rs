//! The rapier3d world of a trial (issue 14, "Scene" and "Execution"): a fixed table whose top
//! is z = 0, the object as a dynamic body with a convex collision shape and a mass from a
//! density, optional clutter bodies around it, settling under gravity, and a two-finger
//! gripper (a kinematic palm, two pads on prismatic joints driven by force-limited motors)
//! that approaches, closes, lifts and holds.

use std::collections::HashMap;

use cfpose_data::mesh::Mesh;
use cfpose_geom::Pose;
use nalgebra::{Matrix3, Vector3};
use parry3d::math::Pose as PPose;
use parry3d::transformation::vhacd::VHACDParameters;
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, ImpulseJointHandle, JointAxis, MotorModel, PhysicsWorld,
    PrismaticJointBuilder, RigidBodyBuilder, RigidBodyHandle, SharedShape, Vector,
};
use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::grasp::{ChosenGrasp, GripperGeometry, pvec, to_parry};

/// Half extents of the table slab, metres (its top is z = 0).
pub const TABLE_HALF_EXTENTS_M: [f64; 3] = [0.6, 0.6, 0.05];
/// A contact point farther apart than this is not a touch, metres.
const TOUCH_DISTANCE_M: f64 = 0.002;
/// A contact pressing with less impulse per step than this is not a touch (newton-seconds).
const CONTACT_IMPULSE_N_S: f64 = 1e-6;
/// Consecutive quiet steps after which the object counts as at rest.
const SETTLE_QUIET_STEPS: usize = 15;

/// Most convex parts of a decomposition (V-HACD): enough for a banana's bend or a mug's
/// handle, few enough that a trial stays fast.
pub const MAX_CONVEX_PARTS: u32 = 16;
/// [`CollisionShape::Auto`] keeps the hull when the mesh fills at least this share of it.
pub const HULL_FILL_FOR_AUTO: f64 = 0.9;

/// How the object's mesh becomes a collision shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionShape {
    /// The hull when the mesh fills [`HULL_FILL_FOR_AUTO`] of it, else the decomposition.
    #[default]
    Auto,
    /// The convex hull of the vertices (fast; fills concavities such as a banana's bend).
    Hull,
    /// V-HACD convex decomposition into at most [`MAX_CONVEX_PARTS`] parts (closer to
    /// concave shapes; slower to build and to simulate).
    Decomposition,
}

impl std::str::FromStr for CollisionShape {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "hull" => Ok(Self::Hull),
            "decomposition" => Ok(Self::Decomposition),
            _ => Err(format!(
                "unknown collision shape {s:?}; expected auto, hull or decomposition"
            )),
        }
    }
}

/// Volume enclosed by a closed mesh (signed tetrahedra), cubic metres.
pub fn mesh_volume_m3(mesh: &Mesh) -> f64 {
    enclosed_volume_m3(&mesh.faces, |i| Vector3::from(mesh.vertices_m[i as usize]))
}

/// Volume enclosed by closed triangles `faces` over the vertices `vertex` gives (signed
/// tetrahedra), cubic metres.
fn enclosed_volume_m3(faces: &[[u32; 3]], vertex: impl Fn(u32) -> Vector3<f64>) -> f64 {
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(&vertex);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum::<f64>()
        .abs()
}

/// The object's collision shape, built once.
pub fn collision_shape(mesh: &Mesh, name: &str, kind: CollisionShape) -> Result<SharedShape> {
    let verts: Vec<Vector> = mesh.vertices_m.iter().map(|v| pvec(*v)).collect();
    let hull = || {
        SharedShape::convex_hull(&verts).ok_or_else(|| SimError::Mesh {
            name: name.to_string(),
            field: "vertices",
            reason: "no convex hull (flat or degenerate)".into(),
        })
    };
    match kind {
        CollisionShape::Hull => hull(),
        CollisionShape::Auto => {
            let h = hull()?;
            let hull_volume = f64::from(h.mass_properties(1.0).mass());
            let fill = mesh_volume_m3(mesh) / hull_volume.max(f64::MIN_POSITIVE);
            if mesh.faces.is_empty() || fill >= HULL_FILL_FOR_AUTO {
                Ok(h)
            } else {
                tracing::debug!(name, fill, "concave: convex decomposition");
                collision_shape(mesh, name, CollisionShape::Decomposition)
            }
        }
        CollisionShape::Decomposition => {
            if mesh.faces.is_empty() {
                return Err(SimError::Mesh {
                    name: name.to_string(),
                    field: "faces",
                    reason: "convex decomposition needs faces".into(),
                });
            }
            let params = VHACDParameters {
                max_convex_hulls: MAX_CONVEX_PARTS,
                ..VHACDParameters::default()
            };
            let parts = mesh_components(mesh);
            if parts.len() < 2 {
                return Ok(SharedShape::convex_decomposition_with_params(
                    &verts,
                    &mesh.faces,
                    &params,
                ));
            }
            // A union of separate closed parts (the built-in objects are made so: a clamp of
            // five overlapping boxes, a mug's body and handle): each convex part is its own
            // exact hull, and only the concave ones are decomposed. V-HACD of the whole union
            // voxelises it at 64 cells, which blurs the clamp's 10 mm lips.
            let mut shapes = Vec::new();
            for (part_verts, part_faces) in parts {
                let Some(h) = SharedShape::convex_hull(&part_verts) else {
                    continue; // a flat or degenerate piece holds no volume
                };
                let hull_volume = f64::from(h.mass_properties(1.0).mass());
                let volume = enclosed_volume_m3(&part_faces, |i| {
                    let v = part_verts[i as usize];
                    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
                });
                let fill = volume / hull_volume.max(f64::MIN_POSITIVE);
                if fill >= HULL_FILL_FOR_AUTO {
                    shapes.push((PPose::IDENTITY, h));
                } else {
                    let d = SharedShape::convex_decomposition_with_params(
                        &part_verts,
                        &part_faces,
                        &params,
                    );
                    match d.as_compound() {
                        Some(c) => shapes.extend(c.shapes().iter().cloned()),
                        None => shapes.push((PPose::IDENTITY, d)),
                    }
                }
            }
            if shapes.is_empty() {
                return Err(SimError::Mesh {
                    name: name.to_string(),
                    field: "faces",
                    reason: "no part of the mesh encloses a volume".into(),
                });
            }
            Ok(SharedShape::compound(shapes))
        }
    }
}

/// Vertices closer than this are one point when the mesh is split into its parts, metres
/// (meshes repeat a vertex per face or per texture seam).
const WELD_M: f64 = 1e-6;

/// One connected part of a mesh: its vertices and its faces indexing them.
pub type MeshPart = (Vec<Vector>, Vec<[u32; 3]>);

/// The connected parts of a mesh, faces joined through shared vertex positions (welded at
/// [`WELD_M`]), each with its own vertices and re-indexed faces, in first-face order.
pub fn mesh_components(mesh: &Mesh) -> Vec<MeshPart> {
    fn find(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    // One representative index per welded position.
    let mut weld = HashMap::new();
    let rep: Vec<usize> = mesh
        .vertices_m
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let key = v.map(|c| (c / WELD_M).round() as i64);
            *weld.entry(key).or_insert(i)
        })
        .collect();
    let mut parent: Vec<usize> = (0..mesh.vertices_m.len()).collect();
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| find(&mut parent, rep[i as usize]));
        parent[b] = a;
        let c = find(&mut parent, c);
        parent[c] = a;
    }
    let mut part_of_root = HashMap::new();
    let mut parts: Vec<MeshPart> = Vec::new();
    // Per part: mesh vertex index -> the part's own index.
    let mut local: Vec<HashMap<u32, u32>> = Vec::new();
    for f in &mesh.faces {
        let root = find(&mut parent, rep[f[0] as usize]);
        let k = *part_of_root.entry(root).or_insert_with(|| {
            parts.push(Default::default());
            local.push(HashMap::new());
            parts.len() - 1
        });
        let (verts, faces) = &mut parts[k];
        let tri = f.map(|i| {
            *local[k].entry(i).or_insert_with(|| {
                verts.push(pvec(mesh.vertices_m[i as usize]));
                (verts.len() - 1) as u32
            })
        });
        faces.push(tri);
    }
    parts
}

/// Physics and motion settings; SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhysicsConfig {
    pub dt_s: f64,
    pub solver_iterations: usize,
    /// Position-correction passes per solver iteration (rapier's default is 1). Measured on
    /// the four YCB objects with their real masses: at 100 N per pad a single pass let the
    /// pads sink 37-39 mm into the mustard bottle's decomposed parts and squeeze it out (10
    /// of 20 held; 18 of 20 at 40 N); with 2, 20 of 20 at both, for less CPU than 16 solver
    /// iterations, which also fixed it.
    #[serde(default = "default_stabilization_iterations")]
    pub stabilization_iterations: usize,
    pub gravity_m_s2: f64,
    /// Object density (mass = density x collision-shape volume).
    pub density_kg_m3: f64,
    /// Friction coefficients per material; rapier combines a pair by their average.
    pub friction_object: f64,
    pub friction_pad: f64,
    pub friction_table: f64,
    /// Most force each finger motor applies, newtons.
    pub grip_force_n: f64,
    /// Closing speed of each pad.
    pub close_speed_m_s: f64,
    /// Natural frequency of the contacts between moving bodies (pads and object), Hz. Rapier's
    /// default of 30 Hz is soft: measured on the four YCB objects, 40 N per pad sank a 50 g pad
    /// 17 mm (median) into the object and squeezed a third of the GT grasps out; at 240 Hz the
    /// deepest penetration over those trials is 2.8 mm.
    pub contact_hz: f64,
    pub pad_mass_kg: f64,
    /// Angular damping of the object, 1/s: the rolling resistance rapier lacks. It was added
    /// when a round handle lying on the table (the built-in screwdriver) still rolled at 2-5
    /// rad/s after the 4 s settle; that rolling came from rapier's contact clustering (off
    /// since, see [`SimWorld::new`]). Without clustering, 0 and 2/s give the same outcome on
    /// every built-in ground-truth trial, but the damping still helps the YCB bleach
    /// cleanser come to rest (12 of 20 drops at 2/s, 4 of 20 without).
    pub angular_damping_per_s: f64,
    /// The hand starts this far back along the approach.
    pub approach_distance_m: f64,
    pub approach_time_s: f64,
    pub close_time_s: f64,
    pub lift_m: f64,
    pub lift_time_s: f64,
    pub hold_time_s: f64,
    /// The drop: the object's lowest point starts this high above the table.
    pub drop_height_m: f64,
    /// Longest settle; at rest when slower than these for a few steps.
    pub settle_max_s: f64,
    pub settle_speed_m_s: f64,
    pub settle_angular_rad_s: f64,
    /// Success needs the object's lowest point this high above the table at the end of the
    /// hold (it may hang at an angle between the pads, but it is off the table).
    pub lift_clearance_m: f64,
    /// Stop when the hand runs into the object head-on on the way in (a pad landing on it; a
    /// real arm's collision detection): the trial fails as collided. When false, the hand goes on, and the
    /// approach counts as collided only when it moved the object more than
    /// `collide_displacement_m`.
    pub stop_on_approach_contact: bool,
    pub collide_displacement_m: f64,
}

fn default_stabilization_iterations() -> usize {
    2
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt_s: 1.0 / 120.0,
            solver_iterations: 8,
            stabilization_iterations: default_stabilization_iterations(),
            gravity_m_s2: 9.81,
            density_kg_m3: 500.0,
            friction_object: 0.6,
            friction_pad: 1.2,
            friction_table: 0.5,
            grip_force_n: 40.0,
            close_speed_m_s: 0.15,
            contact_hz: 240.0,
            pad_mass_kg: 0.05,
            angular_damping_per_s: 2.0,
            approach_distance_m: 0.1,
            approach_time_s: 0.5,
            close_time_s: 0.5,
            lift_m: 0.15,
            lift_time_s: 1.0,
            hold_time_s: 2.0,
            drop_height_m: 0.02,
            settle_max_s: 4.0,
            settle_speed_m_s: 0.005,
            settle_angular_rad_s: 0.05,
            lift_clearance_m: 0.01,
            stop_on_approach_contact: true,
            collide_displacement_m: 0.01,
        }
    }
}

impl PhysicsConfig {
    /// Checks the values a trial divides by or steps with.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("physics.dt_s", self.dt_s),
            ("physics.density_kg_m3", self.density_kg_m3),
            ("physics.grip_force_n", self.grip_force_n),
            ("physics.close_speed_m_s", self.close_speed_m_s),
            ("physics.contact_hz", self.contact_hz),
            ("physics.pad_mass_kg", self.pad_mass_kg),
            ("physics.lift_m", self.lift_m),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::Config {
                    field,
                    reason: format!("must be positive, got {v}"),
                });
            }
        }
        if !(self.angular_damping_per_s.is_finite() && self.angular_damping_per_s >= 0.0) {
            return Err(SimError::Config {
                field: "physics.angular_damping_per_s",
                reason: format!("must be zero or more, got {}", self.angular_damping_per_s),
            });
        }
        if self.stabilization_iterations == 0 {
            return Err(SimError::Config {
                field: "physics.stabilization_iterations",
                reason: "must be at least 1".into(),
            });
        }
        if self.solver_iterations == 0 {
            return Err(SimError::Config {
                field: "physics.solver_iterations",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }

    fn steps(&self, seconds: f64) -> usize {
        (seconds / self.dt_s).round().max(1.0) as usize
    }
}

/// Why a grasp failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// The perception returned no pose (no mask, no usable sample).
    NotDetected,
    /// No grasp reachable from above and clear of the table under the estimated pose.
    NoReachableGrasp,
    /// The approach struck the object and moved it before the fingers closed.
    Collided,
    /// The fingers closed without holding the object.
    Missed,
    /// The object was held, then slid out during the lift or the hold.
    Slipped,
}

impl FailureReason {
    /// The name written in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::NotDetected => "not_detected",
            Self::NoReachableGrasp => "no_reachable_grasp",
            Self::Collided => "collided",
            Self::Missed => "missed",
            Self::Slipped => "slipped",
        }
    }
}

/// What the gripper did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExecutionOutcome {
    pub success: bool,
    pub failure: Option<FailureReason>,
    /// Object height gained at the end of the hold, metres.
    pub lifted_m: f64,
    /// Object height gained at the end of the lift.
    pub lifted_after_lift_m: f64,
    /// The object's lowest point above the table at the end of the hold.
    pub clearance_m: f64,
    /// How far the object moved in the hand's frame from the end of the closing to the end
    /// of the hold (slip).
    pub slip_m: f64,
    /// Both pads touch the object at the end.
    pub between_fingers: bool,
    /// Object displacement caused by the approach.
    pub approach_displacement_m: f64,
    /// The hand ran into a clutter object on the way in (the trial then fails as collided).
    #[serde(default)]
    pub hit_clutter: bool,
    /// Lowest point any hand collider reached over the whole run (>= 0: never into the table).
    pub min_hand_z_m: f64,
    /// Mean normal force of the pads on the object over the hold, newtons (per pad; 0 when
    /// the object is not between them): what the motors' force limit gives.
    pub grip_force_n: f64,
    /// Deepest contact penetration of a pad into the object from the closing to the end.
    pub pad_penetration_m: f64,
    /// Object pose (model -> world) at the end, and the palm frame at the end.
    pub final_world_t_obj: Pose,
    pub final_world_t_gripper: Pose,
    /// Pad half-opening at the end.
    pub final_half_opening_m: f64,
    pub steps: usize,
}

/// What settling did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SettleOutcome {
    pub steps: usize,
    /// False when the object was still moving after `settle_max_s`.
    pub at_rest: bool,
    /// The target's linear and angular speed at the end of settling (m/s, rad/s): how far
    /// from rest a trial that is not `at_rest` started.
    #[serde(default)]
    pub final_speed_m_s: f64,
    #[serde(default)]
    pub final_angular_rad_s: f64,
}

/// A trial's world: table and object (the gripper is added by [`SimWorld::execute`]).
pub struct SimWorld {
    world: PhysicsWorld,
    object: RigidBodyHandle,
    object_collider: ColliderHandle,
    /// Other objects on the table (clutter), each dynamic like the target.
    clutter: Vec<(RigidBodyHandle, ColliderHandle)>,
    cfg: PhysicsConfig,
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld")
            .field("bodies", &self.world.bodies.len())
            .finish_non_exhaustive()
    }
}

pub(crate) fn to_pose(p: &rapier3d::math::Pose) -> Pose {
    let q = p.rotation;
    let t = p.translation;
    let r = cfpose_geom::pose::quaternion_to_matrix([
        f64::from(q.w),
        f64::from(q.x),
        f64::from(q.y),
        f64::from(q.z),
    ])
    .unwrap_or_else(|_| Matrix3::identity());
    Pose::new(
        r,
        Vector3::new(f64::from(t.x), f64::from(t.y), f64::from(t.z)),
    )
}

impl SimWorld {
    /// The table and the object (collision `shape`, model frame) at `world_t_obj`, at rest.
    pub fn new(shape: &SharedShape, world_t_obj: &Pose, cfg: &PhysicsConfig) -> Result<Self> {
        cfg.validate()?;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -cfg.gravity_m_s2 as f32);
        world.integration_parameters.dt = cfg.dt_s as f32;
        world.integration_parameters.num_solver_iterations = cfg.solver_iterations;
        // Stiffer contacts between moving bodies than rapier's default (30 Hz): see
        // `PhysicsConfig::contact_hz`. Contacts with the fixed table keep their own default.
        world
            .integration_parameters
            .contact_softness
            .natural_frequency = cfg.contact_hz as f32;
        // Rapier keeps a pair's contacts while the pair has moved less than 5 cm since its last
        // full update: closing pads then pressed on stale contacts 15 mm away (measured: 600 N
        // on a box the pads never reached). A grasp moves millimetres, so contacts are
        // recomputed every step.
        world.integration_parameters.contact_recycling = false;
        // Rapier 0.36 merges the manifolds of a composite shape's parts that share a normal
        // into one cluster of at most four points, and then writes the solver's impulses to
        // the clusters, not to the manifolds this module reads for touches, head-on landings
        // and grip force. Measured on the built-in compounds (the bowl's 25 parts, the
        // screwdriver's handle and shaft): with it they never came to rest on the table,
        // still turning at 0.5-3.4 rad/s after the 4 s settle despite the angular damping (the
        // bowl drifted at 7 cm/s), and a pad landing head-on on a decomposed object went
        // unseen (the YCB mustard bottle 2 cm off: 0 of 20 trials `collided`, 14 without
        // clustering). Without it all 180 built-in drops rest within 1.5 s.
        world.integration_parameters.contact_clustering = false;
        world
            .integration_parameters
            .num_internal_stabilization_iterations = cfg.stabilization_iterations;
        let [hx, hy, hz] = TABLE_HALF_EXTENTS_M.map(|v| v as f32);
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -hz)),
            ColliderBuilder::cuboid(hx, hy, hz).friction(cfg.friction_table as f32),
        );
        let (object, object_collider) = world.insert(
            RigidBodyBuilder::dynamic()
                .pose(to_parry(world_t_obj))
                .angular_damping(cfg.angular_damping_per_s as f32),
            ColliderBuilder::new(shape.clone())
                .density(cfg.density_kg_m3 as f32)
                .friction(cfg.friction_object as f32),
        );
        Ok(Self {
            world,
            object,
            object_collider,
            clutter: Vec::new(),
            cfg: *cfg,
        })
    }

    /// Adds a clutter object (collision `shape`, model frame) at `world_t_obj` with
    /// `density_kg_m3`; it settles with the target and the hand must not run into it.
    pub fn add_clutter(&mut self, shape: &SharedShape, world_t_obj: &Pose, density_kg_m3: f64) {
        let handles = self.world.insert(
            RigidBodyBuilder::dynamic()
                .pose(to_parry(world_t_obj))
                .angular_damping(self.cfg.angular_damping_per_s as f32),
            ColliderBuilder::new(shape.clone())
                .density(density_kg_m3 as f32)
                .friction(self.cfg.friction_object as f32),
        );
        self.clutter.push(handles);
    }

    /// The clutter objects' poses, model -> world, in the order they were added.
    pub fn clutter_poses(&self) -> Vec<Pose> {
        self.clutter
            .iter()
            .map(|(b, _)| to_pose(self.world.bodies[*b].position()))
            .collect()
    }

    /// The object's pose, model -> world.
    pub fn object_pose(&self) -> Pose {
        to_pose(self.world.bodies[self.object].position())
    }

    /// The object's mass, kilograms.
    pub fn object_mass_kg(&self) -> f64 {
        f64::from(self.world.bodies[self.object].mass())
    }

    /// Steps until the object is at rest (or `settle_max_s`).
    pub fn settle(&mut self) -> SettleOutcome {
        let max = self.cfg.steps(self.cfg.settle_max_s);
        let mut quiet = 0;
        for step in 1..=max {
            self.world.step();
            let cfg = &self.cfg;
            let still = |h: RigidBodyHandle| {
                let b = &self.world.bodies[h];
                b.is_sleeping()
                    || (f64::from(b.linvel().length()) < cfg.settle_speed_m_s
                        && f64::from(b.angvel().length()) < cfg.settle_angular_rad_s)
            };
            let slow = still(self.object) && self.clutter.iter().all(|(h, _)| still(*h));
            quiet = if slow { quiet + 1 } else { 0 };
            if quiet >= SETTLE_QUIET_STEPS {
                return self.settle_outcome(step, true);
            }
        }
        self.settle_outcome(max, false)
    }

    fn settle_outcome(&self, steps: usize, at_rest: bool) -> SettleOutcome {
        let b = &self.world.bodies[self.object];
        SettleOutcome {
            steps,
            at_rest,
            final_speed_m_s: f64::from(b.linvel().length()),
            final_angular_rad_s: f64::from(b.angvel().length()),
        }
    }

    /// Runs the grasp `chosen` (planned under some pose) on the object where it really is:
    /// the hand starts `approach_distance_m` back along the approach with the pads open,
    /// moves in, closes with force-limited motors, lifts `lift_m` straight up and holds.
    pub fn execute(&mut self, chosen: &ChosenGrasp, g: &GripperGeometry) -> ExecutionOutcome {
        let cfg = self.cfg;
        let rest = self.object_pose();
        let grasp_pose = chosen.world_t_gripper;
        let approach = grasp_pose.r.column(2).into_owned();
        let pre = Pose::new(
            grasp_pose.r,
            grasp_pose.t - approach * cfg.approach_distance_m,
        );
        let s_max = g.max_half_opening_m();
        let q_open = (s_max - chosen.half_opening_m).max(0.0);

        let palm_box = g.palm();
        let palm = self
            .world
            .insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_parry(&pre)));
        let palm_collider = self.world.insert_collider(
            ColliderBuilder::cuboid(
                palm_box.half_extents_m[0] as f32,
                palm_box.half_extents_m[1] as f32,
                palm_box.half_extents_m[2] as f32,
            )
            .translation(pvec(palm_box.centre_m))
            .friction(cfg.friction_pad as f32),
            Some(palm),
        );
        let mut pads = Vec::new();
        for side in [-1.0, 1.0] {
            let b = g.finger(side, chosen.half_opening_m);
            let at = pre.compose(&Pose::new(Matrix3::identity(), Vector3::from(b.centre_m)));
            let body = self.world.insert_body(
                RigidBodyBuilder::dynamic()
                    .pose(to_parry(&at))
                    .can_sleep(false),
            );
            let volume = 8.0 * b.half_extents_m.iter().product::<f64>();
            let collider = self.world.insert_collider(
                ColliderBuilder::cuboid(
                    b.half_extents_m[0] as f32,
                    b.half_extents_m[1] as f32,
                    b.half_extents_m[2] as f32,
                )
                .density((cfg.pad_mass_kg / volume) as f32)
                .friction(cfg.friction_pad as f32),
                Some(body),
            );
            // Joint coordinate q: how far the pad has moved in from fully open.
            let open_x = side * (s_max + g.finger_thickness_m / 2.0);
            let joint = PrismaticJointBuilder::new(Vector::new(-side as f32, 0.0, 0.0))
                .local_anchor1(pvec([open_x, 0.0, 0.0]))
                .local_anchor2(Vector::ZERO)
                .limits([0.0, s_max as f32])
                .contacts_enabled(false)
                .motor_max_force(cfg.grip_force_n as f32)
                .motor_position(q_open as f32, 1000.0, 100.0);
            let j = self.world.insert_impulse_joint(palm, body, joint);
            pads.push((body, collider, j));
        }
        let hand_colliders = [palm_collider, pads[0].1, pads[1].1];
        let mut min_z = f64::INFINITY;
        let mut steps = 0usize;
        let mut step = |w: &mut PhysicsWorld, palm_pose: Option<&Pose>| {
            if let Some(p) = palm_pose {
                w.bodies[palm].set_next_kinematic_position(to_parry(p));
            }
            w.step();
            steps += 1;
            for h in hand_colliders {
                min_z = min_z.min(f64::from(w.colliders[h].compute_aabb().mins.z));
            }
        };

        // Approach.
        let n = cfg.steps(cfg.approach_time_s);
        let mut touched = false;
        let mut hit_clutter = false;
        for i in 1..=n {
            let f = i as f64 / n as f64;
            let p = Pose::new(grasp_pose.r, pre.t + (grasp_pose.t - pre.t) * f);
            step(&mut self.world, Some(&p));
            touched |= hand_colliders
                .iter()
                .any(|h| landed_on(&self.world, *h, self.object_collider, &approach));
            hit_clutter |= hand_colliders.iter().any(|h| {
                self.clutter
                    .iter()
                    .any(|(_, c)| touching(&self.world, *h, *c))
            });
        }
        let after = self.object_pose();
        let approach_displacement_m = (after.t - rest.t).norm();
        // Running into clutter on the way in is a collision whatever the target did.
        let collided = hit_clutter
            || touched
                && (cfg.stop_on_approach_contact
                    || approach_displacement_m > cfg.collide_displacement_m);
        let go_on = !(collided && cfg.stop_on_approach_contact);

        // Close.
        if go_on {
            for (_, _, j) in &pads {
                set_closing(&mut self.world, *j, &cfg);
            }
        }
        let phase = |seconds: f64| if go_on { cfg.steps(seconds) } else { 0 };
        for _ in 0..phase(cfg.close_time_s) {
            step(&mut self.world, Some(&grasp_pose));
        }
        let in_hand = |w: &PhysicsWorld, obj: RigidBodyHandle| {
            let palm_pose = to_pose(w.bodies[palm].position());
            palm_pose
                .inverse()
                .compose(&to_pose(w.bodies[obj].position()))
                .t
        };
        let held_at = in_hand(&self.world, self.object);
        let pad_colliders = [pads[0].1, pads[1].1];
        let mut pad_penetration_m = 0.0f64;
        let mut track = |w: &PhysicsWorld| {
            for c in pad_colliders {
                pad_penetration_m = pad_penetration_m.max(penetration(w, c, self.object_collider));
            }
        };
        track(&self.world);

        // Lift straight up, then hold.
        let n = phase(cfg.lift_time_s);
        let mut top = grasp_pose;
        for i in 1..=n {
            let f = i as f64 / n as f64;
            top = Pose::new(grasp_pose.r, grasp_pose.t + Vector3::z() * (cfg.lift_m * f));
            step(&mut self.world, Some(&top));
            track(&self.world);
        }
        let lifted_after_lift_m = self.object_pose().t.z - rest.t.z;
        let hold_steps = phase(cfg.hold_time_s);
        let mut grip_impulse = 0.0f64;
        for _ in 0..hold_steps {
            step(&mut self.world, Some(&top));
            track(&self.world);
            grip_impulse += pad_colliders
                .iter()
                .map(|c| {
                    self.world
                        .contact_pair(*c, self.object_collider)
                        .map_or(0.0, |p| f64::from(p.total_impulse_magnitude()))
                })
                .sum::<f64>()
                / 2.0;
        }
        let grip_force_n = grip_impulse / (hold_steps.max(1) as f64 * cfg.dt_s);
        let end = self.object_pose();
        let lifted_m = end.t.z - rest.t.z;
        let between_fingers = pads.iter().all(|(_, c, _)| {
            self.world
                .contact_pair(*c, self.object_collider)
                .is_some_and(|p| p.has_any_active_contact())
        });
        let clearance_m = f64::from(
            self.world.colliders[self.object_collider]
                .compute_aabb()
                .mins
                .z,
        );
        let slip_m = (in_hand(&self.world, self.object) - held_at).norm();
        let success = go_on && between_fingers && clearance_m >= cfg.lift_clearance_m;
        let failure = if success {
            None
        } else if collided {
            Some(FailureReason::Collided)
        } else if lifted_after_lift_m >= cfg.lift_clearance_m || between_fingers {
            Some(FailureReason::Slipped)
        } else {
            Some(FailureReason::Missed)
        };
        let palm_end = to_pose(self.world.bodies[palm].position());
        let pad_end = to_pose(self.world.bodies[pads[1].0].position());
        let final_half_opening_m = (palm_end.inverse().transform(&pad_end.t_array())[0]
            - g.finger_thickness_m / 2.0)
            .abs();
        ExecutionOutcome {
            success,
            failure,
            lifted_m,
            lifted_after_lift_m,
            clearance_m,
            slip_m,
            between_fingers,
            approach_displacement_m,
            hit_clutter,
            min_hand_z_m: min_z,
            grip_force_n,
            pad_penetration_m,
            final_world_t_obj: end,
            final_world_t_gripper: palm_end,
            final_half_opening_m,
            steps,
        }
    }
}

/// True when collider `c` presses on `obj` (within [`TOUCH_DISTANCE_M`]) through a contact
/// whose normal lies within 45 degrees of `approach`: the hand ran into the object head-on
/// (a pad landing on it), not a pad brushing its side.
// Rapier also pushes on speculative contacts up to the prediction distance away (measured:
// 12-16 mm from a pad moving past the object), so a touch needs a near contact point.
fn landed_on(
    w: &PhysicsWorld,
    c: ColliderHandle,
    obj: ColliderHandle,
    approach: &Vector3<f64>,
) -> bool {
    w.contact_pair(c, obj).is_some_and(|p| {
        p.manifolds().iter().any(|m| {
            let n = m.data.normal;
            let along = (f64::from(n.x) * approach.x
                + f64::from(n.y) * approach.y
                + f64::from(n.z) * approach.z)
                .abs();
            along >= std::f64::consts::FRAC_1_SQRT_2
                && m.points.iter().any(|pt| {
                    f64::from(pt.dist) <= TOUCH_DISTANCE_M
                        && f64::from(pt.data.impulse) > CONTACT_IMPULSE_N_S
                })
        })
    })
}

/// True when collider `c` presses on `other` through a contact point within
/// [`TOUCH_DISTANCE_M`], in any direction.
fn touching(w: &PhysicsWorld, c: ColliderHandle, other: ColliderHandle) -> bool {
    w.contact_pair(c, other).is_some_and(|p| {
        p.manifolds().iter().any(|m| {
            m.points.iter().any(|pt| {
                f64::from(pt.dist) <= TOUCH_DISTANCE_M
                    && f64::from(pt.data.impulse) > CONTACT_IMPULSE_N_S
            })
        })
    })
}

/// Deepest contact penetration of collider `c` into `obj` (0 when they do not overlap).
fn penetration(w: &PhysicsWorld, c: ColliderHandle, obj: ColliderHandle) -> f64 {
    w.contact_pair(c, obj).map_or(0.0, |p| {
        p.manifolds()
            .iter()
            .flat_map(|m| m.points.iter())
            .map(|pt| -f64::from(pt.dist))
            .fold(0.0, f64::max)
    })
}

/// A stalled closing motor asks for this many times its force limit, so the limit binds as
/// soon as the object slows a pad by a tenth of its speed.
const STALL_DEMAND: f64 = 10.0;

/// Damping (N s/m) of the force-based closing motor: its force is damping x (closing speed -
/// pad speed), capped at the limit, so a pad stopped by the object presses with
/// `STALL_DEMAND` x the limit before the cap, i.e. with exactly `grip_force_n`.
fn closing_damping(cfg: &PhysicsConfig) -> f64 {
    STALL_DEMAND * cfg.grip_force_n / cfg.close_speed_m_s
}

/// Switches a pad's motor from holding open to closing at `close_speed_m_s`, pressing with
/// `grip_force_n` once the object stops it.
///
/// Force-based: rapier's default acceleration-based motor scales its damping by the pad's
/// mass, so a 50 g pad closing at 0.15 m/s pressed with about 7.5 N whatever the limit
/// (measured; `--grip-force` then changed nothing).
fn set_closing(world: &mut PhysicsWorld, j: ImpulseJointHandle, cfg: &PhysicsConfig) {
    if let Some(joint) = world.impulse_joints.get_mut(j, true) {
        joint
            .data
            .set_motor_model(JointAxis::LinX, MotorModel::ForceBased)
            .set_motor_velocity(
                JointAxis::LinX,
                cfg.close_speed_m_s as f32,
                closing_damping(cfg) as f32,
            )
            .set_motor_max_force(JointAxis::LinX, cfg.grip_force_n as f32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cfpose_data::objects::builtin_objects;

    fn builtin_mesh(name: &str) -> Mesh {
        builtin_objects()
            .into_iter()
            .find(|o| o.name == name)
            .map(|o| o.mesh)
            .unwrap_or_else(|| panic!("no built-in {name}"))
    }

    #[test]
    fn a_union_of_boxes_becomes_one_exact_hull_per_box() {
        // The built-in clamp: a base plate, two uprights and two jaw lips, overlapping boxes.
        let mesh = builtin_mesh("clamp");
        assert_eq!(mesh_components(&mesh).len(), 5);
        let shape = collision_shape(&mesh, "clamp", CollisionShape::Auto).unwrap();
        let parts = shape.as_compound().expect("a compound of parts").shapes();
        assert_eq!(parts.len(), 5);
        // The parts' volumes are the boxes' (overlaps counted twice): 120x40x10 mm, two of
        // 16x38x52 mm and two of 18x30x10 mm.
        let boxes = 0.12 * 0.04 * 0.01 + 2.0 * 0.016 * 0.038 * 0.052 + 2.0 * 0.018 * 0.03 * 0.01;
        let volume = f64::from(shape.mass_properties(1.0).mass());
        assert!(
            (volume / boxes - 1.0).abs() < 0.01,
            "{volume} against {boxes}"
        );
        // Exact where V-HACD at 64 voxels blurred: inside a 10 mm lip, and the free gap
        // between a lip and the base plate.
        let lo = mesh.vertices_m.iter().fold([f64::INFINITY; 3], |m, v| {
            [m[0].min(v[0]), m[1].min(v[1]), m[2].min(v[2])]
        });
        // Model frame before centring: base z 0-10 mm, lips z 49-59 mm at x +-(28-46) mm.
        let at = |x: f64, z: f64| pvec([x, 0.0, lo[2] + z]);
        let pose = PPose::IDENTITY;
        assert!(
            shape.contains_point(&pose, at(0.037, 0.054)),
            "inside a lip"
        );
        assert!(
            shape.contains_point(&pose, at(-0.037, 0.054)),
            "inside the other lip"
        );
        assert!(
            !shape.contains_point(&pose, at(0.037, 0.03)),
            "under a lip, over the base"
        );
        assert!(
            !shape.contains_point(&pose, at(0.0, 0.054)),
            "between the jaws"
        );
    }

    #[test]
    fn a_single_piece_is_decomposed_whole_and_parts_keep_their_faces() {
        let bowl = builtin_mesh("bowl");
        assert_eq!(
            mesh_components(&bowl).len(),
            1,
            "a lathe is one welded piece"
        );
        let clamp = builtin_mesh("clamp");
        let total: usize = mesh_components(&clamp).iter().map(|(_, f)| f.len()).sum();
        assert_eq!(total, clamp.faces.len(), "every face lands in one part");
    }
}
