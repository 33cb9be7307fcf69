//! Training augmentation of the image (`reference_spec.md` §12.3): torchvision-style colour
//! jitter, procedural backgrounds, additive RGB noise. Occluder pasting and background
//! replacement from other frames are assembled by [`super::set`]; this file holds the
//! per-pixel operations and their settings.
//!
//! Everything works on interleaved RGB `f32` buffers on the 0-255 scale (a crop, `h x w x 3`).

use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::synth::sensor::GaussTable;

/// Reference colour jitter: `ColorJitter(0.2, 0.2, 0.2, 0.05)`.
pub const REFERENCE_JITTER: ColorJitter = ColorJitter {
    brightness: 0.2,
    contrast: 0.2,
    saturation: 0.2,
    hue: 0.05,
};
/// Reference translation noise `noise_trans`: U[-0.03, 0.03] m per axis.
pub const REFERENCE_NOISE_TRANS_M: f32 = 0.03;
/// Reference RGB noise on synthetic frames, sigma on the 0-255 scale.
pub const REFERENCE_SYNTH_RGB_NOISE_SIGMA: f32 = 7.0;
/// Occluder frames tried before giving up (the reference's `range(5)`).
pub const REFERENCE_OCCLUDER_TRIES: usize = 5;
/// Objects of the other frame pasted as occluders (the reference's `front_num`).
pub const REFERENCE_OCCLUDER_OBJECTS: usize = 2;
/// Fraction of the object's valid pixels an occluder must leave (ours; the reference accepts
/// any occluder leaving more than 1000 labelled pixels of any object).
pub const DEFAULT_OCCLUDER_MIN_KEPT_FRACTION: f32 = 0.5;

/// Top of the 8-bit range.
const CHANNEL_MAX: f32 = 255.0;
/// ITU-R 601 luma weights, as PIL's `convert("L")`.
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];
/// Corners of the procedural background gradient.
const PROCEDURAL_CORNERS: usize = 4;
/// Stripe period range of the procedural background, pixels.
const PROCEDURAL_PERIOD_PX: (f32, f32) = (8.0, 64.0);
/// Stripe amplitude of the procedural background, 8-bit levels.
const PROCEDURAL_STRIPE_AMPLITUDE: f32 = 40.0;

/// Colour jitter ranges, as torchvision's `ColorJitter`: factors drawn from
/// `U[max(0, 1 - x), 1 + x]` for brightness, contrast and saturation, a hue shift from
/// `U[-hue, hue]` (fraction of the hue circle), applied in a random order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ColorJitter {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
}

/// One of the four jitter operations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JitterOp {
    Brightness,
    Contrast,
    Saturation,
    Hue,
}

/// A drawn colour jitter: factors and order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterParams {
    order: [JitterOp; 4],
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
}

impl ColorJitter {
    /// Draws factors and an order.
    pub fn draw(&self, rng: &mut impl Rng) -> JitterParams {
        let mut factor = |x: f32| {
            let lo = (1.0 - x).max(0.0);
            if x > 0.0 {
                rng.random_range(lo..=1.0 + x)
            } else {
                1.0
            }
        };
        let brightness = factor(self.brightness);
        let contrast = factor(self.contrast);
        let saturation = factor(self.saturation);
        let hue = if self.hue > 0.0 {
            rng.random_range(-self.hue..=self.hue)
        } else {
            0.0
        };
        let mut order = [
            JitterOp::Brightness,
            JitterOp::Contrast,
            JitterOp::Saturation,
            JitterOp::Hue,
        ];
        order.shuffle(rng);
        JitterParams {
            order,
            brightness,
            contrast,
            saturation,
            hue,
        }
    }
}

fn luma(p: &[f32]) -> f32 {
    LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2]
}

