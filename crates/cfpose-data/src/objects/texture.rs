//! Procedural textures: the printed box label, table tops (wood grain, checker, value noise)
//! and image-space backgrounds. Deterministic for a given random generator state.

use image::{Rgb, RgbImage};
use rand::Rng;

/// Side of one atlas cell of the printed box, pixels.
pub const BOX_ATLAS_CELL_PX: u32 = 128;
/// Side of a generated table texture, pixels.
pub const TABLE_TEXTURE_PX: u32 = 256;
/// Cells per side of the value-noise lattice.
const NOISE_LATTICE: usize = 9;

/// Linear blend of two colours, `t` in `[0, 1]`.
pub fn mix(a: [u8; 3], b: [u8; 3], t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    [0, 1, 2].map(|k| (f64::from(a[k]) * (1.0 - t) + f64::from(b[k]) * t).round() as u8)
}

/// A random colour with each channel in `[lo, hi]`.
pub fn random_color(rng: &mut impl Rng, lo: u8, hi: u8) -> [u8; 3] {
    [0; 3].map(|_| rng.random_range(lo..=hi))
}

/// Smooth value noise in `[0, 1]` on a `NOISE_LATTICE^2` grid of random values, sampled at
/// `(x, y)` in `[0, 1]^2` with bilinear smooth-step interpolation.
struct ValueNoise {
    lattice: Vec<f64>,
    /// Lattice points per side (at least 2).
    side: usize,
}

impl ValueNoise {
    fn new(rng: &mut impl Rng) -> Self {
        Self::with_side(rng, NOISE_LATTICE)
    }

