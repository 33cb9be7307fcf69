//! Pinhole intrinsics, OpenCV convention: x right, y down, z forward, pixel centres at integer
//! coordinates, `s [u v 1]^T = K x_cam`.

use serde::{Deserialize, Serialize};

use crate::{GeomError, Vec3};

/// Pinhole camera intrinsics (pixels). Skew is not modelled: every dataset we read has none.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Largest |entry| tolerated where K must hold 0 or 1 (files round to ~1e-6).
const K_STRUCTURE_TOLERANCE: f64 = 1e-6;

impl Intrinsics {
    /// Intrinsics from focal lengths and principal point, checked.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self, GeomError> {
        let k = Self { fx, fy, cx, cy };
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) {
            return Err(GeomError::NonFinite { what: "intrinsics" });
        }
        if fx <= 0.0 || fy <= 0.0 {
            return Err(GeomError::Intrinsics {
                reason: format!("focal lengths must be positive (fx {fx}, fy {fy})"),
            });
        }
        Ok(k)
    }

    /// From a row-major 3x3 K (`cam_K` in BOP): `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub fn from_k_row_major(k: &[f64; 9]) -> Result<Self, GeomError> {
        let structural = [
            (1, 0.0, "K[0][1] (skew)"),
            (3, 0.0, "K[1][0]"),
            (6, 0.0, "K[2][0]"),
            (7, 0.0, "K[2][1]"),
            (8, 1.0, "K[2][2]"),
        ];
        for (idx, want, name) in structural {
            if !k[idx].is_finite() || (k[idx] - want).abs() > K_STRUCTURE_TOLERANCE {
                return Err(GeomError::Intrinsics {
                    reason: format!("{name} must be {want}, found {}", k[idx]),
                });
            }
        }
        Self::new(k[0], k[4], k[2], k[5])
    }

    /// K as 9 numbers, row-major.
    pub fn k_row_major(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// Projects a camera-frame point to pixel coordinates; `None` when z <= 0.
    #[inline]
    pub fn project(&self, p: &Vec3) -> Option<[f64; 2]> {
        if p[2] <= 0.0 {
            return None;
        }
        Some(self.project_unchecked(p))
    }

    /// Projects without the z > 0 check (bop_toolkit's `project_pts` does the same division).
    #[inline]
    pub fn project_unchecked(&self, p: &Vec3) -> [f64; 2] {
        [
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ]
    }

    /// Back-projects pixel (u, v) with depth z (metres, along the optical axis) to a point.
    #[inline]
    pub fn backproject(&self, u: f64, v: f64, depth_m: f64) -> Vec3 {
        [
            (u - self.cx) * depth_m / self.fx,
            (v - self.cy) * depth_m / self.fy,
            depth_m,
        ]
    }

    /// These intrinsics for an image scaled by `s` (e.g. 0.5 for half resolution), keeping the
    /// integer-pixel-centre convention.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            fx: self.fx * s,
            fy: self.fy * s,
            cx: (self.cx + 0.5) * s - 0.5,
            cy: (self.cy + 0.5) * s - 0.5,
        }
    }
}

/// A window of a depth image with its camera: what [`crate::turns`] needs to tell a pose
/// that puts surface where the camera sees through to something farther away.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthView {
    /// The whole image's intrinsics (the window keeps the image's pixel coordinates).
    pub intrinsics: Intrinsics,
    /// The window's first column and row in the image.
    pub origin: (u32, u32),
    /// The window's width and height, pixels.
    pub size: (u32, u32),
    /// Row-major over the window, metres; zero or non-finite where nothing was measured.
    pub depth_m: Vec<f32>,
}

impl DepthView {
    /// A view, checked: one depth per window pixel.
    pub fn new(
        intrinsics: Intrinsics,
        origin: (u32, u32),
        size: (u32, u32),
        depth_m: Vec<f32>,
    ) -> Result<Self, GeomError> {
        if depth_m.len() != size.0 as usize * size.1 as usize {
            return Err(GeomError::DepthView {
                reason: format!(
                    "a window of {}x{} pixels holds {} depths",
                    size.0,
                    size.1,
                    depth_m.len()
                ),
            });
        }
        Ok(Self {
            intrinsics,
            origin,
            size,
            depth_m,
        })
    }

    /// The measured depth (metres) at the pixel nearest to image coordinates `(u, v)`
    /// (column, row); `None` outside the window or where nothing was measured.
    #[inline]
    pub fn depth_at(&self, u: f64, v: f64) -> Option<f32> {
        let (c, r) = (u.round(), v.round());
        let (c0, r0) = (f64::from(self.origin.0), f64::from(self.origin.1));
        if !(c >= c0 && r >= r0) {
            return None;
        }
        let (c, r) = ((c - c0) as usize, (r - r0) as usize);
        if c >= self.size.0 as usize || r >= self.size.1 as usize {
            return None;
        }
        let d = self.depth_m[r * self.size.0 as usize + c];
        (d.is_finite() && d > 0.0).then_some(d)
    }
}

