//! The rasteriser's stages: camera-frame setup, culling, near clipping and edge setup
//! ([`setup_triangles`]), the z-buffer pass over one band of rows ([`raster_band`]) and the
//! deferred shading pass ([`shade`]).
//!
//! Edge functions are evaluated directly per pixel (no incremental stepping) and always from
//! the lexicographically smaller end of an edge, so two triangles sharing an edge compute
//! exactly opposite values at every pixel centre and the top-left rule resolves ties.

use image::RgbImage;
use rayon::prelude::*;

use super::{
    Camera, DEFAULT_ALBEDO, LightSource, Lighting, MAX_SHININESS_LOG2, RenderObject, RenderOptions,
    Shading, Specular, SurfaceMaps,
};
use crate::mesh::Mesh;

/// `tri_id` of a pixel no triangle covers.
pub(super) const NO_TRIANGLE: u32 = u32::MAX;

type V3 = [f64; 3];

#[inline]
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// An object's geometry in the camera frame.
pub(super) struct ObjectFrame {
    /// One per mesh vertex.
    vertices: Vec<CamVertex>,
    /// Vertex normals rotated into the camera frame (only when shading and the mesh has one
    /// per vertex).
    normals_cam: Option<Vec<[f32; 3]>>,
}

/// A mesh vertex in the camera frame.
#[derive(Clone, Copy)]
struct CamVertex {
    /// Camera frame, metres.
    p: V3,
    /// `[x, y, 1/z]` (pixels, pixels, 1/metres) when in front of the near plane, else NaN;
    /// projected once, so faces sharing a vertex see bitwise-equal coordinates.
    screen: V3,
}

/// `[x, y, 1/z]` of a camera-frame point with z > 0.
#[inline]
fn project_point(camera: &Camera, p: V3) -> V3 {
    let k = &camera.intrinsics;
    let iz = 1.0 / p[2];
    [k.fx * p[0] * iz + k.cx, k.fy * p[1] * iz + k.cy, iz]
}

impl ObjectFrame {
    pub(super) fn new(object: &RenderObject, camera: &Camera, near_m: f64, color: bool) -> Self {
        let mesh = object.mesh;
        let vertices = mesh
            .vertices_m
            .iter()
            .map(|v| {
                let p = object.pose.transform(v);
                let screen = if p[2] >= near_m {
                    project_point(camera, p)
                } else {
                    [f64::NAN; 3]
                };
                CamVertex { p, screen }
            })
            .collect();
        let normals_cam = match &mesh.normals {
            Some(n) if color && n.len() == mesh.vertices_m.len() => Some(
                n.iter()
                    .map(|n| {
                        let r = object.pose.r * nalgebra::Vector3::from(*n);
                        [r[0] as f32, r[1] as f32, r[2] as f32]
                    })
                    .collect(),
            ),
            _ => None,
        };
        Self {
            vertices,
            normals_cam,
        }
    }
}

/// One projected (possibly clipped) triangle, ready to rasterise. Edge `k` runs between the
/// two vertices other than `k`; its oriented edge function is positive inside and
/// proportional to the screen-space barycentric of vertex `k`.
#[derive(Debug, Clone)]
pub(super) struct ScreenTri {
    /// Start of edge `k` (its lexicographically smaller end), pixels.
    ax: [f64; 3],
    ay: [f64; 3],
    /// Edge vector from that start, pixels, times +-1 so that the edge function is positive
    /// inside (an exact negation, so shared edges stay exactly antisymmetric).
    dx: [f64; 3],
    dy: [f64; 3],
    /// Whether a centre exactly on edge `k` is drawn (top-left rule).
    top_left: [bool; 3],
    /// 1 / z per vertex, 1/metres.
    inv_z: [f64; 3],
    /// Covered pixel range, inclusive, clamped to the image: `[u0, v0, u1, v1]`.
    pub(super) bbox: [u32; 4],
    /// Unit face normal, camera frame, turned towards the camera.
    normal: [f32; 3],
    /// Index into [`ObjectTris::clip_bary`] for a clipped triangle, [`UNCLIPPED`] otherwise.
    clip: u32,
    /// The mesh face it comes from.
    face: u32,
}

