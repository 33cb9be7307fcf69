//! Parallel-jaw grasp planning (issue 14, "Grasp planning"): antipodal point pairs on the mesh
//! within a friction cone and the gripper's opening, scored for robustness, computed once per
//! object in its model frame and stored beside the model set (`grasps.json`); at a trial,
//! [`choose_grasp`] picks the best one reachable from above and free of the table under a pose.
//!
//! Gripper frame: origin between the finger pads' centres, x = closing axis, z = approach (from
//! the palm towards the object), y = z x x. The palm sits behind the pads along -z.

use std::path::Path;

use cfpose_data::mesh::Mesh;
use cfpose_geom::{Pose, Vec3};
use nalgebra::{Matrix3, Vector3};
use parry3d::math::{Pose as PPose, Vector as PVec};
use parry3d::query::{Ray, RayCast, intersection_test};
use parry3d::shape::{Cuboid, Shape, SharedShape, TriMesh};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::physics::CollisionShape;

/// File name of a model set's stored grasps.
pub const GRASPS_FILE: &str = "grasps.json";
/// Version of the `grasps.json` layout; a file of another version is planned again.
pub const GRASPS_FORMAT_VERSION: u32 = 3;
/// The approach may lean this far from straight down (a robot reaching from above).
pub const DEFAULT_MAX_TILT_RAD: f64 = 60.0 * std::f64::consts::PI / 180.0;
/// Weight of an upright approach against the grasp's own score when ranking under a pose.
pub const TILT_WEIGHT: f64 = 0.25;
/// Ray starts this far inside the surface, so the ray does not hit its own face.
const RAY_START_OFFSET_M: f32 = 1e-4;
/// Contact pairs closer than this are a thin wall or a sliver, not something to grip.
const MIN_WIDTH_M: f64 = 0.005;
/// A mesh contact must lie this close to where the pad meets the collision shape.
const SHAPE_CONTACT_TOLERANCE_M: f64 = 0.003;
/// The rays that find the collision shape's contacts start this far outside the mesh contact.
const SHAPE_RAY_BACK_M: f64 = 0.03;
/// A contact pair must leave at least this much free opening on each side.
const MIN_SIDE_CLEARANCE_M: f64 = 0.003;
/// Positions between the deepest and the shallowest hand placement at which the open hand is
/// checked against the object.
const DEPTH_CHECKS: usize = 6;
/// Farther back along the approach path, the hand is also checked at these distances beyond
/// the shallowest placement.
const APPROACH_PATH_CHECKS_M: [f64; 2] = [0.03, 0.08];

/// The two-finger gripper's shape, metres. The default opens 120 mm (between a Robotiq
/// 2F-85 and a 2F-140), wide enough for a 10 cm box lying flat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperGeometry {
    /// Largest distance between the finger pads' inner faces.
    pub max_opening_m: f64,
    /// Pad length along the approach.
    pub finger_length_m: f64,
    /// Pad width across the approach (along y).
    pub finger_width_m: f64,
    /// Pad thickness along the closing axis.
    pub finger_thickness_m: f64,
    /// Palm size along the approach and along y.
    pub palm_height_m: f64,
    pub palm_width_m: f64,
    /// Each pad opens this much wider than the contact before the approach, capped at the
    /// full opening. The default ([`FULL_OPENING_CLEARANCE_M`]) opens the hand fully, as a
    /// parallel gripper does before it approaches: measured on the four YCB objects with
    /// 2 cm of injected error, 88.8 % of the grasps succeed fully open against 62.5 % with
    /// 1 cm of clearance (the pads land on the object).
    pub clearance_m: f64,
    /// Contacts stay this far inside a pad's ends when the grasp slides back along the approach.
    pub pad_margin_m: f64,
    /// The open hand's lowest point stays this far above the table.
    pub table_clearance_m: f64,
}

/// [`GripperGeometry::clearance_m`] that always opens the default hand fully (half its
/// 120 mm opening: no contact width leaves the pads short of it).
pub const FULL_OPENING_CLEARANCE_M: f64 = 0.06;

