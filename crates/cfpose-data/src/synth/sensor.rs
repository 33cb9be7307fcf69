//! Sensor realism for synthetic frames: RGB-D depth noise growing with distance, missing depth
//! at grazing angles and depth edges, quantisation to the depth scale, RGB noise and blur.
//!
//! Gaussian samples come from a quantile table indexed by random bits: exact enough for
//! sensor noise and several times faster than Box–Muller per pixel.

use image::RgbImage;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::MM_PER_M;
use crate::render::Camera;

/// Entries of the Gaussian quantile table (a power of two).
const GAUSS_TABLE_LEN: usize = 4096;

/// The sensor model; every effect can be switched off by zeroing its field.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// Depth noise `sigma = a + b z^2`: the constant term `a`, metres.
    pub depth_sigma_a_m: f64,
    /// Depth noise `sigma = a + b z^2`: the quadratic term `b`, 1/metre.
    pub depth_sigma_b_per_m: f64,
    /// Depth goes missing where the surface normal is more than this far from the ray,
    /// degrees (90 disables it).
    pub grazing_angle_deg: f64,
    /// A pixel next to a depth jump larger than this (metres) is an edge pixel.
    pub edge_jump_m: f64,
    /// Probability that an edge pixel loses its depth.
    pub edge_dropout: f64,
    /// Largest depth the sensor returns, metres (farther reads as missing).
    pub max_range_m: f64,
    /// Standard deviation of additive RGB noise, 8-bit levels.
    pub rgb_noise_sigma: f64,
    /// Passes of a 3x3 binomial blur over the RGB image (0 = sharp).
    pub rgb_blur_passes: u32,
}

impl Default for SensorConfig {
    /// Kinect-like magnitudes: 1.5 mm + 2.5 mm at 1 m; 75° grazing cut-off; half the pixels
    /// at 2 cm depth jumps dropped; 10 m range; 2 levels of RGB noise, one blur pass.
    fn default() -> Self {
        Self {
            depth_sigma_a_m: 0.0015,
            depth_sigma_b_per_m: 0.0025,
            grazing_angle_deg: 75.0,
            edge_jump_m: 0.02,
            edge_dropout: 0.5,
            max_range_m: 10.0,
            rgb_noise_sigma: 2.0,
            rgb_blur_passes: 1,
        }
    }
}

impl SensorConfig {
    /// A perfect sensor: no noise, no dropout, no blur (quantisation stays).
    pub fn ideal() -> Self {
        Self {
            depth_sigma_a_m: 0.0,
            depth_sigma_b_per_m: 0.0,
            grazing_angle_deg: 90.0,
            edge_jump_m: f64::INFINITY,
            edge_dropout: 0.0,
            max_range_m: f64::INFINITY,
            rgb_noise_sigma: 0.0,
            rgb_blur_passes: 0,
        }
    }
}

/// Standard-normal quantiles at `(i + 0.5) / GAUSS_TABLE_LEN`.
#[derive(Debug, Clone)]
pub struct GaussTable(Vec<f32>);

impl Default for GaussTable {
    fn default() -> Self {
        Self::new()
    }
}

impl GaussTable {
    /// Builds the table (Acklam's rational approximation of the inverse normal CDF).
    pub fn new() -> Self {
        Self(
            (0..GAUSS_TABLE_LEN)
                .map(|i| inverse_normal_cdf((i as f64 + 0.5) / GAUSS_TABLE_LEN as f64) as f32)
                .collect(),
        )
    }

    /// One standard-normal sample.
    #[inline]
    pub fn sample(&self, rng: &mut impl Rng) -> f32 {
        self.0[rng.random::<u32>() as usize & (GAUSS_TABLE_LEN - 1)]
    }
}

