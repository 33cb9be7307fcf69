//! Stable resting poses of a rigid body on a horizontal plane, by the quasi-static model
//! (Moll and Erdmann, "Manipulation of pose distributions", 2002; what trimesh's
//! `compute_stable_poses` approximates): a body at rest touches the plane with a facet of its
//! convex hull, and that facet is stable when the projection of the centre of mass onto its
//! plane falls inside it. Dropped from a uniformly random orientation with no bounce, the body
//! lands on the hull facet its centre-of-mass "down" ray passes through and rolls to a stable
//! facet; the probability of a stable facet is the solid angle, seen from the centre of mass,
//! of the facets that end on it. Rolling is approximated by the stable facet of nearest
//! normal, so the poses are exact and their probabilities approximate.
//!
//! The centre of mass is that of the solid of uniform density the mesh encloses, or the hull's
//! when the mesh does not enclose a volume (open or inconsistently wound).

use std::collections::HashSet;

use cfpose_geom::Vec3;
use nalgebra::Vector3;

type V3 = Vector3<f64>;

/// Directions whose farthest vertices seed the hull (a mesh's other vertices are inside or
/// within a hair of it); caps the hull at this many vertices for meshes of any size.
const SUPPORT_DIRECTIONS: usize = 1024;
/// Hull plane distances below this fraction of the body's size count as coplanar.
const PLANE_EPS_FRACTION: f64 = 1e-9;
/// Triangles of the hull whose normals are within this cosine (1 degree) and whose planes are
/// within [`FACET_OFFSET_FRACTION`] of the size form one facet.
const FACET_COS: f64 = 0.999_847_7;
/// Offset tolerance for coplanar hull triangles, fraction of the body's size.
const FACET_OFFSET_FRACTION: f64 = 1e-3;
/// Enclosed volume below this fraction of the hull's means the mesh is not a closed solid.
const MIN_VOLUME_FRACTION: f64 = 1e-3;

/// One stable way for the body to rest on a plane.
#[derive(Debug, Clone, PartialEq)]
pub struct RestingPose {
    /// Unit outward normal of the supporting hull facet in the model frame: the model
    /// direction that points straight down while the body rests on that facet.
    pub down: Vec3,
    /// Height of the centre of mass above the plane, metres.
    pub com_height_m: f64,
    /// Probability of ending in this pose when dropped from a random orientation; the
    /// probabilities of a body's poses sum to 1.
    pub probability: f64,
}

/// The stable resting poses of the solid bounded by `vertices` and `faces` (model frame,
/// metres), most probable first; empty when the vertices span no volume (fewer than four
/// points off one plane).
pub fn resting_poses(vertices: &[Vec3], faces: &[[u32; 3]]) -> Vec<RestingPose> {
    let points: Vec<V3> = vertices
        .iter()
        .filter(|v| v.iter().all(|c| c.is_finite()))
        .map(|v| V3::from(*v))
        .collect();
    let Some(size) = extent(&points) else {
        return Vec::new();
    };
    let candidates = support_points(&points);
    let Some(hull) = convex_hull(&candidates, PLANE_EPS_FRACTION * size) else {
        return Vec::new();
    };
    let hull_faces: Vec<[V3; 3]> = hull
        .iter()
        .map(|f| [candidates[f[0]], candidates[f[1]], candidates[f[2]]])
        .collect();
    let (hull_volume, hull_centroid) = volume_centroid(hull_faces.iter().copied());
    if hull_volume <= 0.0 {
        return Vec::new();
    }
    let com = mesh_centroid(&points, vertices, faces, hull_volume)
        .filter(|c| inside(&hull_faces, c))
        .unwrap_or(hull_centroid);
    facet_poses(&hull_faces, &com, size)
}

/// Largest side of the points' box, when they are not all one point.
fn extent(points: &[V3]) -> Option<f64> {
    let first = points.first()?;
    let (lo, hi) = points
        .iter()
        .fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let size = (hi - lo).max();
    (size > 0.0).then_some(size)
}

/// Points on a Fibonacci sphere, unit length.
fn sphere_directions(n: usize) -> impl Iterator<Item = V3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n).map(move |i| {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let a = golden * i as f64;
        V3::new(r * a.cos(), r * a.sin(), z)
    })
}

