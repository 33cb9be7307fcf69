//! A z-buffer triangle rasteriser for synthetic RGB-D frames: depth (z, metres), an instance
//! id and, optionally, a shaded colour per pixel (issue 3, "Renderer"): Lambert diffuse from
//! one or more directional or point lights of any colour, an ambient term and, per object, an
//! optional Blinn–Phong highlight (issue 13, "Synthesis made for sim-to-real").
//!
//! Conventions: pinhole camera in the OpenCV convention (x right, y down, z forward), pixel
//! centres at integer coordinates, so pixel (u, v) covers `[u - 0.5, u + 0.5) x [v - 0.5,
//! v + 0.5)` and is drawn when its centre is inside a triangle. Edges follow the top-left fill
//! rule: a centre exactly on an edge shared by two triangles is drawn once, never twice and
//! never not at all. Meshes are wound counter-clockwise seen from outside (PLY/OBJ), so a
//! face is front-facing when its right-hand normal points towards the camera.
//!
//! Pipeline: per object, vertices to camera frame, back-face culling and near-plane clipping
//! in camera space (a triangle partly behind `z = near_m` becomes one or two triangles), then
//! projection and edge-function setup in `f64`; triangles are binned into bands of rows and
//! the bands are rasterised in parallel (rayon), each in submission order, so the output does
//! not depend on the thread count. Depth test: strictly nearer wins (on a tie the earlier
//! object/face stays). Colour is shaded afterwards, once per visible pixel, with
//! perspective-correct barycentrics.
//!
//! Speed: `cargo bench -p cfpose-data --bench render`.

use cfpose_geom::{Intrinsics, Pose};
use image::RgbImage;
use rayon::prelude::*;

use crate::mesh::Mesh;

mod raster;
#[cfg(test)]
mod tests;

pub(crate) use raster::sample_texture;
use raster::{NO_TRIANGLE, ObjectFrame, ObjectTris, SceneTris};

/// Rows per band in the binned rasteriser (a band is one rayon task).
const BAND_ROWS: u32 = 16;
/// Smallest near plane used, metres: a zero, negative or NaN `near_m` would project points
/// at or behind the camera.
const MIN_NEAR_M: f64 = 1e-6;
/// Albedo used when the requested attribute (vertex colours, UVs) is missing from a mesh.
pub const DEFAULT_ALBEDO: [u8; 3] = [180, 180, 180];

/// One band's depth, instance and triangle-id rows, as the band iterators zip them.
type BandSlices<'a> = (&'a mut [f32], (&'a mut [u16], &'a mut [u32]));

/// A pinhole camera and its image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
}

/// Where bop_toolkit's renderer puts pixel centres relative to this crate's convention, in
/// pixels: it treats K as if pixel (u, v) covered `[u, u + 1)` in K's coordinates, so its
/// masks sit half a pixel up-left of ours. Measured on the LM-O sample's GT (40 instances):
/// with this shift [`render_silhouette_bbox`] reproduces every `bbox_obj` exactly and
/// `px_count_all` within 0.09 %; without it, within 1 px and 1.3 %.
pub const BOP_TOOLKIT_PIXEL_SHIFT: f64 = -0.5;

impl Camera {
    /// This camera with the principal point moved by [`BOP_TOOLKIT_PIXEL_SHIFT`]: renders
    /// through it match bop_toolkit's masks and boxes pixel for pixel.
    pub fn bop_toolkit_aligned(&self) -> Self {
        Self {
            intrinsics: Intrinsics {
                cx: self.intrinsics.cx + BOP_TOOLKIT_PIXEL_SHIFT,
                cy: self.intrinsics.cy + BOP_TOOLKIT_PIXEL_SHIFT,
                ..self.intrinsics
            },
            ..*self
        }
    }
}

/// A directional light plus ambient term: `albedo * (ambient + diffuse * max(0, n . l))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Direction towards the light, camera frame (need not be unit length; zero = no diffuse).
    pub direction_cam: [f64; 3],
    /// Ambient factor (0..1 typical).
    pub ambient: f32,
    /// Diffuse factor (0..1 typical).
    pub diffuse: f32,
}

impl Default for Light {
    /// A head light: light from the camera, 0.3 ambient, 0.7 diffuse.
    fn default() -> Self {
        Self {
            direction_cam: [0.0, 0.0, -1.0],
            ambient: 0.3,
            diffuse: 0.7,
        }
    }
}

/// Where a [`Lamp`]'s light comes from, camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightSource {
    /// Parallel light; the direction towards the light (need not be unit length; zero = no
    /// light).
    Directional { direction_cam: [f64; 3] },
    /// Light from a point, metres; no fall-off with distance (the strength is the colour).
    Point { position_cam: [f64; 3] },
}