impl Default for GripperGeometry {
    fn default() -> Self {
        Self {
            max_opening_m: 0.12,
            finger_length_m: 0.08,
            finger_width_m: 0.022,
            finger_thickness_m: 0.01,
            palm_height_m: 0.02,
            palm_width_m: 0.03,
            clearance_m: FULL_OPENING_CLEARANCE_M,
            pad_margin_m: 0.005,
            table_clearance_m: 0.003,
        }
    }
}

/// One box of the hand: its centre in the gripper frame and half extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandBox {
    pub centre_m: Vec3,
    pub half_extents_m: Vec3,
}

impl GripperGeometry {
    /// Half of [`Self::max_opening_m`].
    pub fn max_half_opening_m(&self) -> f64 {
        self.max_opening_m / 2.0
    }

    /// Farthest the grasp may slide back along the approach (the contacts stay on the pads).
    pub fn max_depth_offset_m(&self) -> f64 {
        (self.finger_length_m / 2.0 - self.pad_margin_m).max(0.0)
    }

    /// The palm box, gripper frame.
    pub fn palm(&self) -> HandBox {
        HandBox {
            centre_m: [0.0, 0.0, -(self.finger_length_m + self.palm_height_m) / 2.0],
            half_extents_m: [
                self.max_half_opening_m() + self.finger_thickness_m,
                self.palm_width_m / 2.0,
                self.palm_height_m / 2.0,
            ],
        }
    }

    /// The pad with its inner face at `side * half_opening_m` on x (`side` = -1 or +1).
    pub fn finger(&self, side: f64, half_opening_m: f64) -> HandBox {
        HandBox {
            centre_m: [
                side * (half_opening_m + self.finger_thickness_m / 2.0),
                0.0,
                0.0,
            ],
            half_extents_m: [
                self.finger_thickness_m / 2.0,
                self.finger_width_m / 2.0,
                self.finger_length_m / 2.0,
            ],
        }
    }

    /// Palm and both pads at `half_opening_m`.
    pub fn boxes(&self, half_opening_m: f64) -> [HandBox; 3] {
        [
            self.palm(),
            self.finger(-1.0, half_opening_m),
            self.finger(1.0, half_opening_m),
        ]
    }

    /// How far the pads open for a contact `width_m` wide (capped at the full opening).
    pub fn open_half_width_m(&self, width_m: f64) -> f64 {
        (width_m / 2.0 + self.clearance_m).min(self.max_half_opening_m())
    }

    /// Checks every length is positive and finite.
    pub fn validate(&self) -> Result<()> {
        let fields = [
            ("gripper.max_opening_m", self.max_opening_m),
            ("gripper.finger_length_m", self.finger_length_m),
            ("gripper.finger_width_m", self.finger_width_m),
            ("gripper.finger_thickness_m", self.finger_thickness_m),
            ("gripper.palm_height_m", self.palm_height_m),
            ("gripper.palm_width_m", self.palm_width_m),
        ];
        for (field, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::Config {
                    field,
                    reason: format!("must be a positive length, got {v}"),
                });
            }
        }
        for (field, v) in [
            ("gripper.clearance_m", self.clearance_m),
            ("gripper.pad_margin_m", self.pad_margin_m),
            ("gripper.table_clearance_m", self.table_clearance_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::Config {
                    field,
                    reason: format!("must be zero or a positive length, got {v}"),
                });
            }
        }
        Ok(())
    }
}

/// One parallel-jaw grasp in the object frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// Midpoint of the two contacts, metres.
    pub centre_m: Vec3,
    /// Unit closing axis (contact 1 -> contact 2).
    pub axis: Vec3,
    /// Unit approach direction (palm -> object), perpendicular to `axis`.
    pub approach: Vec3,
    /// Distance between the contacts.
    pub width_m: f64,
    /// The hand may slide this far back along the approach or farther (up to
    /// [`GripperGeometry::max_depth_offset_m`]) without touching the object, on the way in
    /// included.
    pub min_depth_offset_m: f64,
    /// How far inside the friction cone the worse contact normal is, 0 (on its edge) to 1.
    pub cone_margin: f64,
    /// Robustness in [0, 1]: the cone margin and the closeness of the grasp axis to the
    /// centre of mass, equally weighted.
    pub score: f64,
}