    /// Noise on a `side x side` lattice: larger sides give finer detail.
    fn with_side(rng: &mut impl Rng, side: usize) -> Self {
        let side = side.max(2);
        Self {
            lattice: (0..side * side).map(|_| rng.random()).collect(),
            side,
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let side = self.side;
        let n = (side - 1) as f64;
        let (fx, fy) = (x.clamp(0.0, 1.0) * n, y.clamp(0.0, 1.0) * n);
        let (ix, iy) = (
            (fx.floor() as usize).min(side - 2),
            (fy.floor() as usize).min(side - 2),
        );
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let (tx, ty) = (s(fx - ix as f64), s(fy - iy as f64));
        let g = |i: usize, j: usize| self.lattice[j * side + i];
        let top = g(ix, iy) * (1.0 - tx) + g(ix + 1, iy) * tx;
        let bottom = g(ix, iy + 1) * (1.0 - tx) + g(ix + 1, iy + 1) * tx;
        top * (1.0 - ty) + bottom * ty
    }
}

/// The 3 x 2 label atlas of the printed box (see `shapes::atlas_box`): a brand colour,
/// a contrasting band, a logo disc, and rows of dark "text" dashes, different on each face.
pub fn printed_box_atlas(rng: &mut impl Rng) -> RgbImage {
    let cell = BOX_ATLAS_CELL_PX;
    let brand = [200, 40, 30];
    let band = [245, 215, 60];
    let ink = [25, 25, 35];
    let mut img = RgbImage::from_pixel(3 * cell, 2 * cell, Rgb(brand));
    for c in 0..6u32 {
        let (x0, y0) = ((c % 3) * cell, (c / 3) * cell);
        let band_lo = rng.random_range(0.15..0.45);
        let band_hi = band_lo + rng.random_range(0.12..0.25);
        let (lx, ly, lr) = (
            rng.random_range(0.3..0.7),
            rng.random_range(0.55..0.8),
            rng.random_range(0.1..0.18),
        );
        let dashes: Vec<(f64, f64, f64)> = (0..rng.random_range(4..10))
            .map(|_| {
                (
                    rng.random_range(0.05..0.7),
                    rng.random_range(0.05..0.3),
                    rng.random_range(0.08..0.3),
                )
            })
            .collect();
        for y in 0..cell {
            for x in 0..cell {
                let (u, v) = (
                    (f64::from(x) + 0.5) / f64::from(cell),
                    (f64::from(y) + 0.5) / f64::from(cell),
                );
                let mut col = brand;
                if v > band_lo && v < band_hi {
                    col = band;
                }
                if (u - lx).powi(2) + (v - ly).powi(2) < lr * lr {
                    col = if (u - lx).powi(2) + (v - ly).powi(2) < 0.4 * lr * lr {
                        brand
                    } else {
                        [250, 250, 250]
                    };
                }
                for &(du, dv, dl) in &dashes {
                    if u > du && u < du + dl && (v - dv).abs() < 0.012 {
                        col = ink;
                    }
                }
                img.put_pixel(x0 + x, y0 + y, Rgb(col));
            }
        }
    }
    img
}

/// A table-top texture: wood grain, a checker of two colours, or value noise, chosen at
/// random with random colours.
pub fn table_texture(rng: &mut impl Rng) -> RgbImage {
    let size = TABLE_TEXTURE_PX;
    let noise = ValueNoise::new(rng);
    let kind = rng.random_range(0..3u32);
    let a = random_color(rng, 40, 220);
    let b = random_color(rng, 40, 220);
    let rings = rng.random_range(12.0..30.0);
    let checks = f64::from(rng.random_range(4..12u32));
    RgbImage::from_fn(size, size, |x, y| {
        let (u, v) = (
            f64::from(x) / f64::from(size),
            f64::from(y) / f64::from(size),
        );
        let n = noise.at(u, v);
        let col = match kind {
            0 => {
                // Wood: warped stripes along v.
                let base = [150, 100, 60];
                let dark = [95, 60, 35];
                let t = ((v + 0.15 * n) * rings * std::f64::consts::TAU).sin() * 0.5 + 0.5;
                mix(base, dark, t.powi(3))
            }
            1 => {
                let parity = ((u * checks).floor() + (v * checks).floor()) as i64 % 2 == 0;
                mix(if parity { a } else { b }, [0, 0, 0], 0.2 * n)
            }
            _ => mix(a, b, n),
        };
        Rgb(col)
    })
}

/// An image-space background of `width x height`: a vertical gradient between two random
/// colours modulated by value noise.
pub fn background(rng: &mut impl Rng, width: u32, height: u32) -> RgbImage {
    let noise = ValueNoise::new(rng);
    let top = random_color(rng, 20, 235);
    let bottom = random_color(rng, 20, 235);
    let speck = random_color(rng, 0, 255);
    RgbImage::from_fn(width, height, |x, y| {
        let (u, v) = (
            f64::from(x) / f64::from(width.max(1)),
            f64::from(y) / f64::from(height.max(1)),
        );
        Rgb(mix(mix(top, bottom, v), speck, 0.5 * noise.at(u, v)))
    })
}

/// Lattice sides of the octaves of [`procedural`]'s fractal noise (coarse to fine).
const OCTAVE_SIDES: [usize; 3] = [5, 13, 33];
/// Stripe periods across the unit square of [`procedural`], inclusive range.
const STRIPE_PERIODS: (f64, f64) = (4.0, 30.0);
/// Checker cells per side of [`procedural`], inclusive range.
const CHECKER_CELLS: (u32, u32) = (3, 16);
/// Wood rings across the unit square of [`procedural`], range.
const WOOD_RINGS: (f64, f64) = (6.0, 28.0);
/// How far [`procedural`]'s noise warps stripes, checkers and rings (unit-square units).
const PATTERN_WARP: f64 = 0.08;

/// The patterns of [`procedural`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Fractal value noise between two colours.
    Noise,
    /// Straight stripes at a random angle and period.
    Stripes,
    /// A checker at a random rotation and cell count.
    Checker,
    /// Noise-warped growth rings around a random centre.
    Wood,
}

impl Pattern {
    pub const ALL: [Pattern; 4] = [Self::Noise, Self::Stripes, Self::Checker, Self::Wood];
}

/// A `width x height` texture of a random [`Pattern`] in random colours, with fractal-noise
/// shading on top so no pattern is perfectly flat: the table tops and far backgrounds of
/// domain-randomised scenes (issue 13).
pub fn procedural(rng: &mut impl Rng, width: u32, height: u32) -> RgbImage {
    let pattern = Pattern::ALL[rng.random_range(0..Pattern::ALL.len())];
    procedural_pattern(rng, pattern, width, height)
}