/// [`ScreenTri::clip`] of a triangle that is a whole mesh face.
const UNCLIPPED: u32 = u32::MAX;

/// The triangles of one object, in face order.
#[derive(Debug, Default)]
pub(super) struct ObjectTris {
    pub(super) tris: Vec<ScreenTri>,
    /// Per clipped triangle: the barycentrics of its three vertices in the original face
    /// (rows).
    clip_bary: Vec<[[f32; 3]; 3]>,
}

impl ScreenTri {
    /// Oriented edge function of edge `k` at pixel centre `(px, py)`; the raster loop
    /// computes the same expression in the same order.
    #[inline]
    fn edge(&self, k: usize, px: f64, py: f64) -> f64 {
        self.dx[k] * (py - self.ay[k]) - self.dy[k] * (px - self.ax[k])
    }

    /// The `py`-dependent part of the three edge functions, for [`Self::inside`].
    #[inline(always)]
    fn row_terms(&self, py: f64) -> [f64; 3] {
        [0, 1, 2].map(|k| self.dx[k] * (py - self.ay[k]))
    }

    /// The oriented edge functions at `(px, py)` (`r` = [`Self::row_terms`] of `py`) when the
    /// pixel centre is drawn by the top-left rule. Same arithmetic as [`Self::edge`].
    #[inline(always)]
    fn inside(&self, r: &[f64; 3], px: f64) -> Option<[f64; 3]> {
        let e = [0, 1, 2].map(|k| r[k] - self.dy[k] * (px - self.ax[k]));
        let ok = |k: usize| e[k] > 0.0 || (e[k] == 0.0 && self.top_left[k]);
        (ok(0) && ok(1) && ok(2)).then_some(e)
    }

    /// Perspective-correct z at a drawn pixel with edge functions `e` (1/z is affine in
    /// screen space); every z-buffer pass computes it here, so they agree bit for bit.
    #[inline(always)]
    fn depth(&self, [e0, e1, e2]: [f64; 3]) -> f32 {
        ((e0 + e1 + e2) / (e0 * self.inv_z[0] + e1 * self.inv_z[1] + e2 * self.inv_z[2])) as f32
    }

    /// Calls `f(x, y, e)` for every pixel of its box the triangle draws (row by row), with
    /// its edge functions `e`; for the per-object passes over a window ([`depth_window`],
    /// [`silhouette`]). [`raster_band`] keeps its own loop, clipped to its band.
    #[inline(always)]
    fn for_each_drawn(&self, mut f: impl FnMut(u32, u32, [f64; 3])) {
        for y in self.bbox[1]..=self.bbox[3] {
            let r = self.row_terms(f64::from(y));
            for x in self.bbox[0]..=self.bbox[2] {
                if let Some(e) = self.inside(&r, f64::from(x)) {
                    f(x, y, e);
                }
            }
        }
    }
}

/// A vertex during clipping: camera frame, its `[x, y, 1/z]` on screen (valid once in front
/// of the near plane) and its barycentrics in the original face.
#[derive(Clone, Copy)]
struct ClipVertex {
    p: V3,
    screen: V3,
    bary: [f64; 3],
}

