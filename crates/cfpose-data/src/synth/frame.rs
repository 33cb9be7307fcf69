//! One synthetic frame: the scene rendered with colour under the view's lights and the
//! scene's highlights, the sensor model applied (colour response, noise, blur, depth noise and
//! holes), and per
//! annotated object its solo render for the full silhouette, the bop19 visibility test
//! against the noisy sensor depth, boxes and pixel counts (bop_toolkit `calc_gt_info`).

use cfpose_geom::{Intrinsics, Pose};
use image::{GrayImage, RgbImage};
use rand::Rng;

use super::scene::{Scene, View};
use super::sensor::{ColorResponse, GaussTable, degrade_rgb, sensor_depth, surface_holes};
use super::{SynthConfig, SynthObject};
use crate::MM_PER_M;
use crate::dataset::bop::EMPTY_BBOX;
use crate::imageio::{DepthImage, MASK_ON};
use crate::render::{
    Camera, Lighting, RenderObject, RenderOptions, Shading, render_depth_window, render_lit,
    render_silhouette_bbox,
};
use crate::types::PxCounts;

/// One annotated instance of a frame.
#[derive(Debug, Clone)]
pub struct FrameInstance {
    pub obj_id: u32,
    /// Model -> camera, metres.
    pub pose: Pose,
    pub bbox_obj: [i32; 4],
    pub bbox_visib: [i32; 4],
    pub px_counts: PxCounts,
    pub visib_fract: f64,
    /// Full silhouette clipped to the image (255 = object).
    pub mask: GrayImage,
    /// Visible part by the bop19 rule.
    pub mask_visib: GrayImage,
}

/// A finished frame, ready to write.
#[derive(Debug, Clone)]
pub struct Frame {
    pub rgb: RgbImage,
    /// Raw units of the config's depth scale, 0 = missing.
    pub depth: DepthImage,
    /// The intrinsics it was rendered with (jittered per frame when asked).
    pub intrinsics: Intrinsics,
    pub instances: Vec<FrameInstance>,
}

/// BOP box `[x, y, w, h]` with `w = x_max - x_min` of the set pixels of a row-major mask.
pub fn mask_bbox(mask: &[bool], width: u32) -> Option<[i32; 4]> {
    let mut b = PixelBox::default();
    for (y, row) in mask.chunks_exact((width as usize).max(1)).enumerate() {
        let Some(x0) = row.iter().position(|&m| m) else {
            continue;
        };
        b.add(x0, y);
        b.add(row.iter().rposition(|&m| m).unwrap_or(x0), y);
    }
    b.xywh()
}

/// Whether a box touches the image border (the silhouette may continue outside).
fn touches_border(b: [i32; 4], width: u32, height: u32) -> bool {
    b[0] <= 0 || b[1] <= 0 || b[0] + b[2] >= width as i32 - 1 || b[1] + b[3] >= height as i32 - 1
}

/// The smallest box around the pixels added to it, built pixel by pixel (as [`mask_bbox`]
/// builds it from a mask's rows).
#[derive(Debug, Clone, Copy, Default)]
struct PixelBox(Option<[usize; 4]>);

impl PixelBox {
    #[inline]
    fn add(&mut self, x: usize, y: usize) {
        self.0 = Some(match self.0 {
            None => [x, y, x, y],
            Some([x0, y0, x1, y1]) => [x0.min(x), y0.min(y), x1.max(x), y1.max(y)],
        });
    }

    /// BOP box `[x, y, w, h]`, `w = x_max - x_min`.
    fn xywh(self) -> Option<[i32; 4]> {
        self.0
            .map(|[x0, y0, x1, y1]| [x0 as i32, y0 as i32, (x1 - x0) as i32, (y1 - y0) as i32])
    }
}