impl JitterParams {
    /// The identity jitter (all factors 1, no hue shift).
    pub fn identity() -> Self {
        Self {
            order: [
                JitterOp::Brightness,
                JitterOp::Contrast,
                JitterOp::Saturation,
                JitterOp::Hue,
            ],
            brightness: 1.0,
            contrast: 1.0,
            saturation: 1.0,
            hue: 0.0,
        }
    }

    /// Applies the jitter to interleaved RGB on the 0-255 scale, clipping after each step as
    /// PIL does (without its rounding to integers). Contrast blends towards the mean grey of
    /// `rgb` (torchvision uses the whole image; here it is the crop, so the cost follows the
    /// crop size).
    pub fn apply(&self, rgb: &mut [f32]) {
        debug_assert_eq!(rgb.len() % 3, 0);
        for op in self.order {
            match op {
                JitterOp::Brightness if self.brightness != 1.0 => {
                    for v in rgb.iter_mut() {
                        *v = (*v * self.brightness).clamp(0.0, CHANNEL_MAX);
                    }
                }
                JitterOp::Contrast if self.contrast != 1.0 => {
                    let n = (rgb.len() / 3).max(1) as f32;
                    let mean = rgb.chunks_exact(3).map(luma).sum::<f32>() / n;
                    for v in rgb.iter_mut() {
                        *v = (mean + self.contrast * (*v - mean)).clamp(0.0, CHANNEL_MAX);
                    }
                }
                JitterOp::Saturation if self.saturation != 1.0 => {
                    for p in rgb.chunks_exact_mut(3) {
                        let g = luma(p);
                        for v in p.iter_mut() {
                            *v = (g + self.saturation * (*v - g)).clamp(0.0, CHANNEL_MAX);
                        }
                    }
                }
                JitterOp::Hue if self.hue != 0.0 => {
                    for p in rgb.chunks_exact_mut(3) {
                        let [h, s, v] = rgb_to_hsv([p[0], p[1], p[2]]);
                        let shifted = (h + self.hue).rem_euclid(1.0);
                        p.copy_from_slice(&hsv_to_rgb([shifted, s, v]));
                    }
                }
                _ => {}
            }
        }
    }
}

/// RGB (0-255) to HSV with hue and saturation in [0, 1) and value on 0-255.
fn rgb_to_hsv([r, g, b]: [f32; 3]) -> [f32; 3] {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    if delta <= 0.0 {
        return [0.0, 0.0, max];
    }
    let h = if max == r {
        ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    } / 6.0;
    [h, delta / max, max]
}

/// Inverse of [`rgb_to_hsv`].
fn hsv_to_rgb([h, s, v]: [f32; 3]) -> [f32; 3] {
    let h6 = (h * 6.0).rem_euclid(6.0);
    let sector = h6.floor();
    let f = h6 - sector;
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match sector as u32 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// What replaces the background (pixels of no annotated object) of synthetic frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    /// Leave the frame as rendered.
    #[default]
    Keep,
    /// A colour-jittered random other frame (a real one when the set has any), as the
    /// reference does for YCB-Video's black-background synthetic frames.
    OtherFrame,
    /// A random gradient with stripes, drawn per sample.
    Procedural,
}

/// Occluder pasting (§12.3 step 3): objects of another frame pasted over this one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Occluder {
    /// Other frames tried before giving up.
    pub tries: usize,
    /// Objects of the other frame pasted (it must have at least this many).
    pub objects: usize,
    /// An occluder is accepted only if the object keeps at least this fraction of its valid
    /// pixels (and at least the sample's `min_valid_pixels`).
    pub min_kept_fraction: f32,
}

impl Default for Occluder {
    fn default() -> Self {
        Self {
            tries: REFERENCE_OCCLUDER_TRIES,
            objects: REFERENCE_OCCLUDER_OBJECTS,
            min_kept_fraction: DEFAULT_OCCLUDER_MIN_KEPT_FRACTION,
        }
    }
}

