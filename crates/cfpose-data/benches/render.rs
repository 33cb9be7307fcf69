//! The rasteriser alone (issue 3, "Speed"): 640x480 frames with 5 meshes, depth + instance ids
//! only and with colour, single-threaded and on the rayon pool, plus the per-instance
//! `bbox_obj` silhouette (3x canvas) the synth writer needs.
//!
//! Scenes: (a) 5 generated UV spheres of 10,000 triangles each, textured, 6-9 cm radius at
//! 0.5-0.8 m; (b) when `../shared/data` is present, 5 LM-O models (ape, cat, duck, glue,
//! holepuncher: 11.7k-32k triangles, vertex colours and normals) at their GT poses of test
//! image 3.
//!
//! `cargo bench -p cfpose-data --bench render` — prints frames per wall second per case and
//! the CPU milliseconds per frame (steadier on a busy machine).

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use cfpose_data::Dataset;
use cfpose_data::mesh::{LengthUnit, Mesh, load_mesh};
use cfpose_data::render::{
    Camera, Light, RenderObject, RenderOptions, Shading, render, render_silhouette_bbox,
};
use cfpose_geom::pose::axis_angle;
use cfpose_geom::{Intrinsics, Pose};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;

/// Least time and frames per measurement.
const MIN_TIME: Duration = Duration::from_millis(1500);
const MIN_FRAMES: u32 = 10;
/// Sphere tessellation: 2 * RINGS * SEGMENTS = 10,000 triangles.
const RINGS: u32 = 50;
const SEGMENTS: u32 = 100;
/// LM-O objects of the scene and the test image whose GT poses place them.
const LMO_OBJECTS: [u32; 5] = [1, 6, 9, 11, 12];
const LMO_IMAGE: u32 = 3;

/// A UV sphere of radius `r` (metres) about the origin with UVs, outward-wound.
fn sphere(r: f64) -> Mesh {
    let mut vertices_m = Vec::new();
    let mut uvs = Vec::new();
    for i in 0..=RINGS {
        let th = std::f64::consts::PI * f64::from(i) / f64::from(RINGS);
        for j in 0..=SEGMENTS {
            let ph = std::f64::consts::TAU * f64::from(j) / f64::from(SEGMENTS);
            vertices_m.push([
                r * th.sin() * ph.cos(),
                r * th.sin() * ph.sin(),
                r * th.cos(),
            ]);
            uvs.push([j as f32 / SEGMENTS as f32, 1.0 - i as f32 / RINGS as f32]);
        }
    }
    let mut faces = Vec::new();
    let row = SEGMENTS + 1;
    for i in 0..RINGS {
        for j in 0..SEGMENTS {
            let (a, b) = (i * row + j, i * row + j + 1);
            let (c, d) = (a + row, b + row);
            faces.push([a, c, d]);
            faces.push([a, d, b]);
        }
    }
    Mesh {
        vertices_m,
        uvs: Some(uvs),
        faces,
        ..Mesh::default()
    }
}

fn checker() -> RgbImage {
    RgbImage::from_fn(256, 256, |x, y| {
        if (x / 32 + y / 32) % 2 == 0 {
            Rgb([220, 60, 40])
        } else {
            Rgb([30, 120, 200])
        }
    })
}

/// Linux reports `/proc` CPU times in USER_HZ ticks, 100 per second on x86.
const USER_HZ: f64 = 100.0;

/// CPU seconds (user + system) this process has used so far, from `/proc/self/stat`; `None`
/// off Linux. On a shared machine it is steadier than wall time.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / USER_HZ)
}