/// Identity barycentrics of a face's own vertices.
const CORNERS: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Back-face culling, near clipping, projection and edge setup of every face of `mesh`.
pub(super) fn setup_triangles(
    camera: &Camera,
    frame: &ObjectFrame,
    mesh: &Mesh,
    options: &RenderOptions,
) -> ObjectTris {
    let verts = &frame.vertices;
    let near = options.near_m;
    let mut out = ObjectTris {
        tris: Vec::with_capacity(mesh.faces.len() / 2),
        clip_bary: Vec::new(),
    };
    for (fi, face) in mesh.faces.iter().enumerate() {
        let idx = face.map(|i| i as usize);
        if idx.iter().any(|&i| i >= verts.len()) {
            continue;
        }
        let cam = idx.map(|i| verts[i]);
        let p = cam.map(|v| v.p);
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        // The plane's offset along the view ray; the same for any point of the face, so the
        // test holds for faces partly or wholly behind the camera.
        let facing = dot(n, p[0]);
        if !facing.is_finite() || facing == 0.0 || n == [0.0; 3] {
            // Zero-area, non-finite, or seen edge-on (covers no pixel centre's interior).
            continue;
        }
        let back = facing > 0.0;
        if back && options.cull_back_faces {
            continue;
        }
        let face_normal = FaceNormal { n, back };
        let inside = p.map(|v| v[2] >= near);
        if inside == [true; 3] {
            let screen = cam.map(|v| v.screen);
            if let Some(t) = project(camera, &screen, &face_normal, UNCLIPPED, fi as u32) {
                out.tris.push(t);
            }
            continue;
        }
        if inside == [false; 3] {
            continue;
        }
        let cv = [0, 1, 2].map(|k| ClipVertex {
            p: p[k],
            screen: cam[k].screen,
            bary: CORNERS[k],
        });
        // Sutherland-Hodgman against z = near: 3 or 4 vertices, winding kept.
        let mut poly = [cv[0]; 4];
        let mut m = 0;
        for i in 0..3 {
            let (a, b) = (cv[i], cv[(i + 1) % 3]);
            let (ia, ib) = (inside[i], inside[(i + 1) % 3]);
            if ia {
                poly[m] = a;
                m += 1;
            }
            if ia != ib {
                // Always from the inside end, so a shared edge clips to the same point.
                let (vin, vout) = if ia { (a, b) } else { (b, a) };
                let t = (near - vin.p[2]) / (vout.p[2] - vin.p[2]);
                let lerp = |x: f64, y: f64| x + t * (y - x);
                let q = [lerp(vin.p[0], vout.p[0]), lerp(vin.p[1], vout.p[1]), near];
                poly[m] = ClipVertex {
                    p: q,
                    screen: project_point(camera, q),
                    bary: [0, 1, 2].map(|c| lerp(vin.bary[c], vout.bary[c])),
                };
                m += 1;
            }
        }
        debug_assert!(m == 3 || m == 4);
        let fans: &[[usize; 3]] = if m == 4 {
            &[[0, 1, 2], [0, 2, 3]]
        } else {
            &[[0, 1, 2]]
        };
        for f in fans {
            let tri = f.map(|k| poly[k]);
            let clip = out.clip_bary.len() as u32;
            let screen = tri.map(|v| v.screen);
            if let Some(t) = project(camera, &screen, &face_normal, clip, fi as u32) {
                out.tris.push(t);
                out.clip_bary.push(tri.map(|v| v.bary.map(|b| b as f32)));
            }
        }
    }
    out
}

/// A face's unnormalised right-hand normal (camera frame) and whether it faces away.
struct FaceNormal {
    n: V3,
    back: bool,
}

/// Sets up the edges of a projected triangle (all z >= near > 0); `None` when it has zero
/// screen area or covers no pixel centre of the image.
fn project(
    camera: &Camera,
    screen: &[V3; 3],
    face_normal: &FaceNormal,
    clip: u32,
    face: u32,
) -> Option<ScreenTri> {
    let x = screen.map(|v| v[0]);
    let y = screen.map(|v| v[1]);
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let (xmin, xmax) = (x[0].min(x[1]).min(x[2]), x[0].max(x[1]).max(x[2]));
    let (ymin, ymax) = (y[0].min(y[1]).min(y[2]), y[0].max(y[1]).max(y[2]));
    let (u0, u1) = (xmin.ceil().max(0.0), xmax.floor().min(w - 1.0));
    let (v0, v1) = (ymin.ceil().max(0.0), ymax.floor().min(h - 1.0));
    // Negated so that NaN rejects too.
    if !(u0 <= u1 && v0 <= v1) {
        return None;
    }
    let area = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]);
    if area == 0.0 || !area.is_finite() {
        return None;
    }
    let orient = area.signum();
    let n = face_normal.n;
    let s = if face_normal.back { -1.0 } else { 1.0 } / dot(n, n).sqrt();
    let mut t = ScreenTri {
        ax: [0.0; 3],
        ay: [0.0; 3],
        dx: [0.0; 3],
        dy: [0.0; 3],
        top_left: [false; 3],
        inv_z: screen.map(|v| v[2]),
        bbox: [u0 as u32, v0 as u32, u1 as u32, v1 as u32],
        normal: n.map(|c| (c * s) as f32),
        clip,
        face,
    };
    for e in 0..3 {
        let (i, j) = ((e + 1) % 3, (e + 2) % 3);
        // E_ij(p) = (xj - xi)(py - yi) - (yj - yi)(px - xi) is positive inside for a
        // counter-clockwise (area > 0) triangle; compute it from the smaller end.
        let swap = x[j] < x[i] || (x[j] == x[i] && y[j] < y[i]);
        let (a, b) = if swap { (j, i) } else { (i, j) };
        let sign = if swap { -orient } else { orient };
        t.ax[e] = x[a];
        t.ay[e] = y[a];
        t.dx[e] = sign * (x[b] - x[a]);
        t.dy[e] = sign * (y[b] - y[a]);
        // Inward gradient (A, B) = (-dy, dx): left edge A > 0, top edge A = 0 and B > 0.
        t.top_left[e] = t.dy[e] < 0.0 || (t.dy[e] == 0.0 && t.dx[e] > 0.0);
    }
    Some(t)
}