/// [`procedural`] with the pattern chosen by the caller.
pub fn procedural_pattern(
    rng: &mut impl Rng,
    pattern: Pattern,
    width: u32,
    height: u32,
) -> RgbImage {
    let octaves = OCTAVE_SIDES.map(|side| ValueNoise::with_side(rng, side));
    let fractal = |u: f64, v: f64| {
        // Weights 1/2, 1/3, 1/6: the sum stays in [0, 1].
        (3.0 * octaves[0].at(u, v) + 2.0 * octaves[1].at(u, v) + octaves[2].at(u, v)) / 6.0
    };
    let a = random_color(rng, 0, 255);
    let b = random_color(rng, 0, 255);
    let shade_depth = rng.random_range(0.0..0.35);
    let angle = rng.random_range(0.0..std::f64::consts::PI);
    let (ca, sa) = (angle.cos(), angle.sin());
    let period = rng.random_range(STRIPE_PERIODS.0..=STRIPE_PERIODS.1);
    let cells = f64::from(rng.random_range(CHECKER_CELLS.0..=CHECKER_CELLS.1));
    let rings = rng.random_range(WOOD_RINGS.0..WOOD_RINGS.1);
    let centre = (rng.random_range(-0.5..1.5), rng.random_range(-0.5..1.5));
    let sharpness = rng.random_range(1.0..4.0f64);
    let (wf, hf) = (f64::from(width.max(1)), f64::from(height.max(1)));
    RgbImage::from_fn(width, height, |x, y| {
        let (u, v) = ((f64::from(x) + 0.5) / wf, (f64::from(y) + 0.5) / hf);
        let n = fractal(u, v);
        let warp = PATTERN_WARP * (n - 0.5);
        // Pattern coordinates rotated by `angle`.
        let (ru, rv) = (ca * u - sa * v + warp, sa * u + ca * v + warp);
        let t = match pattern {
            Pattern::Noise => n,
            Pattern::Stripes => {
                ((ru * period * std::f64::consts::TAU).sin() * 0.5 + 0.5).powf(sharpness)
            }
            Pattern::Checker => ((ru * cells).floor() + (rv * cells).floor()).rem_euclid(2.0),
            Pattern::Wood => {
                let r = ((u - centre.0).powi(2) + (v - centre.1).powi(2)).sqrt() + warp;
                ((r * rings * std::f64::consts::TAU).sin() * 0.5 + 0.5).powf(sharpness)
            }
        };
        Rgb(mix(mix(a, b, t), [0, 0, 0], shade_depth * n))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn textures_are_deterministic_and_varied() {
        let a = table_texture(&mut ChaCha8Rng::seed_from_u64(3));
        let b = table_texture(&mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(a, b);
        let distinct: std::collections::HashSet<_> = a.pixels().map(|p| p.0).collect();
        assert!(distinct.len() > 4);
        let atlas = printed_box_atlas(&mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(
            atlas.dimensions(),
            (3 * BOX_ATLAS_CELL_PX, 2 * BOX_ATLAS_CELL_PX)
        );
        assert_eq!(mix([0, 0, 0], [200, 100, 0], 0.5), [100, 50, 0]);
    }

    /// Standard deviation of the luma of an image, 8-bit levels.
    fn luma_std(img: &RgbImage) -> f64 {
        let l: Vec<f64> = img
            .pixels()
            .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
            .collect();
        let m = l.iter().sum::<f64>() / l.len() as f64;
        (l.iter().map(|x| (x - m).powi(2)).sum::<f64>() / l.len() as f64).sqrt()
    }

    #[test]
    fn procedural_textures_are_not_flat_and_are_deterministic() {
        for pattern in Pattern::ALL {
            // Over a few seeds (two random colours can be close), every pattern varies.
            let spread: f64 = (0..4u64)
                .map(|seed| {
                    let img =
                        procedural_pattern(&mut ChaCha8Rng::seed_from_u64(seed), pattern, 64, 48);
                    luma_std(&img)
                })
                .fold(0.0, f64::max);
            assert!(spread > 10.0, "{pattern:?}: luma std {spread}");
        }
        let a = procedural(&mut ChaCha8Rng::seed_from_u64(9), 32, 24);
        assert_eq!(a, procedural(&mut ChaCha8Rng::seed_from_u64(9), 32, 24));
        assert_eq!(a.dimensions(), (32, 24));
    }
}