/// Ray length per unit z at pixel (x, y): distance = z * factor.
fn ray_factor(k: &Intrinsics, x: usize, y: usize) -> f64 {
    let (a, b) = ((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy);
    (a * a + b * b + 1.0).sqrt()
}

/// Renders and annotates one frame.
pub fn render_frame(
    objects: &[SynthObject],
    scene: &Scene,
    view: &View,
    cfg: &SynthConfig,
    gauss: &GaussTable,
    rng: &mut impl Rng,
) -> Frame {
    let camera = Camera {
        intrinsics: view.intrinsics,
        width: cfg.width,
        height: cfg.height,
    };
    let w = cfg.width as usize;
    let cam_from_world = view.camera_from_world;
    let mut list: Vec<RenderObject> = Vec::new();
    for (i, p) in scene.objects.iter().enumerate() {
        let o = &objects[p.index];
        list.push(RenderObject {
            mesh: &o.mesh,
            pose: cam_from_world.compose(&p.world_from_model),
            shading: o.shading(),
            instance_id: i as u16 + 1,
        });
    }
    for d in &scene.distractors {
        list.push(RenderObject {
            mesh: &d.mesh,
            pose: cam_from_world.compose(&d.world_from_model),
            shading: match &d.texture {
                Some(t) => Shading::Texture(t),
                None => Shading::Flat(d.color),
            },
            instance_id: list.len() as u16 + 1,
        });
    }
    list.push(RenderObject {
        mesh: &scene.table,
        pose: cam_from_world,
        shading: Shading::Texture(&scene.table_texture),
        instance_id: list.len() as u16 + 1,
    });
    let lighting = Lighting {
        specular: scene.specular.clone(),
        ..view.lighting.clone()
    };
    let options = RenderOptions {
        color: true,
        parallel: cfg.parallel_render,
        surface_maps: cfg.sensor.surface_holes_enabled(),
        ..RenderOptions::default()
    };
    let full = render_lit(&camera, &list, &lighting, &options);

    // Colour: background where nothing was drawn, the camera's response (gain, white balance,
    // exposure, gamma), sensor noise and blur.
    let mut rgb = full
        .rgb
        .unwrap_or_else(|| RgbImage::new(cfg.width, cfg.height));
    let response = ColorResponse::sample(view.gain, &cfg.sensor, rng);
    {
        let bg = scene.background.as_raw();
        let px = rgb.as_mut();
        for (i, &id) in full.instance.iter().enumerate() {
            for c in 0..3 {
                let v = if id == 0 {
                    bg.get(i * 3 + c).copied().unwrap_or(0)
                } else {
                    px[i * 3 + c]
                };
                px[i * 3 + c] = response.apply(c, v);
            }
        }
    }
    degrade_rgb(
        &mut rgb,
        cfg.sensor.rgb_noise_sigma,
        cfg.sensor.rgb_blur_passes,
        gauss,
        rng,
    );

    let mut raw = sensor_depth(
        &full.depth_m,
        &camera,
        cfg.depth_scale_mm,
        &cfg.sensor,
        gauss,
        rng,
    );
    if let Some(maps) = &full.surface {
        surface_holes(&mut raw, maps, &cfg.sensor, rng);
    }
    // What the sensor reports at pixel `i`, metres (0 = missing).
    let sensor_m = |i: usize| f64::from(raw[i]) * cfg.depth_scale_mm / MM_PER_M;

    let solo_options = RenderOptions {
        color: false,
        // As bop_toolkit's renderer and `render_silhouette_bbox`: no culling.
        cull_back_faces: false,
        ..RenderOptions::default()
    };
    let mut instances = Vec::with_capacity(scene.objects.len());
    for (i, p) in scene.objects.iter().enumerate() {
        let o = &objects[p.index];
        let pose = list[i].pose;
        // The object alone, over only the pixels it covers: the masks and counts below visit
        // that window, not the whole image.
        let solo = render_depth_window(&camera, &list[i], &solo_options);
        let mut mask = GrayImage::new(cfg.width, cfg.height);
        let mut visib = GrayImage::new(cfg.width, cfg.height);
        let (mut mask_box, mut visib_box) = (PixelBox::default(), PixelBox::default());
        let (mut valid, mut n_visib, mut n_in) = (0u64, 0u64, 0u64);
        if let Some(win) = &solo {
            for (wy, row) in win.depth_m.chunks_exact(win.width as usize).enumerate() {
                let y = win.y0 as usize + wy;
                for (wx, &d) in row.iter().enumerate() {
                    if d <= 0.0 {
                        continue;
                    }
                    let x = win.x0 as usize + wx;
                    let idx = y * w + x;
                    n_in += 1;
                    mask.as_mut()[idx] = MASK_ON;
                    mask_box.add(x, y);
                    let s = sensor_m(idx);
                    if s > 0.0 {
                        valid += 1;
                    }
                    // In front of the sensor's surface (or on it) is visible for any
                    // tolerance >= 0 without the ray length: `diff` would be <= 0.
                    let dz = f64::from(d) - s;
                    if s == 0.0
                        || (dz <= 0.0 && cfg.visib_delta_m >= 0.0)
                        || dz * ray_factor(&camera.intrinsics, x, y) <= cfg.visib_delta_m
                    {
                        visib.as_mut()[idx] = MASK_ON;
                        visib_box.add(x, y);
                        n_visib += 1;
                    }
                }
            }
        }
        let (bbox_obj, all) = match mask_box.xywh() {
            Some(b) if !touches_border(b, cfg.width, cfg.height) => (Some(b), n_in),
            _ => render_silhouette_bbox(&camera, &o.mesh, &pose),
        };
        let visib_fract = if all > 0 {
            n_visib as f64 / all as f64
        } else {
            0.0
        };
        instances.push(FrameInstance {
            obj_id: o.obj_id,
            pose,
            bbox_obj: bbox_obj.unwrap_or(EMPTY_BBOX),
            bbox_visib: visib_box.xywh().unwrap_or(EMPTY_BBOX),
            px_counts: PxCounts {
                all,
                valid,
                visib: n_visib,
            },
            visib_fract,
            mask,
            mask_visib: visib,
        });
    }
    let depth = DepthImage::from_raw(cfg.width, cfg.height, raw)
        .unwrap_or_else(|| DepthImage::new(cfg.width, cfg.height));
    Frame {
        rgb,
        depth,
        intrinsics: camera.intrinsics,
        instances,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_bbox_uses_the_bop_width_rule() {
        let mut m = vec![false; 6 * 4];
        m[6 + 2] = true;
        m[2 * 6 + 4] = true;
        assert_eq!(mask_bbox(&m, 6), Some([2, 1, 2, 1]));
        assert_eq!(mask_bbox(&[false; 24], 6), None);
        assert!(touches_border([0, 3, 2, 2], 10, 10));
        assert!(touches_border([3, 3, 6, 2], 10, 10));
        assert!(!touches_border([1, 1, 7, 7], 10, 10));
    }

    #[test]
    fn a_pixel_box_is_the_mask_box_of_its_pixels() {
        let w = 13usize;
        let mut mask = vec![false; w * 9];
        let mut b = PixelBox::default();
        assert_eq!(b.xywh(), None);
        for (x, y) in [(7, 3), (2, 5), (11, 1), (4, 8), (7, 3)] {
            mask[y * w + x] = true;
            b.add(x, y);
            assert_eq!(b.xywh(), mask_bbox(&mask, w as u32), "after ({x}, {y})");
        }
        assert_eq!(b.xywh(), Some([2, 1, 9, 7]));
    }
}