/// All objects' triangles, addressed by one global index (object by object, in order).
#[derive(Debug)]
pub(super) struct SceneTris {
    objects: Vec<ObjectTris>,
    /// Global index of each object's first triangle.
    offsets: Vec<u32>,
}

impl SceneTris {
    pub(super) fn new(objects: Vec<ObjectTris>) -> Self {
        let mut offsets = Vec::with_capacity(objects.len());
        let mut n = 0u32;
        for o in &objects {
            offsets.push(n);
            n += o.tris.len() as u32;
        }
        Self { objects, offsets }
    }

    /// Every triangle with its global index, in drawing order.
    pub(super) fn iter(&self) -> impl Iterator<Item = (u32, &ScreenTri)> {
        self.objects
            .iter()
            .zip(&self.offsets)
            .flat_map(|(o, &off)| {
                o.tris
                    .iter()
                    .enumerate()
                    .map(move |(i, t)| (off + i as u32, t))
            })
    }

    /// The object index and triangle of global index `g`.
    #[inline]
    fn locate(&self, g: u32) -> (usize, &ScreenTri) {
        let obj = self.offsets.partition_point(|&o| o <= g) - 1;
        (
            obj,
            &self.objects[obj].tris[(g - self.offsets[obj]) as usize],
        )
    }
}

/// One band of rows of the frame buffers.
pub(super) struct Band<'a> {
    /// First image row of the band.
    pub(super) y0: u32,
    pub(super) width: u32,
    pub(super) depth: &'a mut [f32],
    pub(super) instance: &'a mut [u16],
    pub(super) tri_id: &'a mut [u32],
}

/// Z-buffers the triangles `bin` (indices into `tris`, in drawing order) into `band`.
pub(super) fn raster_band(
    tris: &SceneTris,
    bin: &[u32],
    instance_ids: &[u16],
    band: Band,
    write_ids: bool,
) {
    let w = band.width as usize;
    if w == 0 {
        return;
    }
    let rows = (band.depth.len() / w) as u32;
    let y_last = band.y0 + rows - 1;
    for &ti in bin {
        let (obj, t) = tris.locate(ti);
        let inst = instance_ids[obj];
        let (ys, ye) = (t.bbox[1].max(band.y0), t.bbox[3].min(y_last));
        for y in ys..=ye {
            let r = t.row_terms(f64::from(y));
            let row = (y - band.y0) as usize * w;
            for x in t.bbox[0]..=t.bbox[2] {
                let Some(e) = t.inside(&r, f64::from(x)) else {
                    continue;
                };
                let z = t.depth(e);
                let i = row + x as usize;
                if z < band.depth[i] {
                    band.depth[i] = z;
                    band.instance[i] = inst;
                    if write_ids {
                        band.tri_id[i] = ti;
                    }
                }
            }
        }
    }
}

/// The union of the triangles' boxes `[x_min, y_min, x_max, y_max]` (inclusive); `None`
/// without triangles.
fn covered_box(tris: &[ScreenTri]) -> Option<[u32; 4]> {
    let first = tris.first()?;
    Some(tris.iter().fold(first.bbox, |r, t| {
        [
            r[0].min(t.bbox[0]),
            r[1].min(t.bbox[1]),
            r[2].max(t.bbox[2]),
            r[3].max(t.bbox[3]),
        ]
    }))
}

