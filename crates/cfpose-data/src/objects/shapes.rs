//! Mesh-building blocks for the procedural objects: surfaces of revolution, tubes along a
//! curve, subdivided boxes, plus the checks the built-in set is tested with (signed volume,
//! closed two-manifold edges).
//!
//! Every builder returns a closed mesh wound counter-clockwise seen from outside (the
//! renderer's front-face rule); [`orient_outward`] enforces it from the signed volume, so a
//! profile given in either direction comes out right.

use std::collections::HashMap;

use cfpose_geom::Vec3;

use crate::mesh::{Mesh, cross, sub};

/// A colour as a function of a point (model frame, metres) and, where the builder knows one,
/// an angle around the builder's axis in radians.
pub(crate) type ColorFn<'a> = &'a dyn Fn(Vec3, f64) -> [u8; 3];

/// Positions closer than this (metres) are the same vertex when welding.
const WELD_QUANTUM_M: f64 = 1e-7;

fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn normalize(a: Vec3) -> Vec3 {
    let n = norm(a);
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
}

/// Signed volume of a closed triangle mesh (positive when wound outward), cubic metres.
pub fn signed_volume(mesh: &Mesh) -> f64 {
    mesh.faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| mesh.vertices_m[i as usize]);
            dot(a, cross(b, c)) / 6.0
        })
        .sum()
}

/// Faces re-indexed onto vertices welded by position (so UV or colour seams, which duplicate
/// vertices, do not count as open edges).
fn welded_faces(mesh: &Mesh) -> Vec<[u32; 3]> {
    let mut ids: HashMap<[i64; 3], u32> = HashMap::new();
    let remap: Vec<u32> = mesh
        .vertices_m
        .iter()
        .map(|v| {
            let key = v.map(|c| (c / WELD_QUANTUM_M).round() as i64);
            let next = ids.len() as u32;
            *ids.entry(key).or_insert(next)
        })
        .collect();
    mesh.faces
        .iter()
        .map(|f| f.map(|i| remap[i as usize]))
        .collect()
}

/// True when, after welding by position, every undirected edge is used by exactly two faces,
/// once in each direction (a closed, consistently wound surface).
pub fn is_closed_consistent(mesh: &Mesh) -> bool {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for f in welded_faces(mesh) {
        for k in 0..3 {
            *directed.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
        }
    }
    directed
        .iter()
        .all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
}

/// Flips every face when the signed volume is negative.
pub(crate) fn orient_outward(mesh: &mut Mesh) {
    if signed_volume(mesh) < 0.0 {
        for f in &mut mesh.faces {
            f.swap(1, 2);
        }
    }
}

/// Appends `other` to `mesh` (vertex indices shifted); both must carry the same attributes.
pub(crate) fn append(mesh: &mut Mesh, other: &Mesh) {
    let base = mesh.vertices_m.len() as u32;
    mesh.vertices_m.extend_from_slice(&other.vertices_m);
    if let (Some(c), Some(o)) = (mesh.colors.as_mut(), other.colors.as_ref()) {
        c.extend_from_slice(o);
    }
    mesh.faces
        .extend(other.faces.iter().map(|f| f.map(|i| i + base)));
}