/// Training augmentation. Off at evaluation (`None` in the set's config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    /// Colour jitter of the frame and of pasted occluders/backgrounds.
    pub jitter: Option<ColorJitter>,
    /// Half-width of the uniform translation noise added to the cloud and the target, metres.
    pub translation_noise_m: f32,
    /// Occluder pasting from other frames.
    pub occluder: Option<Occluder>,
    /// Background replacement on synthetic frames.
    pub background: Background,
    /// Gaussian RGB noise on synthetic frames, sigma on the 0-255 scale (0 = none).
    pub synthetic_rgb_noise_sigma: f32,
    /// Probability that an item's mask is the one depth segmentation keeps of its object
    /// ([`crate::depth_seg::segment_oracle`]: what a perfect segment classifier gives, without
    /// thin parts lying on the table) instead of the GT mask, so that the network learns the
    /// masks it is given at test time; 0 = always the GT mask. An item whose segment mask has
    /// too few valid pixels keeps its GT mask.
    #[serde(default)]
    pub segment_masks: f64,
}

impl Augment {
    /// The reference's training augmentation (jitter, 3 cm translation noise, occluders,
    /// other-frame backgrounds and sigma-7 noise on synthetic frames).
    pub fn reference() -> Self {
        Self {
            jitter: Some(REFERENCE_JITTER),
            translation_noise_m: REFERENCE_NOISE_TRANS_M,
            occluder: Some(Occluder::default()),
            background: Background::OtherFrame,
            synthetic_rgb_noise_sigma: REFERENCE_SYNTH_RGB_NOISE_SIGMA,
            segment_masks: 0.0,
        }
    }
}

/// A drawn procedural background: a bilinear gradient between four corner colours plus
/// sinusoidal stripes, in frame coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProceduralBackground {
    corners: [[f32; 3]; PROCEDURAL_CORNERS],
    /// Stripe direction (unit) divided by the period, radians per pixel.
    wave: [f32; 2],
    phase: f32,
    amplitude: [f32; 3],
}

impl ProceduralBackground {
    /// Draws one.
    pub fn draw(rng: &mut impl Rng) -> Self {
        let mut colour = || std::array::from_fn(|_| rng.random_range(0.0..CHANNEL_MAX));
        let corners = [colour(), colour(), colour(), colour()];
        let angle = rng.random_range(0.0..std::f32::consts::TAU);
        let period = rng.random_range(PROCEDURAL_PERIOD_PX.0..PROCEDURAL_PERIOD_PX.1);
        let k = std::f32::consts::TAU / period;
        Self {
            corners,
            wave: [angle.cos() * k, angle.sin() * k],
            phase: rng.random_range(0.0..std::f32::consts::TAU),
            amplitude: std::array::from_fn(|_| {
                rng.random_range(-PROCEDURAL_STRIPE_AMPLITUDE..PROCEDURAL_STRIPE_AMPLITUDE)
            }),
        }
    }

    /// The colour at frame pixel (row, column) of a `width x height` frame, 0-255.
    pub fn colour(&self, row: u32, col: u32, width: u32, height: u32) -> [f32; 3] {
        let fx = col as f32 / width.max(2).saturating_sub(1) as f32;
        let fy = row as f32 / height.max(2).saturating_sub(1) as f32;
        let stripe = (self.wave[0] * col as f32 + self.wave[1] * row as f32 + self.phase).sin();
        let [c00, c01, c10, c11] = self.corners;
        std::array::from_fn(|ch| {
            let top = c00[ch] + (c01[ch] - c00[ch]) * fx;
            let bottom = c10[ch] + (c11[ch] - c10[ch]) * fx;
            (top + (bottom - top) * fy + self.amplitude[ch] * stripe).clamp(0.0, CHANNEL_MAX)
        })
    }
}