/// Planner settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    pub gripper: GripperGeometry,
    /// Friction coefficient the planner assumes (the cone half-angle is `atan(mu)`); lower
    /// than the simulated pads' so planned grasps have a margin.
    pub friction_coefficient: f64,
    /// Surface points sampled (area-weighted) as first contacts.
    pub surface_samples: usize,
    /// Approach directions tried around each grasp axis.
    pub approach_angles: usize,
    /// Grasps kept (best first).
    pub max_grasps: usize,
    pub seed: u64,
    /// The object's collision shape in the physics, which the open hand must clear.
    pub collision: CollisionShape,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            gripper: GripperGeometry::default(),
            friction_coefficient: 0.4,
            surface_samples: 500,
            approach_angles: 8,
            max_grasps: 400,
            seed: 14,
            collision: CollisionShape::Auto,
        }
    }
}

/// The grasps of one object, as stored in `grasps.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspSet {
    pub obj_id: u32,
    pub name: String,
    pub planner: PlannerConfig,
    /// Best first.
    pub grasps: Vec<Grasp>,
    /// Why the list is empty (the object is too large for the hand, or every pair collides).
    pub ungraspable_reason: Option<String>,
}

impl GraspSet {
    /// True when the planner found at least one grasp.
    pub fn graspable(&self) -> bool {
        !self.grasps.is_empty()
    }
}

/// The stored grasps of a model set: one [`GraspSet`] per object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspFile {
    pub format_version: u32,
    pub objects: Vec<GraspSet>,
}

/// Reads `grasps.json`; `None` when it is absent or of another format version.
pub fn read_grasp_file(path: &Path) -> Result<Option<GraspFile>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file: GraspFile = serde_json::from_str(&text).map_err(|e| SimError::Parse {
        path: path.to_path_buf(),
        field: "grasps".into(),
        reason: e.to_string(),
    })?;
    Ok((file.format_version == GRASPS_FORMAT_VERSION).then_some(file))
}

/// Writes `grasps.json` (pretty JSON), atomically: a crash never leaves half a file where
/// the stored grasps were.
pub fn write_grasp_file(path: &Path, file: &GraspFile) -> Result<()> {
    let text = serde_json::to_string_pretty(file).map_err(|e| SimError::Parse {
        path: path.to_path_buf(),
        field: "grasps".into(),
        reason: e.to_string(),
    })?;
    cfpose_data::io::write_atomic(path, text.as_bytes())?;
    Ok(())
}