/// The depth image (metres, row-major, `width`×`height`; +inf where no point lands) that
/// the surface points `points` (camera frame) show: each point covers the square of pixels
/// around its projection that the gap to its neighbours (`spacing_m`, the points' sampling
/// step) spans at its depth, at most [`MAX_SPLAT_HALF_PX`] pixels either side, and each
/// pixel keeps the nearest point's depth. A surface sampled densely enough shows no holes;
/// its outline grows by at most half a sampling step.
pub fn splat_depth(
    points: impl IntoIterator<Item = Vec3>,
    k: &Intrinsics,
    width: u32,
    height: u32,
    spacing_m: f64,
) -> Vec<f32> {
    let (w, h) = (width as i64, height as i64);
    let mut depth = vec![f32::INFINITY; (w * h) as usize];
    for p in points {
        let z = p[2];
        let Some([u, v]) = k.project(&p).filter(|uv| uv.iter().all(|c| c.is_finite())) else {
            continue;
        };
        let half = (0.5 * spacing_m * k.fx.max(k.fy) / z)
            .ceil()
            .clamp(0.0, MAX_SPLAT_HALF_PX as f64) as i64;
        let (c, r) = (u.floor() as i64, v.floor() as i64);
        if c + half < 0 || r + half < 0 || c - half >= w || r - half >= h {
            continue;
        }
        let zf = z as f32;
        for y in (r - half).max(0)..=(r + half).min(h - 1) {
            for x in (c - half).max(0)..=(c + half).min(w - 1) {
                let d = &mut depth[(y * w + x) as usize];
                if zf < *d {
                    *d = zf;
                }
            }
        }
    }
    depth
}

/// The largest half-width of a point's square in [`splat_depth`], pixels.
pub const MAX_SPLAT_HALF_PX: usize = 6;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_splatted_plane_has_no_holes_and_keeps_the_nearest_depth() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 50.0,
        };
        // A 20 cm square at 1 m sampled every 5 mm (0.5 px apart: squares of 1 px either
        // side), and a 2 cm square in front of its centre at 0.5 m.
        let step = 0.005;
        let mut pts: Vec<Vec3> = Vec::new();
        for i in 0..=40 {
            for j in 0..=40 {
                pts.push([-0.1 + step * i as f64, -0.1 + step * j as f64, 1.0]);
            }
        }
        for i in 0..=4 {
            for j in 0..=4 {
                pts.push([-0.01 + step * i as f64, -0.01 + step * j as f64, 0.5]);
            }
        }
        let d = splat_depth(pts, &k, 100, 100, step);
        let at = |x: usize, y: usize| d[y * 100 + x];
        // The plane covers pixels 40..60 without a hole, at 1 m, and nothing beyond its
        // outline grown by a pixel.
        for y in 41..59 {
            for x in 41..59 {
                assert!(at(x, y).is_finite(), "hole at {x}, {y}");
            }
        }
        assert_eq!(at(42, 42), 1.0);
        assert!(at(35, 50).is_infinite() && at(50, 65).is_infinite());
        // The near square wins where it lies.
        assert_eq!(at(50, 50), 0.5);
        // Points behind the camera are skipped.
        let behind = splat_depth([[0.0, 0.0, -1.0]], &k, 100, 100, step);
        assert!(behind.iter().all(|z| z.is_infinite()));
    }

    /// YCB-Video camera 1 (reference_spec §12.5).
    fn ycb_cam() -> Intrinsics {
        Intrinsics::new(1066.778, 1067.487, 312.9869, 241.3109).unwrap()
    }

    #[test]
    fn project_backproject_round_trip() {
        let k = ycb_cam();
        let p = [0.05, -0.02, 0.8];
        let [u, v] = k.project(&p).unwrap();
        // Hand-computed: 1066.778 * 0.0625 + 312.9869.
        assert!((u - 379.660_525).abs() < 1e-6);
        let back = k.backproject(u, v, 0.8);
        for i in 0..3 {
            assert!((back[i] - p[i]).abs() < 1e-12);
        }
        assert!(k.project(&[0.0, 0.0, -1.0]).is_none());
        // The principal point is the image of the optical axis.
        assert_eq!(k.project(&[0.0, 0.0, 2.0]).unwrap(), [k.cx, k.cy]);
    }

    #[test]
    fn k_matrix_is_checked() {
        let k = ycb_cam();
        assert_eq!(Intrinsics::from_k_row_major(&k.k_row_major()).unwrap(), k);
        let mut bad = k.k_row_major();
        bad[1] = 3.0;
        let err = Intrinsics::from_k_row_major(&bad).unwrap_err();
        assert!(err.to_string().contains("skew"), "{err}");
        bad = k.k_row_major();
        bad[0] = -1.0;
        assert!(Intrinsics::from_k_row_major(&bad).is_err());
    }

    #[test]
    fn scaling_keeps_pixel_centres() {
        let k = Intrinsics::new(100.0, 100.0, 49.5, 49.5).unwrap(); // centre of a 100 px image
        let h = k.scaled(0.5);
        assert_eq!((h.cx, h.cy), (24.5, 24.5)); // centre of a 50 px image
    }
}