/// The z-buffer of `tris` alone (drawing order, strictly nearer wins, as [`raster_band`])
/// over the union of their boxes: that box `[x_min, y_min, x_max, y_max]` (inclusive) and
/// its depths row by row, `f32::INFINITY` where nothing was drawn.
pub(super) fn depth_window(tris: &[ScreenTri]) -> Option<([u32; 4], Vec<f32>)> {
    let region = covered_box(tris)?;
    let rw = (region[2] - region[0] + 1) as usize;
    let rh = (region[3] - region[1] + 1) as usize;
    let mut depth = vec![f32::INFINITY; rw * rh];
    for t in tris {
        t.for_each_drawn(|x, y, e| {
            let z = t.depth(e);
            let i = (y - region[1]) as usize * rw + (x - region[0]) as usize;
            if z < depth[i] {
                depth[i] = z;
            }
        });
    }
    Some((region, depth))
}

/// The union of the pixels `tris` cover (no depth test): its box `[x_min, y_min, x_max,
/// y_max]` (inclusive) and pixel count; the coverage buffer spans only the triangles' box.
pub(super) fn silhouette(tris: &[ScreenTri]) -> Option<([u32; 4], u64)> {
    let region = covered_box(tris)?;
    let rw = (region[2] - region[0] + 1) as usize;
    let rh = (region[3] - region[1] + 1) as usize;
    let mut mask = vec![false; rw * rh];
    for t in tris {
        t.for_each_drawn(|x, y, _| {
            mask[(y - region[1]) as usize * rw + (x - region[0]) as usize] = true;
        });
    }
    let mut count = 0u64;
    let mut b: Option<[u32; 4]> = None;
    for (y, row) in mask.chunks_exact(rw).enumerate() {
        let n = row.iter().filter(|&&m| m).count();
        if n == 0 {
            continue;
        }
        count += n as u64;
        let x0 = row.iter().position(|&m| m).unwrap_or(0) as u32 + region[0];
        let x1 = row.iter().rposition(|&m| m).unwrap_or(0) as u32 + region[0];
        let y = y as u32 + region[1];
        b = Some(match b {
            None => [x0, y, x1, y],
            Some([a, b0, c, _]) => [a.min(x0), b0, c.max(x1), y],
        });
    }
    b.map(|b| (b, count))
}

/// Normalises `v`; `None` for a zero or non-finite vector.
fn normalize3(v: [f32; 3]) -> Option<[f32; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 0.0 && n.is_finite()).then(|| [v[0] / n, v[1] / n, v[2] / n])
}

/// [`normalize3`] with one division instead of three: the same direction to within an ulp
/// per component, for the per-pixel light and view directions of the randomised lighting
/// (the plain look's per-pixel normals keep [`normalize3`], so it renders bit for bit as
/// before).
#[inline]
fn normalize3_by_reciprocal(v: [f32; 3]) -> Option<[f32; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 0.0 && n.is_finite()).then(|| {
        let r = 1.0 / n;
        [v[0] * r, v[1] * r, v[2] * r]
    })
}

/// `x.floor()` for the texel coordinates (|x| < 2^31 or NaN, where it gives 0 and the lookup
/// is NaN either way), without the libm call `floor` is on the baseline x86-64 target: it was
/// one call per channel-pixel of every textured surface.
#[inline]
fn floor_f32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