/// Moves the mesh so its axis-aligned box is centred on the origin (the BOP model frame).
pub(crate) fn centre_on_box(mesh: &mut Mesh) {
    let Some(first) = mesh.vertices_m.first().copied() else {
        return;
    };
    let (mut lo, mut hi) = (first, first);
    for v in &mesh.vertices_m {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    let c = scale(add(lo, hi), 0.5);
    for v in &mut mesh.vertices_m {
        *v = sub(*v, c);
    }
}

/// A surface of revolution about z. `profile` is `(radius, z)` from one pole to the other;
/// its first and last points must have radius 0 (they become single pole vertices), the
/// others are rings of `segments` vertices. Closed when the profile does not touch the axis
/// in between.
pub(crate) fn lathe(profile: &[(f64, f64)], segments: u32, color: ColorFn) -> Mesh {
    debug_assert!(profile.len() >= 3 && segments >= 3);
    let mut v = Vec::new();
    let mut c = Vec::new();
    let push = |v: &mut Vec<Vec3>, c: &mut Vec<[u8; 3]>, p: Vec3, theta: f64| {
        v.push(p);
        c.push(color(p, theta));
    };
    let (r0, z0) = profile[0];
    debug_assert!(r0 == 0.0);
    push(&mut v, &mut c, [0.0, 0.0, z0], 0.0);
    let rings = &profile[1..profile.len() - 1];
    for &(r, z) in rings {
        for s in 0..segments {
            let theta = std::f64::consts::TAU * f64::from(s) / f64::from(segments);
            push(&mut v, &mut c, [r * theta.cos(), r * theta.sin(), z], theta);
        }
    }
    let (_, z_last) = profile[profile.len() - 1];
    push(&mut v, &mut c, [0.0, 0.0, z_last], 0.0);
    let top = (v.len() - 1) as u32;
    let ring = |k: usize, s: u32| 1 + k as u32 * segments + s % segments;
    let mut faces = Vec::new();
    for s in 0..segments {
        faces.push([0, ring(0, s + 1), ring(0, s)]);
        for k in 0..rings.len() - 1 {
            let (a, b) = (ring(k, s), ring(k, s + 1));
            let (cc, d) = (ring(k + 1, s), ring(k + 1, s + 1));
            faces.push([a, b, d]);
            faces.push([a, d, cc]);
        }
        let last = rings.len() - 1;
        faces.push([top, ring(last, s), ring(last, s + 1)]);
    }
    let mut mesh = Mesh {
        vertices_m: v,
        colors: Some(c),
        faces,
        ..Mesh::default()
    };
    orient_outward(&mut mesh);
    mesh
}

/// A tube of circular cross-section along the polyline `centre` (at least two points) with
/// one radius per point, `segments` vertices per ring, closed by a pole vertex at each end
/// (placed `cap` times the end radius beyond the end point, for rounded ends).
pub(crate) fn tube(
    centre: &[Vec3],
    radius: &[f64],
    segments: u32,
    cap: f64,
    color: ColorFn,
) -> Mesh {
    debug_assert!(centre.len() >= 2 && centre.len() == radius.len());
    let n = centre.len();
    let tangent = |i: usize| {
        let (a, b) = (centre[i.saturating_sub(1)], centre[(i + 1).min(n - 1)]);
        normalize(sub(b, a))
    };
    // Parallel-transported normal, so rings do not twist.
    let t0 = tangent(0);
    let helper = if t0[2].abs() < 0.9 {
        [0.0, 0.0, 1.0]
    } else {
        [1.0, 0.0, 0.0]
    };
    let mut normal = normalize(cross(cross(t0, helper), t0));
    let mut v = Vec::new();
    let mut c = Vec::new();
    let start = sub(centre[0], scale(t0, cap * radius[0]));
    v.push(start);
    c.push(color(start, 0.0));
    for i in 0..n {
        let t = tangent(i);
        normal = normalize(sub(normal, scale(t, dot(normal, t))));
        let binormal = cross(t, normal);
        for s in 0..segments {
            let theta = std::f64::consts::TAU * f64::from(s) / f64::from(segments);
            let dir = add(scale(normal, theta.cos()), scale(binormal, theta.sin()));
            let p = add(centre[i], scale(dir, radius[i]));
            v.push(p);
            c.push(color(p, theta));
        }
    }
    let t_end = tangent(n - 1);
    let end = add(centre[n - 1], scale(t_end, cap * radius[n - 1]));
    v.push(end);
    c.push(color(end, 0.0));
    let last = (v.len() - 1) as u32;
    let ring = |k: usize, s: u32| 1 + k as u32 * segments + s % segments;
    let mut faces = Vec::new();
    for s in 0..segments {
        faces.push([0, ring(0, s + 1), ring(0, s)]);
        for k in 0..n - 1 {
            let (a, b) = (ring(k, s), ring(k, s + 1));
            let (cc, d) = (ring(k + 1, s), ring(k + 1, s + 1));
            faces.push([a, b, d]);
            faces.push([a, d, cc]);
        }
        faces.push([last, ring(n - 1, s), ring(n - 1, s + 1)]);
    }
    let mut mesh = Mesh {
        vertices_m: v,
        colors: Some(c),
        faces,
        ..Mesh::default()
    };
    orient_outward(&mut mesh);
    mesh
}

/// An axis-aligned box centred at `centre` with side lengths `size`, each face split into
/// `cells x cells` quads sharing vertices along the box edges (welded), coloured per vertex.
pub(crate) fn grid_box(centre: Vec3, size: Vec3, cells: u32, color: ColorFn) -> Mesh {
    debug_assert!(cells >= 1);
    let mut ids: HashMap<[i64; 3], u32> = HashMap::new();
    let mut v: Vec<Vec3> = Vec::new();
    let mut c = Vec::new();
    let mut faces = Vec::new();
    let n = i64::from(cells);
    // Integer grid coordinates in [0, n]^3 make shared vertices bit-identical.
    let mut vertex = |g: [i64; 3], v: &mut Vec<Vec3>, c: &mut Vec<[u8; 3]>| -> u32 {
        *ids.entry(g).or_insert_with(|| {
            let p = [0, 1, 2].map(|k| centre[k] + size[k] * (g[k] as f64 / n as f64 - 0.5));
            v.push(p);
            c.push(color(p, 0.0));
            (v.len() - 1) as u32
        })
    };
    for axis in 0..3 {
        let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in [0, n] {
            for i in 0..n {
                for j in 0..n {
                    let corner = |di: i64, dj: i64| {
                        let mut g = [0; 3];
                        g[axis] = side;
                        g[a1] = i + di;
                        g[a2] = j + dj;
                        g
                    };
                    let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]
                        .map(|g| vertex(g, &mut v, &mut c));
                    // (a1, a2, axis) is right-handed: counter-clockwise seen from +axis.
                    if side == n {
                        faces.push([q[0], q[1], q[2]]);
                        faces.push([q[0], q[2], q[3]]);
                    } else {
                        faces.push([q[0], q[2], q[1]]);
                        faces.push([q[0], q[3], q[2]]);
                    }
                }
            }
        }
    }
    Mesh {
        vertices_m: v,
        colors: Some(c),
        faces,
        ..Mesh::default()
    }
}

