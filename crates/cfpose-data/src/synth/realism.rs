//! Domain randomisation for sim-to-real (issue 13, "Synthesis made for sim-to-real"): several
//! lights of random colour temperature, tint and strength with a random ambient term, random
//! Blinn–Phong highlights per object, and per-frame jitter of the camera intrinsics; plus the
//! YCB-Video camera preset. BOP found physically plausible images to matter most for
//! carrying a network over to real frames; these are the parts of that a rasteriser can do at
//! its speed. Each is a [`super::SynthConfig`] field that is `None` (or 0) to switch it off.

use cfpose_geom::{Intrinsics, Pose};
use nalgebra::Vector3;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::render::{Lamp, LightSource, Lighting, MAX_SHININESS_LOG2, Specular};

/// Most lights a frame may have.
pub const MAX_LIGHTS: usize = 8;
/// YCB-Video's camera (its `camera_uw` of the real test frames), 640x480.
pub const YCBV_INTRINSICS: Intrinsics = Intrinsics {
    fx: 1066.778,
    fy: 1067.487,
    cx: 312.9869,
    cy: 241.3109,
};
/// Image size of [`YCBV_INTRINSICS`].
pub const YCBV_SIZE: (u32, u32) = (640, 480);
/// Viewpoint distances of the YCB-Video preset, metres: its frames see the objects from
/// about half a metre to a metre and a half.
pub const YCBV_DISTANCE_M: (f64, f64) = (0.5, 1.5);
/// Colour temperatures below this many kelvin have no blue in [`kelvin_to_rgb`].
const KELVIN_NO_BLUE: f64 = 1900.0;
/// Elevation of random lights above the table, radians (never grazing, never straight down
/// the optical axis only).
const LIGHT_ELEVATION_RAD: (f64, f64) = (0.3, 1.5);

/// Random lights per frame, in place of the single white light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LightsConfig {
    /// Number of lights, inclusive range (1..=[`MAX_LIGHTS`]).
    pub count: (usize, usize),
    /// Probability that a light is a point light (else directional).
    pub point_probability: f64,
    /// Distance of point lights from the scene centre, metres.
    pub point_distance_m: (f64, f64),
    /// Colour temperature, kelvin (2700 tungsten .. 6500 daylight .. 8000 shade).
    pub temperature_k: (f64, f64),
    /// Green-magenta tint: the green channel scaled by `1 +- tint`.
    pub tint: f64,
    /// Diffuse strength of each light, divided by the square root of the light count so the
    /// total stays in range.
    pub strength: (f64, f64),
    /// Ambient factor (its colour follows the first light's temperature, half as saturated).
    pub ambient: (f64, f64),
}

impl Default for LightsConfig {
    fn default() -> Self {
        Self {
            count: (1, 3),
            point_probability: 0.5,
            point_distance_m: (0.5, 2.0),
            temperature_k: (2700.0, 8000.0),
            tint: 0.08,
            strength: (0.45, 0.95),
            ambient: (0.1, 0.45),
        }
    }
}

/// Random Blinn–Phong highlights, drawn per object (and table, and distractor) per scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpecularConfig {
    /// Probability that a surface has a highlight at all (matte cardboard has none).
    pub probability: f64,
    /// Highlight strength, fraction of white at the mirror direction.
    pub strength: (f64, f64),
    /// log2 of the Blinn–Phong exponent, inclusive (3..=7 is 8..128).
    pub shininess_log2: (u8, u8),
}

impl Default for SpecularConfig {
    fn default() -> Self {
        Self {
            probability: 0.7,
            strength: (0.1, 0.6),
            shininess_log2: (3, 7),
        }
    }
}

/// Per-frame jitter of the intrinsics (a calibration error, or several cameras of one model);
/// the jittered K is the one written to `scene_camera.json` for that frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IntrinsicsJitter {
    /// fx and fy scaled independently by `1 +-` this.
    pub focal_fraction: f64,
    /// cx and cy moved independently by `+-` this many pixels.
    pub principal_px: f64,
}

impl Default for IntrinsicsJitter {
    /// 1 % focal length, 3 px principal point: YCB-Video's two cameras differ by 1 %.
    fn default() -> Self {
        Self {
            focal_fraction: 0.01,
            principal_px: 3.0,
        }
    }
}

/// A camera model the generator knows by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum CameraPreset {
    /// LineMOD's focal length scaled to the image width, centred principal point.
    #[default]
    Default,
    /// [`YCBV_INTRINSICS`] at 640x480, distances [`YCBV_DISTANCE_M`].
    Ycbv,
}