/// Bilinear lookup at OBJ texture coordinates (u right, v up); UVs outside `[0, 1]` repeat,
/// neighbours clamp at the border. Returns RGB in 0..255.
pub(crate) fn sample_texture(img: &RgbImage, uv: [f32; 2]) -> [f32; 3] {
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        return DEFAULT_ALBEDO.map(f32::from);
    }
    let wrap = |c: f32| {
        if (0.0..=1.0).contains(&c) {
            c
        } else {
            c.rem_euclid(1.0)
        }
    };
    let x = wrap(uv[0]) * w as f32 - 0.5;
    let y = (1.0 - wrap(uv[1])) * h as f32 - 0.5;
    let (x0, y0) = (floor_f32(x), floor_f32(y));
    let (fx, fy) = (x - x0, y - y0);
    let clamp = |c: f32, n: u32| (c.max(0.0) as u32).min(n - 1);
    let (xa, xb) = (clamp(x0, w), clamp(x0 + 1.0, w));
    let (ya, yb) = (clamp(y0, h), clamp(y0 + 1.0, h));
    let raw = img.as_raw();
    let px = |x: u32, y: u32| {
        let i = 3 * (y as usize * w as usize + x as usize);
        [raw[i], raw[i + 1], raw[i + 2]].map(f32::from)
    };
    let (p00, p10, p01, p11) = (px(xa, ya), px(xb, ya), px(xa, yb), px(xb, yb));
    let mut c = [0.0; 3];
    for k in 0..3 {
        let top = p00[k] + fx * (p10[k] - p00[k]);
        let bottom = p01[k] + fx * (p11[k] - p01[k]);
        c[k] = top + fy * (bottom - top);
    }
    c
}

/// Rec. 601 luma weights, for [`SurfaceMaps::albedo_luma`].
const LUMA_WEIGHTS: [f32; 3] = [0.299, 0.587, 0.114];

/// A lamp ready for the shader: unit direction or position, and colour.
#[derive(Clone, Copy)]
enum PreparedSource {
    Directional([f32; 3]),
    Point([f32; 3]),
}

/// [`Lighting`] normalised once per frame.
struct PreparedLighting<'a> {
    ambient: [f32; 3],
    lamps: Vec<(PreparedSource, [f32; 3])>,
    specular: &'a [Specular],
    /// Whether any pixel needs its camera-frame position (point lights or highlights).
    needs_position: bool,
}

impl<'a> PreparedLighting<'a> {
    fn new(lighting: &'a Lighting) -> Self {
        let lamps: Vec<(PreparedSource, [f32; 3])> = lighting
            .lamps
            .iter()
            .map(|lamp| {
                let source = match lamp.source {
                    LightSource::Directional { direction_cam } => PreparedSource::Directional(
                        normalize3(direction_cam.map(|c| c as f32)).unwrap_or([0.0; 3]),
                    ),
                    LightSource::Point { position_cam } => {
                        PreparedSource::Point(position_cam.map(|c| c as f32))
                    }
                };
                (source, lamp.color)
            })
            .collect();
        let highlights = lighting.specular.iter().any(|s| s.strength > 0.0);
        let points = lamps
            .iter()
            .any(|(s, _)| matches!(s, PreparedSource::Point(_)));
        Self {
            ambient: lighting.ambient,
            lamps,
            specular: &lighting.specular,
            needs_position: highlights || points,
        }
    }
}

/// One image row of the shading pass: its index, RGB bytes, and albedo-luma and highlight
/// rows (empty without surface maps).
type ShadeRow<'a> = (usize, (&'a mut [u8], (&'a mut [u8], &'a mut [u8])));

/// A shaded pixel: colour, albedo luma and highlight level.
struct Shaded {
    rgb: [u8; 3],
    albedo_luma: u8,
    specular: u8,
}