pub(crate) fn pvec(v: Vec3) -> PVec {
    PVec::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

fn v3(v: Vec3) -> Vector3<f64> {
    Vector3::from(v)
}

/// The gripper frame (x = axis, z = approach) as a rotation, columns x, y, z.
pub fn gripper_rotation(axis: &Vector3<f64>, approach: &Vector3<f64>) -> Matrix3<f64> {
    let x = axis.normalize();
    let z = (approach - x * x.dot(approach)).normalize();
    let y = z.cross(&x);
    Matrix3::from_columns(&[x, y, z])
}

/// `p` as a parry pose (f32).
pub(crate) fn to_parry(p: &Pose) -> PPose {
    let q = cfpose_geom::pose::matrix_to_quaternion(&p.r);
    let rot =
        parry3d::math::Rotation::from_xyzw(q[1] as f32, q[2] as f32, q[3] as f32, q[0] as f32)
            .normalize();
    PPose::from_parts(pvec([p.t.x, p.t.y, p.t.z]), rot)
}

/// Centre of volume of a closed mesh (signed tetrahedra); the vertex mean for open ones.
pub fn volume_centroid(mesh: &Mesh) -> Vec3 {
    let mut vol = 0.0;
    let mut c = Vector3::zeros();
    for f in &mesh.faces {
        let [a, b, d] = f.map(|i| v3(mesh.vertices_m[i as usize]));
        let v = a.dot(&b.cross(&d)) / 6.0;
        vol += v;
        c += (a + b + d) * (v / 4.0);
    }
    if vol.abs() > 1e-12 {
        let c = c / vol;
        return [c.x, c.y, c.z];
    }
    let n = mesh.vertices_m.len().max(1) as f64;
    let s = mesh
        .vertices_m
        .iter()
        .fold(Vector3::zeros(), |acc, p| acc + v3(*p));
    let m = s / n;
    [m.x, m.y, m.z]
}

/// Plans the grasps of one object from its mesh (model frame, metres).
///
/// Contacts: area-weighted surface samples; for each, a ray along the inward normal finds
/// the opposite surface. The pair is antipodal when both normals lie within the friction
/// cone of the line joining them, and grippable when it is narrower than the opening. Each
/// pair is tried with [`PlannerConfig::approach_angles`] approaches around its axis; an
/// approach is kept when the open hand, at the contact or slid back along the approach, and on
/// its way in, stays clear of `shape` (the object's collision shape in the physics, model
/// frame), so the fingers do not land on it.
pub fn plan_grasps(
    mesh: &Mesh,
    obj_id: u32,
    name: &str,
    shape: &dyn Shape,
    cfg: &PlannerConfig,
) -> Result<GraspSet> {
    cfg.gripper.validate()?;
    let mesh_err = |field, reason: String| SimError::Mesh {
        name: name.to_string(),
        field,
        reason,
    };
    if mesh.faces.is_empty() {
        return Err(mesh_err("faces", "the mesh has no faces to grasp".into()));
    }
    let verts: Vec<PVec> = mesh.vertices_m.iter().map(|v| pvec(*v)).collect();
    let trimesh = TriMesh::new(verts.clone(), mesh.faces.clone())
        .map_err(|e| mesh_err("faces", format!("not a usable triangle mesh: {e:?}")))?;
    let com = v3(volume_centroid(mesh));
    let radius = mesh
        .vertices_m
        .iter()
        .map(|p| (v3(*p) - com).norm())
        .fold(0.0, f64::max)
        .max(1e-6);
    let cos_cone = cfg.friction_coefficient.atan().cos();
    let cone = cfg.friction_coefficient.atan();
    let g = &cfg.gripper;

    // Area-weighted face choice.
    let areas: Vec<f64> = mesh
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| v3(mesh.vertices_m[i as usize]));
            (b - a).cross(&(c - a)).norm() / 2.0
        })
        .collect();
    let total: f64 = areas.iter().sum();
    if total <= 0.0 {
        return Err(mesh_err("faces", "every face has zero area".into()));
    }
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a;
        cumulative.push(acc);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ u64::from(obj_id));
    let mut grasps = Vec::new();
    let (mut antipodal_pairs, mut too_wide, mut off_shape) = (0usize, 0usize, 0usize);
    for _ in 0..cfg.surface_samples {
        let r = rng.random::<f64>() * total;
        let fi = cumulative.partition_point(|c| *c < r).min(areas.len() - 1);
        let [a, b, c] = mesh.faces[fi].map(|i| v3(mesh.vertices_m[i as usize]));
        let (mut u, mut v) = (rng.random::<f64>(), rng.random::<f64>());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let p = a + (b - a) * u + (c - a) * v;
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-12 {
            continue;
        }
        let n = n.normalize();
        // The face's winding may be inward: try the other side when the inward ray escapes.
        let Some((q, nq, n_out)) = [n, -n].into_iter().find_map(|n_out| {
            let dir = -n_out;
            let origin = p + dir * f64::from(RAY_START_OFFSET_M);
            let ray = Ray::new(
                pvec([origin.x, origin.y, origin.z]),
                pvec([dir.x, dir.y, dir.z]),
            );
            let hit = trimesh.cast_local_ray_and_get_normal(&ray, (2.0 * radius) as f32, false)?;
            let q = origin + dir * f64::from(hit.time_of_impact);
            let nq = Vector3::new(
                f64::from(hit.normal.x),
                f64::from(hit.normal.y),
                f64::from(hit.normal.z),
            );
            Some((q, nq, n_out))
        }) else {
            continue;
        };
        let width = (q - p).norm();
        if width < MIN_WIDTH_M || nq.norm() < 1e-9 {
            continue;
        }
        let axis = (q - p) / width;
        let cos_p = (-n_out).dot(&axis);
        let cos_q = nq.normalize().dot(&axis).abs();
        if cos_p < cos_cone || cos_q < cos_cone {
            continue;
        }
        if !antipodal_on_shape(shape, &p, &q, cos_cone) {
            off_shape += 1;
            continue;
        }
        antipodal_pairs += 1;
        if width > g.max_opening_m - 2.0 * MIN_SIDE_CLEARANCE_M {
            too_wide += 1;
            continue;
        }
        let angle = cos_p.min(cos_q).clamp(-1.0, 1.0).acos();
        let cone_margin = (1.0 - angle / cone).clamp(0.0, 1.0);
        let centre = (p + q) / 2.0;
        let off_axis = {
            let d = com - centre;
            (d - axis * axis.dot(&d)).norm()
        };
        let score = 0.5 * cone_margin + 0.5 * (1.0 - (off_axis / radius).min(1.0));
        let e1 = axis
            .cross(&Vector3::z())
            .try_normalize(1e-6)
            .unwrap_or_else(|| axis.cross(&Vector3::x()).normalize());
        let e2 = axis.cross(&e1);
        for k in 0..cfg.approach_angles {
            let phi = 2.0 * std::f64::consts::PI * k as f64 / cfg.approach_angles as f64;
            let approach = e1 * phi.cos() + e2 * phi.sin();
            let mut grasp = Grasp {
                centre_m: [centre.x, centre.y, centre.z],
                axis: [axis.x, axis.y, axis.z],
                approach: [approach.x, approach.y, approach.z],
                width_m: width,
                min_depth_offset_m: 0.0,
                cone_margin,
                score,
            };
            if let Some(d) = min_clear_depth(&grasp, g, shape) {
                grasp.min_depth_offset_m = d;
                grasps.push(grasp);
            }
        }
    }
    grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
    grasps.truncate(cfg.max_grasps);
    let ungraspable_reason = grasps.is_empty().then(|| {
        if antipodal_pairs > 0 && too_wide == antipodal_pairs {
            format!(
                "every antipodal pair is wider than the {:.0} mm opening",
                g.max_opening_m * 1000.0
            )
        } else if antipodal_pairs == 0 {
            "no antipodal contact pair within the friction cone".to_string()
        } else {
            "every antipodal grasp makes the open hand collide with the object".to_string()
        }
    });
    tracing::debug!(
        obj_id,
        name,
        grasps = grasps.len(),
        antipodal_pairs,
        off_shape,
        "planned grasps"
    );
    Ok(GraspSet {
        obj_id,
        name: name.to_string(),
        planner: *cfg,
        grasps,
        ungraspable_reason,
    })
}

