//! Hand-checked rasteriser cases: exact pixel sets, the fill rule, analytic plane depth,
//! occlusion, culling, near clipping, texture orientation and shading.

use cfpose_geom::{Intrinsics, Pose};
use image::{Rgb, RgbImage};

use super::*;

/// Tolerance on rendered vs analytic plane depth (the 1e-5 m).
const DEPTH_TOLERANCE_M: f64 = 1e-5;
/// Pixel centres closer than this (in barycentric units) to an edge are not compared with the
/// ray-cast reference.
const EDGE_MARGIN: f64 = 1e-6;

/// A camera with fx = fy = 1 and the principal point at the origin: a point (X, Y, 1)
/// projects to pixel (X, Y) exactly.
fn unit_camera(width: u32, height: u32) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
        },
        width,
        height,
    }
}

fn vga_camera() -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fx: 500.0,
            fy: 510.0,
            cx: 319.5,
            cy: 239.5,
        },
        width: 640,
        height: 480,
    }
}

fn mesh(vertices_m: Vec<[f64; 3]>, faces: Vec<[u32; 3]>) -> Mesh {
    Mesh {
        vertices_m,
        faces,
        ..Mesh::default()
    }
}

/// An axis-aligned square `[x0, x1] x [y0, y1]` at depth 1 (pixel units under
/// [`unit_camera`]), front-facing, as two triangles sharing the (x0, y0)-(x1, y1) diagonal.
fn square(x0: f64, y0: f64, x1: f64, y1: f64, z: f64) -> Mesh {
    mesh(
        vec![
            [x0 * z, y0 * z, z],
            [x0 * z, y1 * z, z],
            [x1 * z, y1 * z, z],
            [x1 * z, y0 * z, z],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
}

fn object(mesh: &Mesh, instance_id: u16) -> RenderObject<'_> {
    RenderObject {
        mesh,
        pose: Pose::identity(),
        shading: Shading::Flat([200, 100, 50]),
        instance_id,
    }
}

fn depth_only() -> RenderOptions {
    RenderOptions {
        color: false,
        ..RenderOptions::default()
    }
}

fn draw(camera: &Camera, objects: &[RenderObject], options: &RenderOptions) -> RenderOutput {
    render(camera, objects, &Light::default(), options)
}

#[test]
fn square_10x10_covers_exactly_its_100_pixels() {
    // Corners on pixel centres: the top-left rule keeps the left column (x = 2) and the top row
    // (y = 3) and drops x = 12 and y = 13.
    let cam = unit_camera(20, 20);
    let sq = square(2.0, 3.0, 12.0, 13.0, 1.0);
    let out = draw(&cam, &[object(&sq, 7)], &depth_only());
    assert_eq!(out.pixel_count(7), 100);
    assert_eq!(out.bbox_xywh(7), Some([2, 3, 9, 9]));
    for v in 0..20 {
        for u in 0..20 {
            let i = v * 20 + u;
            let want = (2..12).contains(&u) && (3..13).contains(&v);
            assert_eq!(out.instance[i] == 7, want, "pixel ({u}, {v})");
            assert_eq!(out.depth_m[i], if want { 1.0 } else { 0.0 });
        }
    }
    // Off-grid corners: centres 3..=11 in x (2.5 is not a centre), 4..=12 in y.
    let sq = square(2.5, 3.2, 11.7, 12.9, 1.0);
    let out = draw(&cam, &[object(&sq, 1)], &depth_only());
    assert_eq!(out.pixel_count(1), 9 * 9);
    assert_eq!(out.bbox_xywh(1), Some([3, 4, 8, 8]));
    assert_eq!(out.bbox_xywh(2), None);
}

/// How many of the triangles of `m`, each rendered alone, cover each pixel.
fn coverage(cam: &Camera, m: &Mesh, options: &RenderOptions) -> Vec<u32> {
    let mut count = vec![0u32; (cam.width * cam.height) as usize];
    for f in &m.faces {
        let single = Mesh {
            faces: vec![*f],
            ..m.clone()
        };
        let out = draw(cam, &[object(&single, 1)], options);
        for (c, &i) in count.iter_mut().zip(&out.instance) {
            *c += u32::from(i == 1);
        }
    }
    count
}

#[test]
fn shared_edges_are_drawn_exactly_once() {
    // A fan of 8 triangles tiling the square [2, 18]^2 around an inner vertex; internal edges
    // pass through many pixel centres. Every one of the 256 pixels is covered exactly once.
    let cam = unit_camera(20, 20);
    for centre in [[10.0, 10.0], [7.3, 11.6]] {
        let ring = [
            [2.0, 2.0],
            [2.0, 10.0],
            [2.0, 18.0],
            [10.0, 18.0],
            [18.0, 18.0],
            [18.0, 10.0],
            [18.0, 2.0],
            [10.0, 2.0],
        ];
        let mut verts = vec![[centre[0], centre[1], 1.0]];
        verts.extend(ring.iter().map(|p| [p[0], p[1], 1.0]));
        let faces = (0..8u32).map(|k| [0, 1 + k, 1 + (k + 1) % 8]).collect();
        let fan = mesh(verts, faces);
        let opts = RenderOptions {
            cull_back_faces: false,
            ..depth_only()
        };
        let cov = coverage(&cam, &fan, &opts);
        for v in 0..20 {
            for u in 0..20 {
                let want = u32::from((2..18).contains(&u) && (2..18).contains(&v));
                assert_eq!(cov[v * 20 + u], want, "centre {centre:?} pixel ({u}, {v})");
            }
        }
    }
    // The two halves of a square share the diagonal: disjoint, and together the full square.
    let cov = coverage(&cam, &square(2.0, 3.0, 12.0, 13.0, 1.0), &depth_only());
    assert!(cov.iter().all(|&c| c <= 1));
    assert_eq!(cov.iter().sum::<u32>(), 100);
}

#[test]
fn slanted_plane_depth_matches_the_analytic_plane() {
    // The plane z = 1.5 + X, seen from x = -0.5 (z = 1) to x = 0.5 (z = 2).
    let cam = vga_camera();
    let quad = mesh(
        vec![
            [-0.5, -0.4, 1.0],
            [-0.5, 0.4, 1.0],
            [0.5, 0.4, 2.0],
            [0.5, -0.4, 2.0],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    let out = draw(&cam, &[object(&quad, 1)], &depth_only());
    let k = cam.intrinsics;
    let mut drawn = 0;
    for v in 0..480 {
        for u in 0..640 {
            let z = f64::from(out.depth_m[v * 640 + u]);
            if z == 0.0 {
                continue;
            }
            drawn += 1;
            let want = 1.5 / (1.0 - (u as f64 - k.cx) / k.fx);
            assert!(
                (z - want).abs() < DEPTH_TOLERANCE_M,
                "({u}, {v}): {z} vs {want}"
            );
        }
    }
    assert!(drawn > 50_000, "{drawn}");
}

#[test]
fn nearer_quad_wins_in_either_order() {
    let cam = unit_camera(20, 20);
    let near = square(2.0, 2.0, 12.0, 12.0, 1.0);
    let far = square(6.0, 6.0, 16.0, 16.0, 2.0);
    for order in [[(&near, 1), (&far, 2)], [(&far, 2), (&near, 1)]] {
        let objs: Vec<_> = order.iter().map(|&(m, id)| object(m, id)).collect();
        let out = draw(&cam, &objs, &RenderOptions::default());
        assert_eq!(out.pixel_count(1), 100);
        assert_eq!(out.pixel_count(2), 100 - 36);
        let i = 8 * 20 + 8;
        assert_eq!((out.instance[i], out.depth_m[i]), (1, 1.0));
        let i = 14 * 20 + 14;
        assert_eq!((out.instance[i], out.depth_m[i]), (2, 2.0));
        let rgb = out.rgb.as_ref().map(|im| *im.get_pixel(0, 0));
        assert_eq!(rgb, Some(Rgb([0, 0, 0])), "background is black");
    }
}

#[test]
fn back_faces_are_culled_only_when_asked() {
    let cam = unit_camera(20, 20);
    let mut back = square(2.0, 3.0, 12.0, 13.0, 1.0);
    for f in &mut back.faces {
        f.swap(1, 2);
    }
    let light = Light {
        direction_cam: [0.0, 0.0, -1.0],
        ambient: 0.0,
        diffuse: 1.0,
    };
    let out = render(&cam, &[object(&back, 1)], &light, &RenderOptions::default());
    assert_eq!(out.pixel_count(1), 0);
    let opts = RenderOptions {
        cull_back_faces: false,
        ..RenderOptions::default()
    };
    let out = render(&cam, &[object(&back, 1)], &light, &opts);
    assert_eq!(out.pixel_count(1), 100);
    // Shaded with the normal turned towards the camera: fully lit by a head light.
    let rgb = out.rgb.as_ref().map(|im| *im.get_pixel(5, 5));
    assert_eq!(rgb, Some(Rgb([200, 100, 50])));
}

/// Ray-casts pixel (u, v) against triangle `p`: `Some((z, min barycentric))` when the ray
/// hits the triangle's plane at z >= `near`.
fn ray_cast(k: &Intrinsics, u: f64, v: f64, p: &[[f64; 3]; 3], near: f64) -> Option<(f64, f64)> {
    let d = [(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0];
    let e1 = raster_sub(p[1], p[0]);
    let e2 = raster_sub(p[2], p[0]);
    let n = raster_cross(e1, e2);
    let denom = raster_dot(n, d);
    if denom == 0.0 {
        return None;
    }
    let z = raster_dot(n, p[0]) / denom; // the ray point at parameter z has depth z
    if z < near {
        return None;
    }
    let x = d.map(|c| c * z);
    // Barycentrics by sub-areas projected along the normal.
    let area = raster_dot(n, n);
    let b1 = raster_dot(n, raster_cross(raster_sub(x, p[0]), e2)) / area;
    let b2 = raster_dot(n, raster_cross(e1, raster_sub(x, p[0]))) / area;
    Some((z, (1.0 - b1 - b2).min(b1).min(b2)))
}

fn raster_sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn raster_cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn raster_dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[test]
fn triangles_crossing_the_near_plane_draw_only_what_is_in_front() {
    let cam = vga_camera();
    let k = cam.intrinsics;
    let near = 0.01;
    let cases: [[[f64; 3]; 3]; 4] = [
        // One vertex behind the camera (clips to a quad), two behind (clips to a triangle).
        [[-1.0, -0.5, 2.0], [0.0, 1.0, -1.0], [1.0, -0.5, 2.0]],
        [[-1.0, -0.5, 2.0], [0.0, 1.0, -1.0], [0.8, -0.3, -0.5]],
        // A floor plane passing under and behind the camera.
        [[-3.0, 0.3, -2.0], [3.0, 0.3, 5.0], [3.0, 0.3, -2.0]],
        // Entirely in front, for the reference itself.
        [[-0.3, -0.2, 1.0], [0.0, 0.3, 1.5], [0.3, -0.2, 2.0]],
    ];
    for (c, tri) in cases.iter().enumerate() {
        let m = mesh(tri.to_vec(), vec![[0, 1, 2]]);
        let opts = RenderOptions {
            cull_back_faces: false,
            near_m: near,
            ..depth_only()
        };
        let out = draw(&cam, &[object(&m, 1)], &opts);
        let mut drawn = 0;
        for v in 0..480 {
            for u in 0..640 {
                let i = v * 640 + u;
                let z = f64::from(out.depth_m[i]);
                assert!(z.is_finite() && (z == 0.0 || z >= near * (1.0 - 1e-6)));
                assert_eq!(z > 0.0, out.instance[i] == 1);
                drawn += usize::from(z > 0.0);
                match ray_cast(&k, u as f64, v as f64, tri, near) {
                    Some((_, m)) if m.abs() < EDGE_MARGIN => {}
                    Some((zr, m)) if m > 0.0 => {
                        assert!(z > 0.0, "case {c}: ({u}, {v}) not drawn");
                        assert!((z - zr).abs() < DEPTH_TOLERANCE_M * zr.max(1.0), "case {c}");
                    }
                    _ => assert_eq!(z, 0.0, "case {c}: ({u}, {v}) drawn"),
                }
            }
        }
        assert!(drawn > 1000, "case {c}: {drawn}");
    }
    // Wholly behind the near plane: nothing.
    let m = mesh(
        vec![[-1.0, -1.0, -1.0], [1.0, -1.0, 0.005], [0.0, 1.0, -2.0]],
        vec![[0, 1, 2]],
    );
    let out = draw(&cam, &[object(&m, 1)], &depth_only());
    assert_eq!(out.pixel_count(1), 0);
    assert!(out.depth_m.iter().all(|&z| z == 0.0));
}

#[test]
fn degenerate_and_broken_faces_are_skipped() {
    let cam = unit_camera(20, 20);
    let m = mesh(
        vec![
            [2.0, 2.0, 1.0],
            [8.0, 8.0, 1.0],
            [14.0, 14.0, 1.0],
            [5.0, f64::NAN, 1.0],
        ],
        vec![[0, 1, 2], [0, 0, 1], [0, 1, 3], [0, 1, 9]],
    );
    let out = draw(&cam, &[object(&m, 1)], &RenderOptions::default());
    assert_eq!(out.pixel_count(1), 0);
}

#[test]
fn texture_lookup_is_v_up() {
    // Texels: top row red, green; bottom row blue, white. OBJ v = 1 is the image's top row.
    let mut tex = RgbImage::new(2, 2);
    tex.put_pixel(0, 0, Rgb([255, 0, 0]));
    tex.put_pixel(1, 0, Rgb([0, 255, 0]));
    tex.put_pixel(0, 1, Rgb([0, 0, 255]));
    tex.put_pixel(1, 1, Rgb([255, 255, 255]));
    let cam = unit_camera(20, 20);
    let mut sq = square(2.0, 3.0, 12.0, 13.0, 1.0);
    // Screen top-left (x0, y0) gets uv (0, 1); y grows downwards, v upwards.
    sq.uvs = Some(vec![[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]);
    let obj = RenderObject {
        shading: Shading::Texture(&tex),
        ..object(&sq, 1)
    };
    let light = Light {
        direction_cam: [0.0, 0.0, -1.0],
        ambient: 1.0,
        diffuse: 0.0,
    };
    let out = render(&cam, &[obj], &light, &RenderOptions::default());
    let Some(rgb) = out.rgb else {
        panic!("no colour")
    };
    assert_eq!(rgb.get_pixel(2, 3).0, [255, 0, 0]);
    assert_eq!(rgb.get_pixel(11, 3).0, [0, 255, 0]);
    assert_eq!(rgb.get_pixel(2, 12).0, [0, 0, 255]);
    assert_eq!(rgb.get_pixel(11, 12).0, [255, 255, 255]);
    // Bilinear in between: the centre of the square mixes all four.
    let c = rgb.get_pixel(7, 8).0;
    assert!(c.iter().all(|&v| v > 60 && v < 200), "{c:?}");
}

#[test]
fn vertex_colours_are_interpolated_perspective_correctly() {
    // The slanted plane z = 1.5 + X with red 255 at X = -0.5 and 0 at X = 0.5: red is linear in
    // X = z - 1.5, not in screen x.
    let cam = vga_camera();
    let mut quad = mesh(
        vec![
            [-0.5, -0.4, 1.0],
            [-0.5, 0.4, 1.0],
            [0.5, 0.4, 2.0],
            [0.5, -0.4, 2.0],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    quad.colors = Some(vec![[255, 0, 0], [255, 0, 0], [0, 0, 0], [0, 0, 0]]);
    let obj = RenderObject {
        shading: Shading::VertexColors,
        ..object(&quad, 1)
    };
    let light = Light {
        direction_cam: [0.0, 0.0, -1.0],
        ambient: 1.0,
        diffuse: 0.0,
    };
    let out = render(&cam, &[obj], &light, &RenderOptions::default());
    let Some(rgb) = &out.rgb else {
        panic!("no colour")
    };
    let v = 240;
    for u in (0..640).step_by(7) {
        let z = f64::from(out.depth_m[v * 640 + u]);
        if z == 0.0 {
            continue;
        }
        let want = 255.0 * (0.5 - (z - 1.5));
        let got = f64::from(rgb.get_pixel(u as u32, v as u32).0[0]);
        assert!((got - want).abs() <= 1.0, "u {u}: {got} vs {want}");
    }
}

#[test]
fn lambert_shading_uses_the_face_normal_and_the_light() {
    let cam = unit_camera(20, 20);
    let sq = square(2.0, 3.0, 12.0, 13.0, 1.0);
    // Face normal (0, 0, -1); light 60 degrees off it: n . l = 0.5.
    let a = 60f64.to_radians();
    let light = Light {
        direction_cam: [a.sin() * 3.0, 0.0, -a.cos() * 3.0],
        ambient: 0.2,
        diffuse: 0.8,
    };
    let obj = RenderObject {
        shading: Shading::Flat([200, 100, 10]),
        ..object(&sq, 1)
    };
    let out = render(&cam, &[obj], &light, &RenderOptions::default());
    let px = out.rgb.as_ref().map(|im| im.get_pixel(6, 6).0);
    assert_eq!(px, Some([120, 60, 6]));
    // A light behind the face leaves the ambient part only.
    let behind = Light {
        direction_cam: [0.0, 0.0, 1.0],
        ..light
    };
    let out = render(&cam, &[obj], &behind, &RenderOptions::default());
    assert_eq!(
        out.rgb.as_ref().map(|im| im.get_pixel(6, 6).0),
        Some([40, 20, 2])
    );
    // Vertex normals, when present, replace the face normal (here tilted towards the light).
    let mut tilted = sq.clone();
    tilted.normals = Some(vec![[a.sin(), 0.0, -a.cos()]; 4]);
    let obj = RenderObject {
        mesh: &tilted,
        ..obj
    };
    let out = render(&cam, &[obj], &light, &RenderOptions::default());
    assert_eq!(
        out.rgb.as_ref().map(|im| im.get_pixel(6, 6).0),
        Some([200, 100, 10])
    );
}

/// A UV sphere of radius `r` about `c`, outward-wound.
fn sphere(c: [f64; 3], r: f64, rings: u32, segments: u32) -> Mesh {
    let mut v = Vec::new();
    for i in 0..=rings {
        let th = std::f64::consts::PI * f64::from(i) / f64::from(rings);
        for j in 0..segments {
            let ph = std::f64::consts::TAU * f64::from(j) / f64::from(segments);
            v.push([
                c[0] + r * th.sin() * ph.cos(),
                c[1] + r * th.sin() * ph.sin(),
                c[2] + r * th.cos(),
            ]);
        }
    }
    let mut f = Vec::new();
    for i in 0..rings {
        for j in 0..segments {
            let a = i * segments + j;
            let b = i * segments + (j + 1) % segments;
            let (c2, d) = (a + segments, b + segments);
            f.push([a, c2, d]);
            f.push([a, d, b]);
        }
    }
    mesh(v, f)
}

#[test]
fn sphere_silhouette_parallel_equals_sequential_and_culling_is_invisible() {
    let cam = vga_camera();
    let s = sphere([0.05, -0.02, 0.6], 0.1, 40, 80);
    let objs = [object(&s, 3)];
    let par = draw(&cam, &objs, &RenderOptions::default());
    let seq = draw(
        &cam,
        &objs,
        &RenderOptions {
            parallel: false,
            ..RenderOptions::default()
        },
    );
    assert_eq!(par, seq);
    let nocull = draw(
        &cam,
        &objs,
        &RenderOptions {
            cull_back_faces: false,
            ..RenderOptions::default()
        },
    );
    assert_eq!(par.instance, nocull.instance);
    assert_eq!(par.depth_m, nocull.depth_m);
    // The silhouette of a sphere: roughly the area of its projected disc, and the front depth.
    let n = par.pixel_count(3) as f64;
    let disc = std::f64::consts::PI * (500.0 * 0.1 / 0.6_f64) * (510.0 * 0.1 / 0.6);
    assert!((n / disc - 1.0).abs() < 0.05, "{n} vs {disc}");
    let k = cam.intrinsics;
    let (u, v) = k
        .project(&[0.05, -0.02, 0.6])
        .map_or((0, 0), |p| (p[0].round() as usize, p[1].round() as usize));
    let z = par.depth_m[v * 640 + u];
    assert!((f64::from(z) - 0.5).abs() < 1e-3, "{z}");
}

#[test]
fn silhouette_bbox_counts_the_truncated_part() {
    let cam = unit_camera(20, 20);
    // 10x10 pixels from x = -5 to 5: half outside the image.
    let sq = square(-5.0, 3.0, 5.0, 13.0, 1.0);
    assert_eq!(
        render_silhouette_bbox(&cam, &sq, &Pose::identity()),
        (Some([-5, 3, 9, 9]), 100)
    );
    let out = draw(&cam, &[object(&sq, 1)], &depth_only());
    assert_eq!(out.pixel_count(1), 50);
    assert_eq!(out.mask_of(1).iter().filter(|&&m| m).count(), 50);
    let gone = square(-50.0, 3.0, -40.0, 13.0, 1.0);
    assert_eq!(
        render_silhouette_bbox(&cam, &gone, &Pose::identity()),
        (None, 0)
    );
}

/// Two meshes as one, so that the object hides part of itself.
fn merged(a: &Mesh, b: &Mesh) -> Mesh {
    let n = a.vertices_m.len() as u32;
    let mut m = a.clone();
    m.vertices_m.extend_from_slice(&b.vertices_m);
    m.faces.extend(b.faces.iter().map(|f| f.map(|i| i + n)));
    m
}

#[test]
fn a_depth_window_holds_the_whole_frame_render_of_the_object_alone() {
    let cam = vga_camera();
    let cases = [
        // In the image; a second sphere behind and beside the first hides part of it.
        merged(
            &sphere([0.05, -0.02, 0.6], 0.1, 24, 48),
            &sphere([0.12, 0.0, 0.75], 0.1, 24, 48),
        ),
        // Cut by the image's left border.
        sphere([-0.55, 0.1, 0.8], 0.12, 24, 48),
        // Crossing the near plane (z = 0.01), the camera outside it: clipped triangles.
        sphere([0.03, 0.0, 0.03], 0.035, 24, 48),
    ];
    for (c, m) in cases.iter().enumerate() {
        for cull in [true, false] {
            let options = RenderOptions {
                cull_back_faces: cull,
                ..depth_only()
            };
            let full = draw(&cam, &[object(m, 1)], &options);
            let win = render_depth_window(&cam, &object(m, 1), &options)
                .unwrap_or_else(|| panic!("case {c}: nothing drawn"));
            assert!(
                win.x0 + win.width <= 640 && win.y0 + win.height <= 480,
                "case {c}"
            );
            let mut drawn = 0;
            for y in 0..480 {
                for x in 0..640 {
                    let z = full.depth_m[y as usize * 640 + x as usize];
                    // Bit for bit, and nothing outside the window.
                    assert_eq!(
                        win.depth_at(x, y).to_bits(),
                        z.to_bits(),
                        "case {c} at {x},{y}"
                    );
                    drawn += usize::from(z > 0.0);
                }
            }
            assert!(drawn > 500, "case {c}: {drawn} pixels");
            assert!(win.depth_m.iter().filter(|&&z| z > 0.0).count() == drawn);
        }
    }
    let gone = sphere([5.0, 0.0, 0.6], 0.1, 8, 16);
    assert_eq!(
        render_depth_window(&cam, &object(&gone, 1), &depth_only()),
        None
    );
    let behind = sphere([0.0, 0.0, -1.0], 0.1, 8, 16);
    assert_eq!(
        render_depth_window(&cam, &object(&behind, 1), &depth_only()),
        None
    );
    assert_eq!(
        render_depth_window(&unit_camera(0, 0), &object(&gone, 1), &depth_only()),
        None
    );
}

#[test]
fn empty_scene_and_empty_image() {
    let out = draw(&vga_camera(), &[], &RenderOptions::default());
    assert!(out.depth_m.iter().all(|&z| z == 0.0) && out.instance.iter().all(|&i| i == 0));
    assert_eq!(out.rgb.as_ref().map(|im| im.dimensions()), Some((640, 480)));
    let out = draw(&unit_camera(0, 0), &[], &RenderOptions::default());
    assert!(out.depth_m.is_empty());
}

/// The middle of the run of pixels holding the largest value of `row` (8-bit values tie on a
/// broad maximum; the lit profiles here are symmetric about their peak).
fn peak_of(row: &[u8]) -> f64 {
    let top = row.iter().copied().max().unwrap_or(0);
    let first = row.iter().position(|&v| v == top).unwrap_or(0);
    let last = row.iter().rposition(|&v| v == top).unwrap_or(0);
    (first + last) as f64 / 2.0
}

/// A plane at z = 1 m facing the camera, 1.2 m wide, under [`vga_camera`].
fn wall() -> Mesh {
    square(-0.6, -0.45, 0.6, 0.45, 1.0)
}

fn lit(mesh: &Mesh, albedo: [u8; 3], lighting: &Lighting) -> RenderOutput {
    let obj = RenderObject {
        shading: Shading::Flat(albedo),
        ..object(mesh, 1)
    };
    let opts = RenderOptions {
        surface_maps: true,
        ..RenderOptions::default()
    };
    render_lit(&vga_camera(), &[obj], lighting, &opts)
}

fn head_lamp(color: [f32; 3]) -> Lamp {
    Lamp {
        source: LightSource::Directional {
            direction_cam: [0.0, 0.0, -1.0],
        },
        color,
    }
}

#[test]
fn a_red_light_makes_a_white_object_redder() {
    let wall = wall();
    let white = |color| Lighting {
        ambient: [0.1; 3],
        lamps: vec![head_lamp(color)],
        specular: Vec::new(),
    };
    let px = |l: &Lighting| {
        lit(&wall, [200, 200, 200], l)
            .rgb
            .map(|im| im.get_pixel(320, 240).0)
    };
    // 200 * (0.1 + 0.8) = 180 on every channel under a white lamp.
    assert_eq!(px(&white([0.8; 3])), Some([180, 180, 180]));
    // A red lamp: red 200 * 0.9, green and blue 200 * (0.1 + 0.2).
    assert_eq!(px(&white([0.8, 0.2, 0.2])), Some([180, 60, 60]));
    // Two lamps add; a coloured ambient tints the shadowed side.
    let two = Lighting {
        lamps: vec![head_lamp([0.3, 0.0, 0.0]), head_lamp([0.0, 0.0, 0.3])],
        ..white([0.0; 3])
    };
    assert_eq!(px(&two), Some([80, 20, 80]));
    // The old `Light` renders exactly as its `Lighting`.
    let light = Light::default();
    let obj = object(&wall, 1);
    assert_eq!(
        render(&vga_camera(), &[obj], &light, &RenderOptions::default()),
        render_lit(
            &vga_camera(),
            &[obj],
            &Lighting::from(&light),
            &RenderOptions::default()
        )
    );
}

#[test]
fn the_highlight_peaks_at_the_mirror_direction() {
    // Light 15 degrees to the right of the wall's normal: the mirror ray through the camera
    // hits the wall at x = tan(15 deg), pixel 500 * 0.268 + 319.5 = 453.5 on the middle row.
    let a = 15f64.to_radians();
    let wall = wall();
    let lighting = |strength| Lighting {
        ambient: [0.1; 3],
        lamps: vec![Lamp {
            source: LightSource::Directional {
                direction_cam: [a.sin(), 0.0, -a.cos()],
            },
            color: [0.5; 3],
        }],
        specular: vec![Specular {
            strength,
            shininess_log2: 7,
        }],
    };
    let out = lit(&wall, [100, 100, 100], &lighting(0.6));
    let (Some(rgb), Some(maps)) = (&out.rgb, &out.surface) else {
        panic!("colour and maps asked for")
    };
    let row: Vec<u8> = (0..640).map(|x| rgb.get_pixel(x, 240).0[0]).collect();
    let peak_x = peak_of(&row);
    assert!((peak_x - 453.5).abs() <= 1.5, "peak at {peak_x}");
    let peak = peak_x.round() as usize;
    // Diffuse 100 * (0.1 + 0.5 cos 15) = 58; at the peak the highlight adds 0.6 * 0.5 * 255.
    assert!(
        row[peak] >= 58 + 75 && row[50] <= 60,
        "{} {}",
        row[peak],
        row[50]
    );
    assert!(maps.specular[240 * 640 + peak] >= 75 && maps.specular[240 * 640 + 50] < 5);
    // Albedo luma is the surface's, whatever the light.
    assert_eq!(maps.albedo_luma[240 * 640 + peak], 100);
    // Without a highlight the wall's row (pixels 20..=619) is flat.
    let matte = lit(&wall, [100, 100, 100], &lighting(0.0));
    let row = |o: &RenderOutput| -> Vec<u8> {
        o.rgb
            .as_ref()
            .map(|im| (20..620).map(|x| im.get_pixel(x, 240).0[0]).collect())
            .unwrap_or_default()
    };
    let flat = row(&matte);
    assert!(flat.iter().all(|&v| v == flat[0]), "matte wall is uniform");
}

#[test]
fn a_point_light_is_brightest_right_under_it() {
    // A lamp 0.5 m in front of the wall at x = 0.3 m: its foot is pixel 500 * 0.3 + 319.5.
    let wall = wall();
    let lighting = Lighting {
        ambient: [0.0; 3],
        lamps: vec![Lamp {
            source: LightSource::Point {
                position_cam: [0.3, 0.0, 0.5],
            },
            color: [1.0; 3],
        }],
        specular: Vec::new(),
    };
    let out = lit(&wall, [250, 250, 250], &lighting);
    let Some(rgb) = &out.rgb else {
        panic!("no colour")
    };
    let row: Vec<u8> = (0..640).map(|x| rgb.get_pixel(x, 240).0[1]).collect();
    let peak = peak_of(&row);
    assert!((peak - 469.5).abs() <= 1.5, "peak at {peak}");
    assert!(row[469] == 250 && row[20] < 200, "{} {}", row[469], row[20]);
}