/// Shades every pixel whose `tri_id` names a triangle: albedo x (ambient + sum of lamp colour
/// x max(0, n . l)) plus the object's highlight; background black. Returns the image and,
/// when `options.surface_maps`, the albedo and highlight maps.
pub(super) fn shade(
    camera: &Camera,
    tris: &SceneTris,
    frames: &[ObjectFrame],
    objects: &[RenderObject],
    tri_id: &[u32],
    lighting: &Lighting,
    options: &RenderOptions,
) -> (RgbImage, Option<SurfaceMaps>) {
    let (w, h) = (camera.width, camera.height);
    let n_px = w as usize * h as usize;
    let mut buf = vec![0u8; n_px * 3];
    let maps = options.surface_maps;
    let (mut luma, mut spec) = if maps {
        (vec![0u8; n_px], vec![0u8; n_px])
    } else {
        (Vec::new(), Vec::new())
    };
    let lighting = PreparedLighting::new(lighting);
    let shade_row = |(y, (row, (luma_row, spec_row))): ShadeRow| {
        let py = y as f64;
        let ids = &tri_id[y * w as usize..(y + 1) * w as usize];
        for (x, &ti) in ids.iter().enumerate() {
            if ti == NO_TRIANGLE {
                continue;
            }
            let (obj, t) = tris.locate(ti);
            let px = x as f64;
            let wk = [0, 1, 2].map(|k| t.edge(k, px, py) * t.inv_z[k]);
            let s = wk[0] + wk[1] + wk[2];
            if s == 0.0 || !s.is_finite() {
                continue;
            }
            let bk = wk.map(|v| (v / s) as f32);
            let beta = if t.clip == UNCLIPPED {
                bk
            } else {
                let cb = &tris.objects[obj].clip_bary[t.clip as usize];
                [0, 1, 2].map(|i| bk[0] * cb[0][i] + bk[1] * cb[1][i] + bk[2] * cb[2][i])
            };
            let specular = lighting.specular.get(obj).copied();
            let c = shade_pixel(t, &beta, &objects[obj], &frames[obj], &lighting, specular);
            row[3 * x..3 * x + 3].copy_from_slice(&c.rgb);
            if maps {
                luma_row[x] = c.albedo_luma;
                spec_row[x] = c.specular;
            }
        }
    };
    let row_len = 3 * w as usize;
    // Without maps the map rows are empty slices, one per image row.
    let map_len = if maps { w as usize } else { 0 };
    if row_len > 0 {
        let empty = || (0..h).map(|_| <&mut [u8]>::default()).collect::<Vec<_>>();
        let (luma_rows, spec_rows): (Vec<&mut [u8]>, Vec<&mut [u8]>) = if maps {
            (
                luma.chunks_mut(map_len).collect(),
                spec.chunks_mut(map_len).collect(),
            )
        } else {
            (empty(), empty())
        };
        let rows = luma_rows.into_iter().zip(spec_rows);
        if options.parallel {
            buf.par_chunks_mut(row_len)
                .zip(rows.collect::<Vec<_>>())
                .enumerate()
                .for_each(shade_row);
        } else {
            buf.chunks_mut(row_len)
                .zip(rows)
                .enumerate()
                .for_each(shade_row);
        }
    }
    let rgb = RgbImage::from_raw(w, h, buf).unwrap_or_else(|| RgbImage::new(w, h));
    let surface = maps.then_some(SurfaceMaps {
        albedo_luma: luma,
        specular: spec,
    });
    (rgb, surface)
}

/// `x^(2^k)` by `k` squarings.
#[inline]
fn pow_2k(mut x: f32, k: u8) -> f32 {
    for _ in 0..k.min(MAX_SHININESS_LOG2) {
        x *= x;
    }
    x
}