/// True when the pads, closing along the line from `p` to `q` (a contact pair on the mesh),
/// meet the collision `shape` (what the physics simulates) at both ends within
/// [`SHAPE_CONTACT_TOLERANCE_M`] of the mesh contacts, with normals inside the friction cone.
/// A convex hull or decomposition fills concavities and rounds off thin features, so a pair
/// that is antipodal on the mesh may not be on the shape the pads actually press.
fn antipodal_on_shape(
    shape: &dyn Shape,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    cos_cone: f64,
) -> bool {
    let width = (q - p).norm();
    let axis = (q - p) / width;
    let centre = (p + q) / 2.0;
    let reach = width / 2.0 + SHAPE_RAY_BACK_M;
    [(p, -axis), (q, axis)]
        .into_iter()
        .all(|(contact, outward)| {
            // From outside the contact, along the closing direction, towards the centre.
            let origin = centre + outward * reach;
            let dir = -outward;
            let ray = Ray::new(
                pvec([origin.x, origin.y, origin.z]),
                pvec([dir.x, dir.y, dir.z]),
            );
            shape
                .cast_local_ray_and_get_normal(&ray, reach as f32, true)
                .is_some_and(|hit| {
                    let at = origin + dir * f64::from(hit.time_of_impact);
                    let n = Vector3::new(
                        f64::from(hit.normal.x),
                        f64::from(hit.normal.y),
                        f64::from(hit.normal.z),
                    );
                    (at - contact).norm() <= SHAPE_CONTACT_TOLERANCE_M
                        && n.try_normalize(1e-9)
                            .is_some_and(|n| n.dot(&outward) >= cos_cone)
                })
        })
}

/// The pose (gripper frame -> object frame) of `grasp` slid back `depth_offset_m` along its
/// approach.
pub fn grasp_frame(grasp: &Grasp, depth_offset_m: f64) -> Pose {
    let r = gripper_rotation(&v3(grasp.axis), &v3(grasp.approach));
    let t = v3(grasp.centre_m) - r.column(2) * depth_offset_m;
    Pose::new(r, t)
}