/// One light: a source and its colour, a per-channel diffuse factor (0..1 typical; a warm
/// light has red > blue).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lamp {
    pub source: LightSource,
    pub color: [f32; 3],
}

/// A Blinn–Phong highlight: `strength * color * (n . h)^(2^shininess_log2)` per lamp, added to
/// the diffuse colour (white highlights, as dielectrics have). The exponent is a power of two
/// so the shader raises to it by repeated squaring instead of `powf`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Specular {
    /// Fraction of full white at the mirror direction of a unit-colour lamp (0 = none).
    pub strength: f32,
    /// log2 of the Blinn–Phong exponent (3..=7 gives 8..128: broad to tight highlights).
    pub shininess_log2: u8,
}

/// Largest `Specular::shininess_log2` honoured (exponent 2^12); higher values are clamped.
pub const MAX_SHININESS_LOG2: u8 = 12;

/// Everything that lights a frame: `albedo * (ambient + sum_i color_i * max(0, n . l_i)) +
/// 255 * specular`, per channel.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Lighting {
    /// Per-channel ambient factor.
    pub ambient: [f32; 3],
    pub lamps: Vec<Lamp>,
    /// Highlight of each object, in the order of the objects passed to [`render_lit`];
    /// objects past its end have none.
    pub specular: Vec<Specular>,
}

impl From<&Light> for Lighting {
    /// The single white directional light of [`Light`], no highlights; renders exactly as
    /// [`Light`] always did.
    fn from(light: &Light) -> Self {
        Self {
            ambient: [light.ambient; 3],
            lamps: vec![Lamp {
                source: LightSource::Directional {
                    direction_cam: light.direction_cam,
                },
                color: [light.diffuse; 3],
            }],
            specular: Vec::new(),
        }
    }
}

/// Where an object's albedo comes from.
#[derive(Debug, Clone, Copy)]
pub enum Shading<'a> {
    /// The mesh's per-vertex colours ([`DEFAULT_ALBEDO`] when it has none).
    VertexColors,
    /// Bilinear lookup of the mesh's UVs (OBJ convention, v up) in this image; falls back to
    /// [`Shading::VertexColors`] when the mesh has no UVs. UVs outside `[0, 1]` repeat.
    Texture(&'a RgbImage),
    /// One colour for the whole object.
    Flat([u8; 3]),
}

/// One mesh placed in the scene.
#[derive(Debug, Clone, Copy)]
pub struct RenderObject<'a> {
    pub mesh: &'a Mesh,
    /// Model -> camera, metres.
    pub pose: Pose,
    pub shading: Shading<'a>,
    /// Written to [`RenderOutput::instance`] where this object is nearest; must be >= 1
    /// (0 is background).
    pub instance_id: u16,
}

/// Rendering switches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Near clipping plane, metres along z (default 0.01).
    pub near_m: f64,
    /// Skip faces whose front side looks away from the camera (default true).
    pub cull_back_faces: bool,
    /// Shade colour too; false renders depth and instance ids only, faster (default true).
    pub color: bool,
    /// Rasterise bands of rows on the rayon pool (default true); the output is identical.
    pub parallel: bool,
    /// Also return [`SurfaceMaps`] (albedo and highlight per pixel; needs `color`; default
    /// false).
    pub surface_maps: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            near_m: 0.01,
            cull_back_faces: true,
            color: true,
            parallel: true,
            surface_maps: false,
        }
    }
}

/// A rendered frame, row-major, `width * height` entries per buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    pub width: u32,
    pub height: u32,
    /// z of the nearest surface in metres, 0 where nothing was drawn.
    pub depth_m: Vec<f32>,
    /// Instance id of the nearest surface, 0 = background.
    pub instance: Vec<u16>,
    /// Shaded colour (background black), when [`RenderOptions::color`].
    pub rgb: Option<RgbImage>,
    /// Albedo and highlight per pixel, when [`RenderOptions::surface_maps`] and `color`.
    pub surface: Option<SurfaceMaps>,
}

/// What the shader saw per pixel, for sensor effects that depend on the material (an active
/// depth sensor loses dark and mirror-like surfaces). Row-major, `width * height`, 0 on the
/// background.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceMaps {
    /// Albedo luma (Rec. 601 weights), 8-bit levels.
    pub albedo_luma: Vec<u8>,
    /// Largest channel of the added Blinn–Phong highlight, 8-bit levels (saturating).
    pub specular: Vec<u8>,
}

impl RenderOutput {
    /// Pixels of `instance_id`, row-major, `width * height`.
    pub fn mask_of(&self, instance_id: u16) -> Vec<bool> {
        self.instance.iter().map(|&i| i == instance_id).collect()
    }