/// Adds `sigma * N(0, 1)` to every value (no clipping, as the reference).
pub fn add_gaussian_noise(rgb: &mut [f32], sigma: f32, table: &GaussTable, rng: &mut impl Rng) {
    for v in rgb.iter_mut() {
        *v += sigma * table.sample(rng);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn params(brightness: f32, contrast: f32, saturation: f32, hue: f32) -> JitterParams {
        JitterParams {
            brightness,
            contrast,
            saturation,
            hue,
            ..JitterParams::identity()
        }
    }

    #[test]
    fn jitter_operations_by_hand() {
        let mut px = vec![100.0, 200.0, 250.0];
        params(1.2, 1.0, 1.0, 0.0).apply(&mut px);
        for (a, b) in px.iter().zip([120.0, 240.0, 255.0]) {
            assert!((a - b).abs() < 1e-3, "{px:?}"); // the last one clipped at 255
        }

        // Contrast 0.5 towards the mean luma of two pixels (0 and 200 grey): mean 100.
        let mut px = vec![0.0, 0.0, 0.0, 200.0, 200.0, 200.0];
        params(1.0, 0.5, 1.0, 0.0).apply(&mut px);
        for (a, b) in px.iter().zip([50.0, 50.0, 50.0, 150.0, 150.0, 150.0]) {
            assert!((a - b).abs() < 1e-3, "{px:?}");
        }

        // Saturation 0 gives the luma grey.
        let mut px = vec![255.0, 0.0, 0.0];
        params(1.0, 1.0, 0.0, 0.0).apply(&mut px);
        assert!(
            px.iter().all(|&v| (v - 0.299 * 255.0).abs() < 1e-3),
            "{px:?}"
        );

        // Hue +1/3 turns red into green, -1/3 into blue.
        let mut px = vec![255.0, 0.0, 0.0];
        params(1.0, 1.0, 1.0, 1.0 / 3.0).apply(&mut px);
        assert!(
            (px[1] - 255.0).abs() < 1e-2 && px[0] < 1e-2 && px[2] < 1e-2,
            "{px:?}"
        );
        let mut px = vec![255.0, 0.0, 0.0];
        params(1.0, 1.0, 1.0, -1.0 / 3.0).apply(&mut px);
        assert!((px[2] - 255.0).abs() < 1e-2 && px[0] < 1e-2, "{px:?}");
    }

    #[test]
    fn hsv_round_trip() {
        for rgb in [
            [10.0, 20.0, 30.0],
            [200.0, 5.0, 90.0],
            [7.0, 7.0, 7.0],
            [0.0, 255.0, 128.0],
        ] {
            let back = hsv_to_rgb(rgb_to_hsv(rgb));
            for (a, b) in rgb.iter().zip(back) {
                assert!((a - b).abs() < 1e-3, "{rgb:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn drawn_factors_stay_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let p = REFERENCE_JITTER.draw(&mut rng);
            assert!((0.8..=1.2).contains(&p.brightness));
            assert!((0.8..=1.2).contains(&p.contrast));
            assert!((0.8..=1.2).contains(&p.saturation));
            assert!((-0.05..=0.05).contains(&p.hue));
        }
    }

    #[test]
    fn procedural_background_is_deterministic_and_in_range() {
        let a = ProceduralBackground::draw(&mut ChaCha8Rng::seed_from_u64(4));
        let b = ProceduralBackground::draw(&mut ChaCha8Rng::seed_from_u64(4));
        assert_eq!(a, b);
        for (r, c) in [(0, 0), (479, 639), (100, 300)] {
            let col = a.colour(r, c, 640, 480);
            assert!(col.iter().all(|v| (0.0..=255.0).contains(v)));
        }
    }

    #[test]
    fn gaussian_noise_has_the_requested_sigma() {
        let table = GaussTable::new();
        let mut v = vec![100.0f32; 30_000];
        add_gaussian_noise(&mut v, 7.0, &table, &mut ChaCha8Rng::seed_from_u64(5));
        let n = v.len() as f32;
        let mean = v.iter().sum::<f32>() / n;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n).sqrt();
        assert!(
            (mean - 100.0).abs() < 0.2 && (sd - 7.0).abs() < 0.2,
            "{mean} {sd}"
        );
    }
}