/// Runs `f` for at least [`MIN_TIME`] and [`MIN_FRAMES`]; returns calls per wall second and
/// CPU milliseconds per call.
fn per_second(mut f: impl FnMut()) -> (f64, Option<f64>) {
    f();
    let start = Instant::now();
    let cpu0 = cpu_seconds();
    let mut n = 0;
    while n < MIN_FRAMES || start.elapsed() < MIN_TIME {
        f();
        n += 1;
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu_ms = cpu0
        .zip(cpu_seconds())
        .map(|(a, b)| 1000.0 * (b - a) / f64::from(n));
    (f64::from(n) / wall, cpu_ms)
}

/// `"; 12.3 CPU ms"` when CPU time is known.
fn cpu_note(cpu_ms: Option<f64>) -> String {
    cpu_ms.map_or(String::new(), |c| format!(", {c:.2} CPU ms"))
}

fn bench_scene(name: &str, camera: &Camera, objects: &[RenderObject], light: &Light) {
    let tris: usize = objects.iter().map(|o| o.mesh.faces.len()).sum();
    println!("{name}: {} objects, {tris} triangles", objects.len());
    for color in [false, true] {
        for parallel in [false, true] {
            let options = RenderOptions {
                color,
                parallel,
                ..RenderOptions::default()
            };
            let (fps, cpu_ms) = per_second(|| {
                black_box(render(camera, black_box(objects), light, &options));
            });
            let out = render(camera, objects, light, &options);
            let covered = out.instance.iter().filter(|&&i| i != 0).count();
            println!(
                "  {:<16} {:<15} {fps:8.1} frames/s  ({:.2} ms{}; {covered} px covered)",
                if color {
                    "depth+ids+colour"
                } else {
                    "depth+ids"
                },
                if parallel {
                    format!("rayon x{}", rayon::current_num_threads())
                } else {
                    "single-threaded".to_string()
                },
                1000.0 / fps,
                cpu_note(cpu_ms),
            );
        }
    }
    let (per_frame, cpu_ms) = per_second(|| {
        for o in objects {
            black_box(render_silhouette_bbox(camera, o.mesh, &o.pose));
        }
    });
    println!(
        "  bbox_obj silhouettes of all {} objects (single-threaded): {per_frame:8.1} frames/s ({:.2} ms{})",
        objects.len(),
        1000.0 / per_frame,
        cpu_note(cpu_ms),
    );
}

fn main() {
    let camera = Camera {
        intrinsics: Intrinsics {
            fx: 1066.778,
            fy: 1067.487,
            cx: 312.9869,
            cy: 241.3109,
        },
        width: 640,
        height: 480,
    };
    let light = Light {
        direction_cam: [0.3, -0.5, -1.0],
        ambient: 0.3,
        diffuse: 0.7,
    };
    let tex = checker();
    let spheres: Vec<Mesh> = (0..5)
        .map(|i| sphere(0.06 + 0.0075 * f64::from(i)))
        .collect();
    let placements = [
        [-0.10, -0.06, 0.60],
        [0.08, -0.05, 0.70],
        [0.00, 0.04, 0.55],
        [-0.12, 0.08, 0.80],
        [0.13, 0.07, 0.65],
    ];
    let objects: Vec<RenderObject> = spheres
        .iter()
        .zip(placements)
        .enumerate()
        .map(|(i, (m, t))| RenderObject {
            mesh: m,
            pose: Pose::new(
                axis_angle([1.0, 0.2, 0.0], 0.4 * i as f64),
                Vector3::from(t),
            ),
            shading: Shading::Texture(&tex),
            instance_id: i as u16 + 1,
        })
        .collect();
    bench_scene("5 textured spheres", &camera, &objects, &light);

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/lmo_bop_sample");
    if !root.is_dir() {
        println!("skipping LM-O scene: {} not found", root.display());
        return;
    }
    let ds = Dataset::open(&root, None, "test", None).unwrap();
    let frame = ds.frames.iter().find(|f| f.im_id == LMO_IMAGE).unwrap();
    let meshes: Vec<(u32, Mesh)> = LMO_OBJECTS
        .iter()
        .map(|&id| {
            let path = root.join(format!("models/obj_{id:06}.ply"));
            (id, load_mesh(&path, LengthUnit::Millimetre).unwrap())
        })
        .collect();
    let objects: Vec<RenderObject> = meshes
        .iter()
        .enumerate()
        .map(|(i, (id, m))| RenderObject {
            mesh: m,
            pose: frame
                .instances
                .iter()
                .find(|g| g.obj_id == *id)
                .unwrap()
                .pose,
            shading: Shading::VertexColors,
            instance_id: i as u16 + 1,
        })
        .collect();
    let lmo_camera = Camera {
        intrinsics: frame.intrinsics,
        width: frame.width,
        height: frame.height,
    };
    bench_scene("LM-O image 3, 5 models", &lmo_camera, &objects, &light);
}