fn cuboid(b: &HandBox) -> Cuboid {
    Cuboid::new(pvec(b.half_extents_m))
}

/// The smallest slide-back (from 0 to [`GripperGeometry::max_depth_offset_m`]) at which the
/// open hand, and the hand on its way in from farther back, clears the object's shape;
/// `None` when even the shallowest placement touches it.
fn min_clear_depth(grasp: &Grasp, g: &GripperGeometry, shape: &dyn Shape) -> Option<f64> {
    let s = g.open_half_width_m(grasp.width_m);
    let boxes = g.boxes(s);
    let identity = PPose::IDENTITY;
    let clear_at = |back: f64| {
        let frame = grasp_frame(grasp, back);
        boxes.iter().all(|b| {
            let at = frame.compose(&Pose::new(Matrix3::identity(), v3(b.centre_m)));
            !intersection_test(&to_parry(&at), &cuboid(b), &identity, shape)
                .map(|r| r.intersecting)
                .unwrap_or(true)
        })
    };
    let max = g.max_depth_offset_m();
    if !APPROACH_PATH_CHECKS_M.iter().all(|d| clear_at(max + d)) {
        return None;
    }
    let mut deepest = None;
    for i in (0..DEPTH_CHECKS).rev() {
        let back = max * i as f64 / (DEPTH_CHECKS - 1) as f64;
        if !clear_at(back) {
            break;
        }
        deepest = Some(back);
    }
    deepest
}

/// The grasp chosen at a trial, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChosenGrasp {
    /// Index into the object's [`GraspSet::grasps`].
    pub index: usize,
    /// Gripper frame -> world where the pads close (after sliding back), under the pose the
    /// grasp was chosen with.
    pub world_t_gripper: Pose,
    /// How far the hand slid back along the approach to clear the table.
    pub depth_offset_m: f64,
    /// Pad half-opening before closing.
    pub half_opening_m: f64,
    /// Angle of the approach from straight down.
    pub tilt_rad: f64,
    pub score: f64,
    pub width_m: f64,
}

/// Lowest world z of the hand's boxes at `frame`, open at `half_opening_m` and closed.
pub fn hand_lowest_z(frame: &Pose, g: &GripperGeometry, half_opening_m: f64) -> f64 {
    let mut z = f64::INFINITY;
    for s in [half_opening_m, 0.0] {
        for b in g.boxes(s) {
            for corner in 0..8 {
                let sign = |bit: usize| if corner >> bit & 1 == 1 { 1.0 } else { -1.0 };
                let p = [
                    b.centre_m[0] + sign(0) * b.half_extents_m[0],
                    b.centre_m[1] + sign(1) * b.half_extents_m[1],
                    b.centre_m[2] + sign(2) * b.half_extents_m[2],
                ];
                z = z.min(frame.transform(&p)[2]);
            }
        }
    }
    z
}

/// The best grasp of `set` under `world_t_obj` (the pose the robot believes): approach within
/// `max_tilt_rad` of straight down, hand (open and closed) above the table by the clearance,
/// sliding back along the approach when needed while the contacts stay on the pads. Ranked by
/// score plus [`TILT_WEIGHT`] times the approach's downward cosine. `None`: no grasp is
/// reachable.
pub fn choose_grasp(set: &GraspSet, world_t_obj: &Pose, max_tilt_rad: f64) -> Option<ChosenGrasp> {
    choose_grasp_among(set, world_t_obj, max_tilt_rad, &[], 0.0)
}

/// A shape in the world that the hand must not run into (clutter around the target).
#[derive(Clone)]
pub struct Obstacle {
    pub shape: SharedShape,
    pub world_t_shape: Pose,
}

impl std::fmt::Debug for Obstacle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Obstacle")
            .field("world_t_shape", &self.world_t_shape)
            .finish_non_exhaustive()
    }
}

/// Positions along the approach (from `approach_distance_m` back to the grasp) at which the
/// open hand is tested against the obstacles.
const APPROACH_CHECKS: usize = 6;