    /// Box `[x, y, w, h]` of the pixels of `instance_id` with the BOP rule `w = x_max -
    /// x_min` (not + 1); `None` when it has no pixel.
    pub fn bbox_xywh(&self, instance_id: u16) -> Option<[i32; 4]> {
        let w = self.width as usize;
        let mut b: Option<[usize; 4]> = None; // x_min, y_min, x_max, y_max
        for (y, row) in self.instance.chunks_exact(w.max(1)).enumerate() {
            let Some(x0) = row.iter().position(|&i| i == instance_id) else {
                continue;
            };
            let x1 = row.iter().rposition(|&i| i == instance_id).unwrap_or(x0);
            b = Some(match b {
                None => [x0, y, x1, y],
                Some([a, b0, c, _]) => [a.min(x0), b0, c.max(x1), y],
            });
        }
        b.map(|[x0, y0, x1, y1]| [x0 as i32, y0 as i32, (x1 - x0) as i32, (y1 - y0) as i32])
    }

    /// Number of pixels of `instance_id`.
    pub fn pixel_count(&self, instance_id: u16) -> u64 {
        self.instance.iter().filter(|&&i| i == instance_id).count() as u64
    }
}

/// Renders `objects` seen by `camera` under one [`Light`]: depth, instance ids and (when
/// `options.color`) a shaded RGB image, all `camera.width x camera.height`. See
/// [`render_lit`] for several coloured lights and highlights.
pub fn render(
    camera: &Camera,
    objects: &[RenderObject],
    light: &Light,
    options: &RenderOptions,
) -> RenderOutput {
    render_lit(camera, objects, &Lighting::from(light), options)
}

/// Renders `objects` seen by `camera` under `lighting`: depth, instance ids and (when
/// `options.color`) a shaded RGB image, all `camera.width x camera.height`.
///
/// Faces with out-of-range vertex indices or non-finite vertices are skipped, as are
/// zero-area faces. Objects with `instance_id` 0 are drawn into depth but stay background in
/// `instance` (a debug assertion flags them).
pub fn render_lit(
    camera: &Camera,
    objects: &[RenderObject],
    lighting: &Lighting,
    options: &RenderOptions,
) -> RenderOutput {
    debug_assert!(objects.iter().all(|o| o.instance_id >= 1));
    let options = &RenderOptions {
        near_m: options.near_m.max(MIN_NEAR_M),
        ..*options
    };
    let (w, h) = (camera.width, camera.height);
    let n_px = w as usize * h as usize;
    if n_px == 0 {
        return RenderOutput {
            width: w,
            height: h,
            depth_m: Vec::new(),
            instance: Vec::new(),
            rgb: options.color.then(|| RgbImage::new(w, h)),
            surface: (options.color && options.surface_maps).then(|| SurfaceMaps {
                albedo_luma: Vec::new(),
                specular: Vec::new(),
            }),
        };
    }

    // Camera-frame geometry and screen-space triangles, per object, in object order.
    let setup = |o: &RenderObject| {
        let frame = ObjectFrame::new(o, camera, options.near_m, options.color);
        let tris = raster::setup_triangles(camera, &frame, o.mesh, options);
        (frame, tris)
    };
    let (frames, per_object): (Vec<ObjectFrame>, Vec<ObjectTris>) = if options.parallel {
        objects.par_iter().map(setup).unzip()
    } else {
        objects.iter().map(setup).unzip()
    };
    let tris = SceneTris::new(per_object);

    // Bin triangles into bands of rows, keeping drawing order inside each band.
    let n_bands = h.div_ceil(BAND_ROWS) as usize;
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (g, t) in tris.iter() {
        for b in (t.bbox[1] / BAND_ROWS)..=(t.bbox[3] / BAND_ROWS) {
            bins[b as usize].push(g);
        }
    }

    let instance_ids: Vec<u16> = objects.iter().map(|o| o.instance_id).collect();
    let band_px = (BAND_ROWS * w) as usize;
    let mut depth = vec![f32::INFINITY; n_px];
    let mut instance = vec![0u16; n_px];
    // Triangle index per pixel, for the shading pass (none without colour).
    let mut tri_id = if options.color {
        vec![NO_TRIANGLE; n_px]
    } else {
        Vec::new()
    };
    let id_bands: Vec<&mut [u32]> = if options.color {
        tri_id.chunks_mut(band_px).collect()
    } else {
        (0..n_bands).map(|_| <&mut [u32]>::default()).collect()
    };
    let raster_band = |(b, (d, (ins, ids))): (usize, BandSlices)| {
        let band = raster::Band {
            y0: b as u32 * BAND_ROWS,
            width: w,
            depth: d,
            instance: ins,
            tri_id: ids,
        };
        raster::raster_band(&tris, &bins[b], &instance_ids, band, options.color);
    };
    if options.parallel {
        depth
            .par_chunks_mut(band_px)
            .zip(instance.par_chunks_mut(band_px).zip(id_bands))
            .enumerate()
            .for_each(raster_band);
    } else {
        depth
            .chunks_mut(band_px)
            .zip(instance.chunks_mut(band_px).zip(id_bands))
            .enumerate()
            .for_each(raster_band);
    }

    let (rgb, surface) = if options.color {
        let (rgb, surface) =
            raster::shade(camera, &tris, &frames, objects, &tri_id, lighting, options);
        (Some(rgb), surface)
    } else {
        (None, None)
    };
    for d in &mut depth {
        if !d.is_finite() {
            *d = 0.0;
        }
    }
    RenderOutput {
        width: w,
        height: h,
        depth_m: depth,
        instance,
        rgb,
        surface,
    }
}