/// Inverse of the standard normal CDF (Acklam, relative error < 1.2e-9).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549671010322563,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - P_LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Turns a rendered z-buffer (metres, 0 = nothing) into what the sensor reports: raw 16-bit
/// units of `depth_scale_mm` (0 = missing). Row-major, `camera.width * camera.height`.
pub fn sensor_depth(
    depth_m: &[f32],
    camera: &Camera,
    depth_scale_mm: f64,
    cfg: &SensorConfig,
    gauss: &GaussTable,
    rng: &mut impl Rng,
) -> Vec<u16> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let k = &camera.intrinsics;
    debug_assert_eq!(depth_m.len(), w * h);
    let cos_grazing = cfg.grazing_angle_deg.to_radians().cos();
    let max_raw = f64::from(u16::MAX);
    let mut raw = vec![0u16; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let z = f64::from(depth_m[i]);
            if z <= 0.0 || z > cfg.max_range_m {
                continue;
            }
            // Neighbours (clamped at the border) for the edge and normal tests.
            let zl = f64::from(depth_m[y * w + x.saturating_sub(1)]);
            let zr = f64::from(depth_m[y * w + (x + 1).min(w - 1)]);
            let zu = f64::from(depth_m[y.saturating_sub(1) * w + x]);
            let zd = f64::from(depth_m[(y + 1).min(h - 1) * w + x]);
            let jump = [zl, zr, zu, zd]
                .iter()
                .any(|&n| n <= 0.0 || (n - z).abs() > cfg.edge_jump_m);
            if jump && cfg.edge_dropout > 0.0 && rng.random::<f64>() < cfg.edge_dropout {
                continue;
            }
            if !jump && cos_grazing > 0.0 {
                // Normal from central differences of back-projected neighbours:
                // d/du of X = z/fx + (u - cx)/fx dz/du, etc.; the ray is (x', y', 1).
                let (dzdu, dzdv) = ((zr - zl) / 2.0, (zd - zu) / 2.0);
                let (xn, yn) = ((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy);
                let tu = [z / k.fx + xn * dzdu, yn * dzdu, dzdu];
                let tv = [xn * dzdv, z / k.fy + yn * dzdv, dzdv];
                let n = [
                    tu[1] * tv[2] - tu[2] * tv[1],
                    tu[2] * tv[0] - tu[0] * tv[2],
                    tu[0] * tv[1] - tu[1] * tv[0],
                ];
                let ray = [xn, yn, 1.0];
                let dot = n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2];
                let nn = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                let rn = (xn * xn + yn * yn + 1.0).sqrt();
                if nn > 0.0 && dot.abs() / (nn * rn) < cos_grazing {
                    continue;
                }
            }
            let sigma = cfg.depth_sigma_a_m + cfg.depth_sigma_b_per_m * z * z;
            let noisy = if sigma > 0.0 {
                z + sigma * f64::from(gauss.sample(rng))
            } else {
                z
            };
            let units = (noisy * MM_PER_M / depth_scale_mm).round();
            if units >= 1.0 && units <= max_raw {
                raw[i] = units as u16;
            }
        }
    }
    raw
}