fn uniform(rng: &mut impl Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// RGB of a black body at `kelvin`, the largest channel 1 (Tanner Helland's fit to the CIE
/// data, 1000..40000 K).
pub fn kelvin_to_rgb(kelvin: f64) -> [f32; 3] {
    let t = kelvin.clamp(1000.0, 40000.0) / 100.0;
    let r = if t <= 66.0 {
        255.0
    } else {
        329.698_727_446 * (t - 60.0).powf(-0.133_204_759_2)
    };
    let g = if t <= 66.0 {
        99.470_802_586_1 * t.ln() - 161.119_568_166_1
    } else {
        288.122_169_528_3 * (t - 60.0).powf(-0.075_514_849_2)
    };
    let b = if t >= 66.0 {
        255.0
    } else if kelvin <= KELVIN_NO_BLUE {
        0.0
    } else {
        138.517_731_223_1 * (t - 10.0).ln() - 305.044_792_730_7
    };
    let c = [r, g, b].map(|v: f64| v.clamp(0.0, 255.0));
    let peak = c[0].max(c[1]).max(c[2]).max(1.0);
    c.map(|v| (v / peak) as f32)
}

/// Draws a frame's lights (camera frame) for a camera at `camera_from_world` looking at
/// `centre` (world).
pub fn sample_lighting(
    rng: &mut impl Rng,
    cfg: &LightsConfig,
    camera_from_world: &Pose,
    centre: Vector3<f64>,
) -> Lighting {
    let (lo, hi) = cfg.count;
    let n = rng
        .random_range(lo.min(hi)..=hi.max(lo))
        .clamp(1, MAX_LIGHTS);
    let per_light = 1.0 / (n as f64).sqrt();
    let mut lamps = Vec::with_capacity(n);
    let mut first_color = [1.0f32; 3];
    for i in 0..n {
        let el = uniform(rng, LIGHT_ELEVATION_RAD);
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        let dir_world = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let source = if rng.random::<f64>() < cfg.point_probability {
            let d = uniform(rng, cfg.point_distance_m);
            let p = camera_from_world.transform(&(centre + d * dir_world).into());
            LightSource::Point { position_cam: p }
        } else {
            let l = camera_from_world.r * dir_world;
            LightSource::Directional {
                direction_cam: [l.x, l.y, l.z],
            }
        };
        let temp = kelvin_to_rgb(uniform(rng, cfg.temperature_k));
        let tint = 1.0 + uniform(rng, (-cfg.tint, cfg.tint)) as f32;
        let strength = (uniform(rng, cfg.strength) * per_light) as f32;
        let color = [temp[0], temp[1] * tint, temp[2]].map(|c| c * strength);
        if i == 0 {
            first_color = [temp[0], temp[1] * tint, temp[2]];
        }
        lamps.push(Lamp { source, color });
    }
    let ambient = uniform(rng, cfg.ambient) as f32;
    // Half-saturated: the room's light mixes the lamp's colour with neutral bounce light.
    let ambient = first_color.map(|c| ambient * (0.5 + 0.5 * c));
    Lighting {
        ambient,
        lamps,
        specular: Vec::new(),
    }
}

/// Draws one surface's highlight (strength 0 = none).
pub fn sample_specular(rng: &mut impl Rng, cfg: &SpecularConfig) -> Specular {
    if rng.random::<f64>() >= cfg.probability {
        return Specular {
            strength: 0.0,
            shininess_log2: 0,
        };
    }
    let (lo, hi) = cfg.shininess_log2;
    Specular {
        strength: uniform(rng, cfg.strength) as f32,
        shininess_log2: rng
            .random_range(lo.min(hi)..=hi.max(lo))
            .min(MAX_SHININESS_LOG2),
    }
}

/// `k` jittered by `jitter`.
pub fn jitter_intrinsics(
    rng: &mut impl Rng,
    k: &Intrinsics,
    jitter: &IntrinsicsJitter,
) -> Intrinsics {
    let f = jitter.focal_fraction;
    let c = jitter.principal_px;
    Intrinsics {
        fx: k.fx * (1.0 + uniform(rng, (-f, f))),
        fy: k.fy * (1.0 + uniform(rng, (-f, f))),
        cx: k.cx + uniform(rng, (-c, c)),
        cy: k.cy + uniform(rng, (-c, c)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn colour_temperature_runs_from_warm_to_cold() {
        let warm = kelvin_to_rgb(2700.0);
        let day = kelvin_to_rgb(6600.0);
        let cold = kelvin_to_rgb(10000.0);
        assert!(warm[0] == 1.0 && warm[2] < 0.6, "{warm:?}");
        assert!(day.iter().all(|&c| c > 0.95), "{day:?}");
        assert!(cold[2] == 1.0 && cold[0] < 0.85, "{cold:?}");
        assert_eq!(kelvin_to_rgb(1500.0)[2], 0.0);
    }

    #[test]
    fn sampled_lights_respect_the_config() {
        let cfg = LightsConfig {
            count: (2, 3),
            point_probability: 1.0,
            ..LightsConfig::default()
        };
        let cam = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
        for seed in 0..10 {
            let l = sample_lighting(
                &mut ChaCha8Rng::seed_from_u64(seed),
                &cfg,
                &cam,
                Vector3::zeros(),
            );
            assert!((2..=3).contains(&l.lamps.len()));
            for lamp in &l.lamps {
                let LightSource::Point { position_cam } = lamp.source else {
                    panic!("point lights asked for")
                };
                // In world, above the table and within range of the centre.
                let d = (position_cam[0].powi(2)
                    + position_cam[1].powi(2)
                    + (position_cam[2] - 1.0).powi(2))
                .sqrt();
                assert!((0.5..=2.0).contains(&d), "{d}");
                assert!(lamp.color.iter().all(|&c| (0.0..=1.0).contains(&c)));
            }
            assert!(l.ambient.iter().all(|&a| (0.0..=0.45).contains(&a)));
        }
    }

    #[test]
    fn jitter_stays_in_range_and_moves_k() {
        let j = IntrinsicsJitter::default();
        let k = jitter_intrinsics(&mut ChaCha8Rng::seed_from_u64(1), &YCBV_INTRINSICS, &j);
        assert_ne!(k, YCBV_INTRINSICS);
        assert!((k.fx / YCBV_INTRINSICS.fx - 1.0).abs() <= 0.01);
        assert!((k.cx - YCBV_INTRINSICS.cx).abs() <= 3.0);
    }
}