/// True when the open hand of `chosen`, anywhere on its straight approach from
/// `approach_distance_m` back, and the closed hand at the grasp, overlap no obstacle.
pub fn hand_clears(
    chosen: &ChosenGrasp,
    g: &GripperGeometry,
    approach_distance_m: f64,
    obstacles: &[Obstacle],
) -> bool {
    if obstacles.is_empty() {
        return true;
    }
    let grasp = chosen.world_t_gripper;
    let approach = grasp.r.column(2).into_owned();
    let mut poses: Vec<(Pose, f64)> = (0..=APPROACH_CHECKS)
        .map(|i| {
            let back = approach_distance_m * (1.0 - i as f64 / APPROACH_CHECKS as f64);
            (
                Pose::new(grasp.r, grasp.t - approach * back),
                chosen.half_opening_m,
            )
        })
        .collect();
    poses.push((grasp, 0.0));
    poses.iter().all(|(hand, s)| {
        g.boxes(*s).iter().all(|b| {
            let at = hand.compose(&Pose::new(Matrix3::identity(), v3(b.centre_m)));
            obstacles.iter().all(|o| {
                !intersection_test(
                    &to_parry(&at),
                    &cuboid(b),
                    &to_parry(&o.world_t_shape),
                    o.shape.as_ref(),
                )
                .map(|r| r.intersecting)
                .unwrap_or(true)
            })
        })
    })
}