/// Adds Gaussian noise of `sigma` levels to every channel, then blurs `passes` times with a
/// separable `[1 2 1] / 4` kernel (borders clamped).
pub fn degrade_rgb(
    img: &mut RgbImage,
    sigma: f64,
    passes: u32,
    gauss: &GaussTable,
    rng: &mut impl Rng,
) {
    for _ in 0..passes {
        blur_121(img);
    }
    if sigma > 0.0 {
        let s = sigma as f32;
        for v in img.iter_mut() {
            *v = (f32::from(*v) + s * gauss.sample(rng))
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
}

fn blur_121(img: &mut RgbImage) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return;
    }
    let src: Vec<u16> = img.iter().map(|&v| u16::from(v)).collect();
    let mut tmp = vec![0u16; src.len()];
    for y in 0..h {
        for x in 0..w {
            let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
            for c in 0..3 {
                let at = |xx: usize| src[(y * w + xx) * 3 + c];
                tmp[(y * w + x) * 3 + c] = at(l) + 2 * at(x) + at(r);
            }
        }
    }
    let out = img.as_mut();
    for y in 0..h {
        let (u, d) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            for c in 0..3 {
                let at = |yy: usize| u32::from(tmp[(yy * w + x) * 3 + c]);
                out[(y * w + x) * 3 + c] = ((at(u) + 2 * at(y) + at(d) + 8) / 16) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cfpose_geom::Intrinsics;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn cam() -> Camera {
        Camera {
            intrinsics: Intrinsics::new(500.0, 500.0, 15.5, 11.5).unwrap(),
            width: 32,
            height: 24,
        }
    }

    #[test]
    fn gauss_table_has_unit_variance() {
        let g = GaussTable::new();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let xs: Vec<f64> = (0..200_000)
            .map(|_| f64::from(g.sample(&mut rng)))
            .collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "{mean} {var}"
        );
        assert!((inverse_normal_cdf(0.975) - 1.959964).abs() < 1e-5);
    }

    #[test]
    fn ideal_sensor_quantises_only() {
        let depth = vec![0.5f32; 32 * 24];
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let raw = sensor_depth(
            &depth,
            &cam(),
            0.1,
            &SensorConfig::ideal(),
            &GaussTable::new(),
            &mut rng,
        );
        assert!(raw.iter().all(|&r| r == 5000));
    }

    #[test]
    fn noise_grows_with_distance_and_edges_drop() {
        let cfg = SensorConfig {
            edge_dropout: 1.0,
            ..SensorConfig::default()
        };
        let g = GaussTable::new();
        let spread = |z: f32| {
            let depth = vec![z; 32 * 24];
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let raw = sensor_depth(&depth, &cam(), 0.1, &cfg, &g, &mut rng);
            let mm: Vec<f64> = raw[32 * 5..32 * 19]
                .iter()
                .map(|&r| f64::from(r) * 0.1)
                .collect();
            let m = mm.iter().sum::<f64>() / mm.len() as f64;
            (mm.iter().map(|x| (x - m).powi(2)).sum::<f64>() / mm.len() as f64).sqrt()
        };
        let (near, far) = (spread(0.5), spread(2.0));
        assert!(near > 1.0 && far > 2.0 * near, "{near} {far}");

        // A step: both sides of the jump lose their depth; the flat inside keeps it.
        let mut depth = vec![0.5f32; 32 * 24];
        for y in 0..24 {
            for x in 16..32 {
                depth[y * 32 + x] = 0.8;
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let raw = sensor_depth(&depth, &cam(), 0.1, &cfg, &g, &mut rng);
        assert!(raw[10 * 32 + 15] == 0 && raw[10 * 32 + 16] == 0);
        assert!(raw[10 * 32 + 8] > 0 && raw[10 * 32 + 24] > 0);
    }

    #[test]
    fn grazing_surfaces_lose_depth() {
        // A plane steeply inclined about the x axis: z grows quickly with v.
        let (w, h) = (32usize, 24usize);
        let mut depth = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                depth[y * w + x] = 0.5 + 0.009 * y as f32;
            }
        }
        let cfg = SensorConfig {
            grazing_angle_deg: 75.0,
            ..SensorConfig::ideal()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let raw = sensor_depth(&depth, &cam(), 0.1, &cfg, &GaussTable::new(), &mut rng);
        assert_eq!(raw[12 * w + 10], 0, "about 84 degrees from the ray");
        let flat = SensorConfig::ideal();
        let raw = sensor_depth(&depth, &cam(), 0.1, &flat, &GaussTable::new(), &mut rng);
        assert!(raw[12 * w + 10] > 0);
    }

    #[test]
    fn blur_keeps_flat_images_and_smooths_steps() {
        let mut img = RgbImage::from_pixel(8, 8, image::Rgb([100, 50, 200]));
        degrade_rgb(
            &mut img,
            0.0,
            2,
            &GaussTable::new(),
            &mut ChaCha8Rng::seed_from_u64(0),
        );
        assert!(img.pixels().all(|p| p.0 == [100, 50, 200]));
        let mut step = RgbImage::from_fn(8, 1, |x, _| image::Rgb([if x < 4 { 0 } else { 160 }; 3]));
        blur_121(&mut step);
        assert_eq!(step.get_pixel(3, 0).0[0], 40);
        assert_eq!(step.get_pixel(4, 0).0[0], 120);
    }
}