/// The distinct farthest points along [`SUPPORT_DIRECTIONS`] directions: hull vertices, so
/// the hull of them is (nearly) the hull of all.
fn support_points(points: &[V3]) -> Vec<V3> {
    let mut chosen = HashSet::new();
    for d in sphere_directions(SUPPORT_DIRECTIONS) {
        let best = points
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.dot(&d).total_cmp(&b.1.dot(&d)))
            .map(|(i, _)| i);
        chosen.extend(best);
    }
    let mut idx: Vec<usize> = chosen.into_iter().collect();
    idx.sort_unstable();
    idx.into_iter().map(|i| points[i]).collect()
}

/// Unit normal and plane offset of a triangle (`n . x = d` on its plane).
fn plane(a: &V3, b: &V3, c: &V3) -> Option<(V3, f64)> {
    let n = (b - a).cross(&(c - a));
    let len = n.norm();
    (len > 0.0).then(|| {
        let n = n / len;
        (n, n.dot(a))
    })
}

/// Incremental convex hull: outward-wound triangles over indices of `points`, or `None` when
/// the points span no volume. `eps` is the plane distance under which a point is on a face.
fn convex_hull(points: &[V3], eps: f64) -> Option<Vec<[usize; 3]>> {
    if points.len() < 4 {
        return None;
    }
    // Initial tetrahedron from extreme points.
    let i0 = (0..points.len()).min_by(|&a, &b| points[a].x.total_cmp(&points[b].x))?;
    let far = |f: &dyn Fn(&V3) -> f64| {
        (0..points.len()).max_by(|&a, &b| f(&points[a]).total_cmp(&f(&points[b])))
    };
    let p0 = points[i0];
    let i1 = far(&|p| (p - p0).norm())?;
    let dir = (points[i1] - p0).try_normalize(0.0)?;
    let i2 = far(&|p| {
        let v = p - p0;
        (v - dir * v.dot(&dir)).norm()
    })?;
    let (n, _) = plane(&p0, &points[i1], &points[i2])?;
    let i3 = far(&|p| (p - p0).dot(&n).abs())?;
    if (points[i3] - p0).dot(&n).abs() <= eps {
        return None;
    }
    let mut faces: Vec<[usize; 3]> = if (points[i3] - p0).dot(&n) < 0.0 {
        vec![[i0, i1, i2], [i0, i3, i1], [i1, i3, i2], [i2, i3, i0]]
    } else {
        vec![[i0, i2, i1], [i0, i1, i3], [i1, i2, i3], [i2, i0, i3]]
    };
    let seeds = [i0, i1, i2, i3];
    for (pi, p) in points.iter().enumerate() {
        if seeds.contains(&pi) {
            continue;
        }
        let visible: Vec<bool> = faces
            .iter()
            .map(|f| {
                plane(&points[f[0]], &points[f[1]], &points[f[2]])
                    .is_some_and(|(n, d)| n.dot(p) - d > eps)
            })
            .collect();
        if !visible.contains(&true) {
            continue;
        }
        let lit: HashSet<(usize, usize)> = faces
            .iter()
            .zip(&visible)
            .filter(|(_, v)| **v)
            .flat_map(|(f, _)| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
            .collect();
        let mut horizon: Vec<(usize, usize)> = lit
            .iter()
            .filter(|(a, b)| !lit.contains(&(*b, *a)))
            .copied()
            .collect();
        // A set's order changes from run to run; the hull's face order must not.
        horizon.sort_unstable();
        let mut next: Vec<[usize; 3]> = faces
            .iter()
            .zip(&visible)
            .filter(|(_, v)| !**v)
            .map(|(f, _)| *f)
            .collect();
        next.extend(horizon.into_iter().map(|(a, b)| [a, b, pi]));
        faces = next;
    }
    Some(faces)
}

/// Volume and centroid of the solid bounded by outward-wound triangles (signed tetrahedra
/// from the origin).
fn volume_centroid(faces: impl Iterator<Item = [V3; 3]>) -> (f64, V3) {
    let (mut volume, mut moment) = (0.0, V3::zeros());
    for [a, b, c] in faces {
        let v = a.dot(&b.cross(&c)) / 6.0;
        volume += v;
        moment += (a + b + c) * (v / 4.0);
    }
    if volume.abs() > 0.0 {
        (volume, moment / volume)
    } else {
        (0.0, V3::zeros())
    }
}

/// Centroid of the solid the mesh encloses, when it encloses one (either winding) of a
/// volume that is not negligible against the hull's.
fn mesh_centroid(
    points: &[V3],
    vertices: &[Vec3],
    faces: &[[u32; 3]],
    hull_volume: f64,
) -> Option<V3> {
    // `points` drops non-finite vertices; the faces index `vertices`.
    if points.len() != vertices.len() {
        return None;
    }
    let tri = faces.iter().filter_map(|f| {
        let g = |i: u32| points.get(i as usize).copied();
        Some([g(f[0])?, g(f[1])?, g(f[2])?])
    });
    let (volume, centroid) = volume_centroid(tri);
    (volume.abs() > MIN_VOLUME_FRACTION * hull_volume).then_some(centroid)
}

/// Whether `p` is strictly inside the hull.
fn inside(hull: &[[V3; 3]], p: &V3) -> bool {
    hull.iter()
        .all(|[a, b, c]| plane(a, b, c).is_none_or(|(n, d)| n.dot(p) < d))
}

/// Solid angle of triangle `abc` seen from the origin (Van Oosterom and Strackee).
fn solid_angle(a: &V3, b: &V3, c: &V3) -> f64 {
    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
    let num = a.dot(&b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    2.0 * num.atan2(den).abs()
}

/// Whether `q` (on the triangle's plane, normal `n`) lies in triangle `abc`, edges included.
fn in_triangle(q: &V3, [a, b, c]: &[V3; 3], n: &V3, tol: f64) -> bool {
    [(a, b), (b, c), (c, a)]
        .iter()
        .all(|(u, v)| (*v - *u).cross(&(q - *u)).dot(n) >= -tol)
}

/// Groups hull triangles into planar facets, keeps the stable ones and gives each the solid
/// angle of the facets that roll into it.
fn facet_poses(hull: &[[V3; 3]], com: &V3, size: f64) -> Vec<RestingPose> {
    struct Facet {
        normal: V3,
        offset: f64,
        triangles: Vec<[V3; 3]>,
        solid_angle: f64,
    }
    let mut facets: Vec<Facet> = Vec::new();
    for t in hull {
        let Some((n, d)) = plane(&t[0], &t[1], &t[2]) else {
            continue;
        };
        let local = [t[0] - com, t[1] - com, t[2] - com];
        let omega = solid_angle(&local[0], &local[1], &local[2]);
        let same = facets.iter_mut().find(|f| {
            f.normal.dot(&n) > FACET_COS && (f.offset - d).abs() < FACET_OFFSET_FRACTION * size
        });
        match same {
            Some(f) => {
                f.triangles.push(*t);
                f.solid_angle += omega;
            }
            None => facets.push(Facet {
                normal: n,
                offset: d,
                triangles: vec![*t],
                solid_angle: omega,
            }),
        }
    }
    let tol = PLANE_EPS_FRACTION * size * size;
    let stable: Vec<bool> = facets
        .iter()
        .map(|f| {
            let q = com + f.normal * (f.offset - f.normal.dot(com));
            f.triangles
                .iter()
                .any(|t| in_triangle(&q, t, &f.normal, tol))
        })
        .collect();
    let mut weight = vec![0.0; facets.len()];
    for (i, f) in facets.iter().enumerate() {
        let target = if stable[i] {
            Some(i)
        } else {
            (0..facets.len()).filter(|&j| stable[j]).max_by(|&a, &b| {
                f.normal
                    .dot(&facets[a].normal)
                    .total_cmp(&f.normal.dot(&facets[b].normal))
            })
        };
        if let Some(j) = target {
            weight[j] += f.solid_angle;
        }
    }
    let total: f64 = weight.iter().sum();
    if total <= 0.0 {
        return Vec::new();
    }
    let mut poses: Vec<RestingPose> = facets
        .iter()
        .zip(&weight)
        .filter(|(_, w)| **w > 0.0)
        .map(|(f, w)| RestingPose {
            down: [f.normal.x, f.normal.y, f.normal.z],
            com_height_m: f.offset - f.normal.dot(com),
            probability: w / total,
        })
        .collect();
    // Stable sort: equally likely poses keep the (deterministic) facet order.
    poses.sort_by(|a, b| b.probability.total_cmp(&a.probability));
    poses
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::shapes::{grid_box, lathe};

    fn flat(_: Vec3, _: f64) -> [u8; 3] {
        [128, 128, 128]
    }

    fn probability_near(poses: &[RestingPose], down: [f64; 3]) -> f64 {
        let d = V3::from(down);
        poses
            .iter()
            .filter(|p| V3::from(p.down).dot(&d) > 0.999)
            .map(|p| p.probability)
            .sum()
    }

    #[test]
    fn a_cube_rests_on_each_face_with_one_sixth() {
        let m = grid_box([0.0; 3], [0.1, 0.1, 0.1], 2, &flat);
        let poses = resting_poses(&m.vertices_m, &m.faces);
        assert_eq!(poses.len(), 6, "{poses:?}");
        for p in &poses {
            assert!((p.probability - 1.0 / 6.0).abs() < 1e-9, "{p:?}");
            assert!((p.com_height_m - 0.05).abs() < 1e-9, "{p:?}");
            // Each down direction is an axis.
            assert!(p.down.iter().any(|c| (c.abs() - 1.0).abs() < 1e-9), "{p:?}");
        }
    }

    #[test]
    fn a_flat_box_rests_mostly_on_its_large_faces() {
        // 20 x 10 x 2 cm: the two 20x10 faces take most of the solid angle.
        let m = grid_box([0.0; 3], [0.2, 0.1, 0.02], 1, &flat);
        let poses = resting_poses(&m.vertices_m, &m.faces);
        assert_eq!(poses.len(), 6);
        let big =
            probability_near(&poses, [0.0, 0.0, -1.0]) + probability_near(&poses, [0.0, 0.0, 1.0]);
        let ends =
            probability_near(&poses, [1.0, 0.0, 0.0]) + probability_near(&poses, [-1.0, 0.0, 0.0]);
        assert!(big > 0.7, "large faces {big}");
        assert!(ends < 0.1 && ends > 0.0, "small ends {ends}");
        assert!((poses.iter().map(|p| p.probability).sum::<f64>() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_cone_does_not_rest_on_its_tip_but_on_its_base_or_side() {
        // A cone: base radius 5 cm at z = 0, apex at z = 10 cm; its centre of mass is at a
        // quarter of the height. Resting on the apex is impossible; base and side lines are
        // the stable poses.
        let m = lathe(&[(0.0, 0.0), (0.05, 0.0), (0.0, 0.1)], 32, &flat);
        let poses = resting_poses(&m.vertices_m, &m.faces);
        assert!(!poses.is_empty());
        let base = probability_near(&poses, [0.0, 0.0, -1.0]);
        let base_pose = poses
            .iter()
            .find(|p| p.down[2] < -0.999)
            .expect("the base is a stable pose");
        assert!(
            (base_pose.com_height_m - 0.025).abs() < 1e-3,
            "{base_pose:?}"
        );
        // The base subtends 2 pi (1 - cos(atan 2)) of the 4 pi around the centre of mass.
        let expected = (1.0 - (1.0f64 / 5f64.sqrt())) / 2.0;
        assert!(
            (base - expected).abs() < 0.05,
            "base {base}, expected about {expected}"
        );
        // Every other pose lies on a side line (outward normal 26.6 degrees above the
        // horizontal, z = sin(atan(0.5))); none stands on the apex.
        let side_z = (0.5f64).atan().sin();
        for p in poses.iter().filter(|p| p.down[2] > -0.999) {
            assert!((p.down[2] - side_z).abs() < 0.02, "{p:?}");
        }
    }

    #[test]
    fn a_tall_thin_box_rarely_stands_and_an_open_mesh_uses_its_hull() {
        // 2 x 2 x 20 cm: each 2x2 end subtends about 0.04 sr of the 4 pi around the centre.
        let m = grid_box([0.0; 3], [0.02, 0.02, 0.2], 1, &flat);
        let poses = resting_poses(&m.vertices_m, &m.faces);
        let ends =
            probability_near(&poses, [0.0, 0.0, -1.0]) + probability_near(&poses, [0.0, 0.0, 1.0]);
        assert!(ends < 0.05, "ends {ends}");
        // Open mesh: same poses from the hull.
        let open = resting_poses(&m.vertices_m, &[]);
        assert_eq!(open.len(), poses.len());
    }

    #[test]
    fn the_poses_are_the_same_bits_every_run() {
        // Sets inside the hull must not leak their per-process order into the result.
        let m = lathe(
            &[(0.0, 0.0), (0.04, 0.01), (0.03, 0.08), (0.0, 0.09)],
            20,
            &flat,
        );
        let first = resting_poses(&m.vertices_m, &m.faces);
        for _ in 0..5 {
            assert_eq!(resting_poses(&m.vertices_m, &m.faces), first);
        }
    }

    #[test]
    fn degenerate_inputs_give_no_poses() {
        assert!(resting_poses(&[], &[]).is_empty());
        let flat_square = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        assert!(resting_poses(&flat_square, &[[0, 1, 2], [0, 2, 3]]).is_empty());
        assert!(resting_poses(&[[f64::NAN, 0.0, 0.0]], &[]).is_empty());
    }

    #[test]
    fn the_hull_encloses_every_point() {
        let m = lathe(
            &[(0.0, 0.0), (0.04, 0.01), (0.03, 0.08), (0.0, 0.09)],
            20,
            &flat,
        );
        let pts: Vec<V3> = m.vertices_m.iter().map(|v| V3::from(*v)).collect();
        let hull = convex_hull(&pts, 1e-12).expect("a solid");
        for p in &pts {
            for f in &hull {
                let (n, d) = plane(&pts[f[0]], &pts[f[1]], &pts[f[2]]).expect("a face");
                assert!(n.dot(p) - d < 1e-9, "point {p:?} outside face {f:?}");
            }
        }
        // Closed: every directed edge has its reverse.
        let edges: HashSet<(usize, usize)> = hull
            .iter()
            .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
            .collect();
        assert!(edges.iter().all(|(a, b)| edges.contains(&(*b, *a))));
    }
}

#[cfg(test)]
mod ycb_tests {
    use super::*;
    use crate::mesh::{LengthUnit, load_obj};

    fn probability_along(poses: &[RestingPose], axis: [f64; 3]) -> f64 {
        let a = V3::from(axis);
        poses
            .iter()
            .filter(|p| V3::from(p.down).dot(&a).abs() > 0.98)
            .map(|p| p.probability)
            .sum()
    }

    /// Real scanned meshes (../shared/data/ycb_textured, model +z up): every one can stand
    /// upright; cans stand on an end far less often than they lie on their side; the
    /// cracker box lies mostly on its two large faces (normals +-x).
    #[test]
    fn ycb_meshes_have_their_upright_pose_and_plausible_probabilities() {
        let Some(dir) = cfpose_testkit::shared_data("ycb_textured") else {
            return;
        };
        // (object, model axis, range of the probability of resting on either end of it)
        let cases = [
            ("002_master_chef_can", [0.0, 0.0, 1.0], (0.1, 0.4)),
            ("005_tomato_soup_can", [0.0, 0.0, 1.0], (0.1, 0.4)),
            ("003_cracker_box", [1.0, 0.0, 0.0], (0.5, 0.9)),
            ("006_mustard_bottle", [0.0, 0.0, 1.0], (0.01, 0.2)),
            ("024_bowl", [0.0, 0.0, 1.0], (0.6, 1.0)),
            ("025_mug", [0.0, 0.0, 1.0], (0.15, 0.6)),
        ];
        for (name, axis, (lo, hi)) in cases {
            let m = load_obj(&dir.join(name).join("textured.obj"), LengthUnit::Metre)
                .expect("a YCB mesh loads");
            let poses = resting_poses(&m.vertices_m, &m.faces);
            let total: f64 = poses.iter().map(|p| p.probability).sum();
            assert!((total - 1.0).abs() < 1e-9, "{name}: {total}");
            let upright = poses.iter().find(|p| p.down[2] < -0.98);
            assert!(
                upright.is_some_and(|p| p.probability > 0.005),
                "{name}: no upright pose in {poses:?}"
            );
            let along = probability_along(&poses, axis);
            assert!(
                (lo..=hi).contains(&along),
                "{name}: resting on an end of {axis:?} with {along}, expected {lo}..{hi}"
            );
        }
    }
}