/// The colour of one pixel of triangle `t` at original-face barycentrics `beta`.
fn shade_pixel(
    t: &ScreenTri,
    beta: &[f32; 3],
    object: &RenderObject,
    frame: &ObjectFrame,
    lighting: &PreparedLighting,
    specular: Option<Specular>,
) -> Shaded {
    let mesh = object.mesh;
    let face = mesh.faces[t.face as usize].map(|i| i as usize);
    let mix3 = |a: [[f32; 3]; 3]| {
        [0, 1, 2].map(|c| beta[0] * a[0][c] + beta[1] * a[1][c] + beta[2] * a[2][c])
    };
    let vertex_colors = || match &mesh.colors {
        Some(c) if c.len() == mesh.vertices_m.len() => mix3(face.map(|i| c[i].map(f32::from))),
        _ => DEFAULT_ALBEDO.map(f32::from),
    };
    let albedo = match object.shading {
        Shading::Flat(c) => c.map(f32::from),
        Shading::VertexColors => vertex_colors(),
        Shading::Texture(img) => match &mesh.uvs {
            Some(uv) if uv.len() == mesh.vertices_m.len() => {
                let [a, b, c] = face.map(|i| uv[i]);
                let u = beta[0] * a[0] + beta[1] * b[0] + beta[2] * c[0];
                let v = beta[0] * a[1] + beta[1] * b[1] + beta[2] * c[1];
                sample_texture(img, [u, v])
            }
            _ => vertex_colors(),
        },
    };
    // The face normal, turned towards the camera.
    let nf = t.normal;
    let n = match &frame.normals_cam {
        Some(nc) => match normalize3(mix3(face.map(|i| nc[i]))) {
            // Keep the interpolated normal on the camera side of the face.
            Some(n) if n[0] * nf[0] + n[1] * nf[1] + n[2] * nf[2] < 0.0 => n.map(|c| -c),
            Some(n) => n,
            None => nf,
        },
        None => nf,
    };
    // Camera-frame position of the pixel (only when a point light or a highlight needs it).
    let p = if lighting.needs_position {
        let v = face.map(|i| {
            frame
                .vertices
                .get(i)
                .map_or([0.0; 3], |v| v.p.map(|c| c as f32))
        });
        mix3(v)
    } else {
        [0.0; 3]
    };
    let highlight = specular.filter(|s| s.strength > 0.0);
    let view = if highlight.is_some() {
        normalize3_by_reciprocal(p.map(|c| -c)).unwrap_or([0.0, 0.0, -1.0])
    } else {
        [0.0; 3]
    };
    let dot3 = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let n_view = dot3(n, view);
    let mut k = lighting.ambient;
    let mut spec = [0.0f32; 3];
    for &(source, color) in &lighting.lamps {
        let l = match source {
            PreparedSource::Directional(l) => l,
            PreparedSource::Point(q) => {
                normalize3_by_reciprocal([q[0] - p[0], q[1] - p[1], q[2] - p[2]])
                    .unwrap_or([0.0; 3])
            }
        };
        let n_light = dot3(n, l);
        let lambert = n_light.max(0.0);
        for c in 0..3 {
            k[c] += color[c] * lambert;
        }
        // n . h with h = (l + v) / |l + v|, without normalising h itself.
        let half_len2 = || {
            let half = [l[0] + view[0], l[1] + view[1], l[2] + view[2]];
            Some(dot3(half, half)).filter(|&q| q > 0.0 && q.is_finite())
        };
        if let Some(s) = highlight
            && lambert > 0.0
            && let Some(q) = half_len2()
        {
            let nh = ((n_light + n_view) / q.sqrt()).max(0.0);
            let f = s.strength * pow_2k(nh, s.shininess_log2);
            for c in 0..3 {
                spec[c] += f * color[c];
            }
        }
    }
    // Round half up; `as` saturates to 0..=255.
    let specular_levels = spec.map(|v| v * 255.0);
    let rgb = [0, 1, 2].map(|c| (albedo[c] * k[c] + specular_levels[c] + 0.5) as u8);
    let luma =
        LUMA_WEIGHTS[0] * albedo[0] + LUMA_WEIGHTS[1] * albedo[1] + LUMA_WEIGHTS[2] * albedo[2];
    let peak = specular_levels[0]
        .max(specular_levels[1])
        .max(specular_levels[2]);
    Shaded {
        rgb,
        albedo_luma: (luma + 0.5) as u8,
        specular: (peak + 0.5) as u8,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalising_by_the_reciprocal_stays_within_an_ulp_of_dividing() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let t = i as f32 * 0.0137;
            let v = [
                t.sin() * 3.0 + 0.01,
                (2.0 * t).cos() * 0.02,
                1.0 + t.cos() * 40.0,
            ];
            let (a, b) = (normalize3(v).unwrap(), normalize3_by_reciprocal(v).unwrap());
            for c in 0..3 {
                worst = worst.max((a[c] - b[c]).abs());
            }
        }
        assert!(worst <= 2.0 * f32::EPSILON, "{worst}");
        for v in [[0.0; 3], [f32::NAN, 0.0, 1.0], [f32::INFINITY, 0.0, 0.0]] {
            assert_eq!(normalize3_by_reciprocal(v), None, "{v:?}");
        }
    }

    #[test]
    fn floor_f32_equals_floor_on_texel_coordinates() {
        let mut x = -3.0f32;
        while x < 3.0 {
            assert_eq!(floor_f32(x), x.floor(), "{x}");
            x += 0.001_37;
        }
        for x in [-0.5, -0.0, 0.0, 1.0, -1.0, 1023.5, 65_536.75, -65_536.75] {
            assert_eq!(floor_f32(x), x.floor(), "{x}");
        }
    }
}