/// [`choose_grasp`] that also drops grasps whose hand would run into `obstacles` (see
/// [`hand_clears`]; `approach_distance_m` is the execution's approach): the best clear grasp.
pub fn choose_grasp_among(
    set: &GraspSet,
    world_t_obj: &Pose,
    max_tilt_rad: f64,
    obstacles: &[Obstacle],
    approach_distance_m: f64,
) -> Option<ChosenGrasp> {
    let g = &set.planner.gripper;
    let cos_max = max_tilt_rad.cos();
    let mut best: Option<(f64, ChosenGrasp)> = None;
    for (index, grasp) in set.grasps.iter().enumerate() {
        let approach_w = world_t_obj.r * v3(grasp.approach);
        let cos_down = -approach_w.z;
        if cos_down < cos_max || cos_down <= 0.0 {
            continue;
        }
        let s = g.open_half_width_m(grasp.width_m);
        let at_contact = world_t_obj.compose(&grasp_frame(grasp, 0.0));
        let low = hand_lowest_z(&at_contact, g, s);
        let depth = ((g.table_clearance_m - low) / cos_down).max(grasp.min_depth_offset_m);
        if depth > g.max_depth_offset_m() {
            continue;
        }
        let rank = grasp.score + TILT_WEIGHT * cos_down;
        if best.as_ref().is_some_and(|(r, _)| *r >= rank) {
            continue;
        }
        let chosen = ChosenGrasp {
            index,
            world_t_gripper: world_t_obj.compose(&grasp_frame(grasp, depth)),
            depth_offset_m: depth,
            half_opening_m: s,
            tilt_rad: cos_down.clamp(-1.0, 1.0).acos(),
            score: grasp.score,
            width_m: grasp.width_m,
        };
        if !hand_clears(&chosen, g, approach_distance_m, obstacles) {
            continue;
        }
        best = Some((rank, chosen));
    }
    best.map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::collision_shape;
    use cfpose_data::objects::builtin_objects;

    fn plan(mesh: &Mesh, obj_id: u32, name: &str, cfg: &PlannerConfig) -> GraspSet {
        let shape = collision_shape(mesh, name, cfg.collision).unwrap();
        plan_grasps(mesh, obj_id, name, shape.as_ref(), cfg).unwrap()
    }

    fn builtin(name: &str) -> cfpose_data::objects::BuiltinObject {
        builtin_objects()
            .into_iter()
            .find(|o| o.name == name)
            .unwrap_or_else(|| panic!("no built-in {name}"))
    }

    #[test]
    fn a_pair_counts_only_where_the_collision_shape_has_it() {
        use parry3d::shape::Cuboid;
        // A 6 x 4 x 4 cm block: its faces at x = +-3 cm are an antipodal pair.
        let block = Cuboid::new(pvec([0.03, 0.02, 0.02]));
        let cos_cone = 0.4f64.atan().cos();
        let at = |x: f64, y: f64| Vector3::new(x, y, 0.0);
        assert!(antipodal_on_shape(
            &block,
            &at(-0.03, 0.0),
            &at(0.03, 0.01),
            cos_cone
        ));
        // A mesh feature 5 mm inside the shape's face (a hull that fills a groove): rejected.
        assert!(!antipodal_on_shape(
            &block,
            &at(-0.025, 0.0),
            &at(0.03, 0.0),
            cos_cone
        ));
        // Along the block's diagonal the pads would meet it outside the friction cone.
        assert!(!antipodal_on_shape(
            &block,
            &at(-0.03, -0.02),
            &at(0.03, 0.02),
            cos_cone
        ));
    }

    #[test]
    fn volume_centroid_of_a_centred_can_is_its_centre() {
        let can = builtin("can");
        let c = volume_centroid(&can.mesh);
        assert!(c.iter().all(|x| x.abs() < 1e-3), "{c:?}");
    }

    #[test]
    fn can_grasps_are_antipodal_and_fit_the_hand() {
        let can = builtin("can");
        let set = plan(&can.mesh, 1, "can", &PlannerConfig::default());
        assert!(set.graspable(), "{:?}", set.ungraspable_reason);
        let g = GripperGeometry::default();
        for gr in &set.grasps {
            assert!(gr.width_m <= g.max_opening_m, "{gr:?}");
            let a = v3(gr.axis);
            assert!((a.norm() - 1.0).abs() < 1e-9);
            assert!(a.dot(&v3(gr.approach)).abs() < 1e-9);
        }
        // The best grasp squeezes the can's side through its axis: horizontal closing axis,
        // width = the diameter.
        let best = &set.grasps[0];
        let diameter = can
            .mesh
            .vertices_m
            .iter()
            .map(|p| 2.0 * (p[0] * p[0] + p[1] * p[1]).sqrt())
            .fold(0.0, f64::max);
        assert!(best.axis[2].abs() < 0.2, "{best:?}");
        assert!(
            (best.width_m - diameter).abs() < 0.005,
            "{best:?} vs {diameter}"
        );
    }

    #[test]
    fn an_object_wider_than_the_hand_is_ungraspable() {
        let can = builtin("can");
        let mut big = can.mesh.clone();
        big.vertices_m
            .iter_mut()
            .for_each(|p| *p = p.map(|c| c * 3.0));
        let set = plan(&big, 1, "big_can", &PlannerConfig::default());
        assert!(!set.graspable());
        assert!(
            set.ungraspable_reason
                .as_deref()
                .is_some_and(|r| r.contains("wider")),
            "{:?}",
            set.ungraspable_reason
        );
    }

    #[test]
    fn choice_keeps_the_hand_above_the_table_and_comes_from_above() {
        let b = builtin("printed_box");
        let set = plan(&b.mesh, 2, "printed_box", &PlannerConfig::default());
        let low_z = b
            .mesh
            .vertices_m
            .iter()
            .map(|p| p[2])
            .fold(f64::MAX, f64::min);
        let pose = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, -low_z));
        let c = choose_grasp(&set, &pose, DEFAULT_MAX_TILT_RAD).unwrap();
        let g = &set.planner.gripper;
        assert!(
            hand_lowest_z(&c.world_t_gripper, g, c.half_opening_m) >= g.table_clearance_m - 1e-9
        );
        assert!(c.tilt_rad <= DEFAULT_MAX_TILT_RAD);
        // Upside down, the same grasps come from the other side; none from below.
        let flipped = Pose::new(
            cfpose_geom::pose::axis_angle([1.0, 0.0, 0.0], std::f64::consts::PI),
            pose.t,
        );
        let c2 = choose_grasp(&set, &flipped, DEFAULT_MAX_TILT_RAD).unwrap();
        assert!(c2.world_t_gripper.r.column(2).z < 0.0);
    }

    #[test]
    fn grasp_file_round_trips() {
        let can = builtin("can");
        let cfg = PlannerConfig {
            surface_samples: 40,
            ..PlannerConfig::default()
        };
        let set = plan(&can.mesh, 1, "can", &cfg);
        let file = GraspFile {
            format_version: GRASPS_FORMAT_VERSION,
            objects: vec![set],
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(GRASPS_FILE);
        write_grasp_file(&p, &file).unwrap();
        assert_eq!(read_grasp_file(&p).unwrap(), Some(file));
    }
}