/// One object's depth rendered alone, over the box of pixels its triangles cover.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthWindow {
    /// The box's first column and row in the image.
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    /// z in metres, row-major over the box, 0 where nothing was drawn.
    pub depth_m: Vec<f32>,
}

impl DepthWindow {
    /// z at image pixel `(x, y)`: 0 outside the box or where nothing was drawn.
    pub fn depth_at(&self, x: u32, y: u32) -> f32 {
        match (x.checked_sub(self.x0), y.checked_sub(self.y0)) {
            (Some(wx), Some(wy)) if wx < self.width && wy < self.height => {
                self.depth_m[wy as usize * self.width as usize + wx as usize]
            }
            _ => 0.0,
        }
    }
}

/// `object` rendered alone, depth only: the same z values, bit for bit, as
/// `render_lit(camera, &[object], ..)` with `options` and `color: false` (the pixels outside
/// the window are 0 there), without allocating or scanning the whole image. `None` when it
/// covers no pixel. For per-object masks of a multi-object frame.
pub fn render_depth_window(
    camera: &Camera,
    object: &RenderObject,
    options: &RenderOptions,
) -> Option<DepthWindow> {
    let options = RenderOptions {
        near_m: options.near_m.max(MIN_NEAR_M),
        color: false,
        ..*options
    };
    if camera.width == 0 || camera.height == 0 {
        return None;
    }
    let frame = ObjectFrame::new(object, camera, options.near_m, false);
    let tris = raster::setup_triangles(camera, &frame, object.mesh, &options);
    let ([x0, y0, x1, y1], mut depth_m) = raster::depth_window(&tris.tris)?;
    for d in &mut depth_m {
        if !d.is_finite() {
            *d = 0.0;
        }
    }
    Some(DepthWindow {
        x0,
        y0,
        width: x1 - x0 + 1,
        height: y1 - y0 + 1,
        depth_m,
    })
}

/// BOP's `bbox_obj` and `px_count_all` of `mesh` at `pose`: the object rendered alone (no
/// back-face culling, as bop_toolkit's renderer) on a canvas 3x wider and taller with the
/// principal point shifted by `(width, height)`, so parts outside the image count. The box is
/// `[x, y, w, h]` in the original image coordinates (it may be negative or extend beyond the
/// image), `w = x_max - x_min`; `None` (and 0 pixels) when nothing is drawn.
pub fn render_silhouette_bbox(
    camera: &Camera,
    mesh: &Mesh,
    pose: &Pose,
) -> (Option<[i32; 4]>, u64) {
    /// Canvas size relative to the image, as bop_toolkit's `calc_gt_info`.
    const CANVAS_SCALE: u32 = 3;
    let k = camera.intrinsics;
    let (w, h) = (camera.width, camera.height);
    let large = Camera {
        intrinsics: Intrinsics {
            cx: k.cx + f64::from(w),
            cy: k.cy + f64::from(h),
            ..k
        },
        width: w * CANVAS_SCALE,
        height: h * CANVAS_SCALE,
    };
    let object = RenderObject {
        mesh,
        pose: *pose,
        shading: Shading::Flat([0, 0, 0]),
        instance_id: 1,
    };
    let options = RenderOptions {
        cull_back_faces: false,
        color: false,
        ..RenderOptions::default()
    };
    // Only the union of the triangles is needed: no depth, no full-canvas buffers.
    let frame = ObjectFrame::new(&object, &large, options.near_m, false);
    let tris = raster::setup_triangles(&large, &frame, mesh, &options);
    match raster::silhouette(&tris.tris) {
        Some(([x0, y0, x1, y1], count)) => {
            // Back to the image's coordinates; w and h by the BOP rule (no + 1).
            let (ox, oy) = (w as i32, h as i32);
            let bbox = [
                x0 as i32 - ox,
                y0 as i32 - oy,
                (x1 - x0) as i32,
                (y1 - y0) as i32,
            ];
            (Some(bbox), count)
        }
        None => (None, 0),
    }
}