/// A box centred at the origin with one quad per face and its own four vertices per face,
/// UV-mapped into a 3 x 2 atlas (faces +x, -x, +y in the top row; -y, +z, -z below), colour
/// `color` per vertex for renderers or files without the texture.
pub(crate) fn atlas_box(size: Vec3, color: [u8; 3]) -> Mesh {
    let h = scale(size, 0.5);
    let mut v = Vec::new();
    let mut uv = Vec::new();
    let mut faces = Vec::new();
    // (normal axis, sign) per atlas cell in order.
    let cells: [(usize, f64); 6] = [
        (0, 1.0),
        (0, -1.0),
        (1, 1.0),
        (1, -1.0),
        (2, 1.0),
        (2, -1.0),
    ];
    for (cell, &(axis, sign)) in cells.iter().enumerate() {
        let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
        let (col, row) = ((cell % 3) as f32, (cell / 3) as f32);
        let base = v.len() as u32;
        for (s, t) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let mut p = [0.0; 3];
            p[axis] = sign * h[axis];
            p[a1] = s * h[a1];
            p[a2] = t * h[a2];
            v.push(p);
            let (fu, fv) = (((s + 1.0) / 2.0) as f32, ((t + 1.0) / 2.0) as f32);
            // v up in the atlas: row 0 is the top half.
            uv.push([(col + fu) / 3.0, (2.0 - row - 1.0 + fv) / 2.0]);
        }
        if sign > 0.0 {
            faces.push([base, base + 1, base + 2]);
            faces.push([base, base + 2, base + 3]);
        } else {
            faces.push([base, base + 2, base + 1]);
            faces.push([base, base + 3, base + 2]);
        }
    }
    let n = v.len();
    Mesh {
        vertices_m: v,
        colors: Some(vec![color; n]),
        uvs: Some(uv),
        faces,
        ..Mesh::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GREY: [u8; 3] = [128, 128, 128];

    fn grey(_: Vec3, _: f64) -> [u8; 3] {
        GREY
    }

    #[test]
    fn unit_box_volume_and_manifold() {
        let b = grid_box([0.0; 3], [1.0, 2.0, 3.0], 3, &grey);
        assert!((signed_volume(&b) - 6.0).abs() < 1e-9);
        assert!(is_closed_consistent(&b));
        let a = atlas_box([1.0, 2.0, 3.0], GREY);
        assert!((signed_volume(&a) - 6.0).abs() < 1e-9);
        assert!(is_closed_consistent(&a));
        let mut flipped = b.clone();
        flipped.faces.iter_mut().for_each(|f| f.swap(1, 2));
        assert!(signed_volume(&flipped) < 0.0);
        let mut open = b;
        open.faces.pop();
        assert!(!is_closed_consistent(&open));
    }

    #[test]
    fn lathe_cylinder_volume_close_to_pi_r2_h() {
        let (r, h) = (0.5, 2.0);
        let m = lathe(&[(0.0, 0.0), (r, 0.0), (r, h), (0.0, h)], 256, &grey);
        let exact = std::f64::consts::PI * r * r * h;
        assert!((signed_volume(&m) - exact).abs() / exact < 1e-3);
        assert!(is_closed_consistent(&m));
        // The reversed profile gives the same, outward, mesh.
        let m2 = lathe(&[(0.0, h), (r, h), (r, 0.0), (0.0, 0.0)], 16, &grey);
        assert!(signed_volume(&m2) > 0.0 && is_closed_consistent(&m2));
    }

    #[test]
    fn tube_is_closed() {
        let c: Vec<Vec3> = (0..10).map(|i| [f64::from(i) * 0.1, 0.0, 0.0]).collect();
        let m = tube(&c, &[0.05; 10], 12, 0.5, &grey);
        assert!(signed_volume(&m) > 0.0 && is_closed_consistent(&m));
    }
}
