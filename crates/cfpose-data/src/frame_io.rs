//! One RGB-D frame from files, for `cfpose predict`: the camera file (BOP `camera.json` or a
//! `scene_camera.json` entry), the RGB and 16-bit depth PNGs, and the checks that catch a wrong
//! depth scale before it turns into silent garbage.

use std::path::Path;

use cfpose_geom::Intrinsics;
use serde_json::Value;

use crate::sample::FrameImages;
use crate::{DataError, MM_PER_M, Result, imageio};

/// BOP's default depth unit: 1 raw unit = 1 mm.
pub const DEFAULT_DEPTH_SCALE_MM: f64 = 1.0;
/// Depth farther than this (metres) is implausible for a tabletop RGB-D sensor.
pub const MAX_PLAUSIBLE_DEPTH_M: f64 = 20.0;
/// Depth nearer than this (metres) is implausible for any RGB-D sensor.
pub const MIN_PLAUSIBLE_DEPTH_M: f64 = 0.02;

/// What a camera file gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFile {
    pub intrinsics: Intrinsics,
    /// Image size, when the file states it.
    pub size: Option<(u32, u32)>,
    /// Millimetres per raw depth unit, when the file states it (`depth_scale`).
    pub depth_scale_mm: Option<f64>,
}

/// Reads a camera file: BOP `camera.json` (`fx`, `fy`, `cx`, `cy`, optional `width`,
/// `height`, `depth_scale`) or an object with a row-major `cam_K` (a `scene_camera.json`
/// entry). Errors name the file and the field.
pub fn read_camera(path: &Path) -> Result<CameraFile> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| DataError::invalid(path, "camera", format!("not JSON: {e}")))?;
    let Some(m) = v.as_object() else {
        return Err(DataError::invalid(path, "camera", "expected a JSON object"));
    };
    let num = |field: &str| -> Result<Option<f64>> {
        match m.get(field) {
            None | Some(Value::Null) => Ok(None),
            Some(x) => x.as_f64().map(Some).ok_or_else(|| {
                DataError::invalid(path, field, format!("expected a number, found {x}"))
            }),
        }
    };
    let intrinsics = if let Some(k) = m.get("cam_K") {
        let vals: Vec<f64> = k
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_default();
        let k9: [f64; 9] = vals.try_into().map_err(|_| {
            DataError::invalid(path, "cam_K", "expected 9 numbers (row-major 3x3 K)")
        })?;
        Intrinsics::from_k_row_major(&k9)
            .map_err(|e| DataError::invalid(path, "cam_K", e.to_string()))?
    } else {
        let mut f = [0.0; 4];
        for (slot, name) in f.iter_mut().zip(["fx", "fy", "cx", "cy"]) {
            *slot = num(name)?.ok_or_else(|| {
                DataError::invalid(path, name, "missing (need fx, fy, cx, cy or cam_K)")
            })?;
        }
        Intrinsics::new(f[0], f[1], f[2], f[3])
            .map_err(|e| DataError::invalid(path, "fx/fy/cx/cy", e.to_string()))?
    };
    let size = match (num("width")?, num("height")?) {
        (Some(w), Some(h)) if w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 => {
            Some((w as u32, h as u32))
        }
        (None, None) => None,
        (w, h) => {
            return Err(DataError::invalid(
                path,
                "width/height",
                format!("expected two positive integers, found {w:?} x {h:?}"),
            ));
        }
    };
    let depth_scale_mm = num("depth_scale")?;
    if let Some(s) = depth_scale_mm
        && !(s > 0.0 && s.is_finite())
    {
        return Err(DataError::invalid(
            path,
            "depth_scale",
            format!("{s} is not positive"),
        ));
    }
    Ok(CameraFile {
        intrinsics,
        size,
        depth_scale_mm,
    })
}

/// Reads an RGB PNG/JPEG and a 16-bit depth PNG of the same size, converts depth with
/// `depth_scale_mm` (millimetres per raw unit) and checks that it is plausible: the sizes
/// must agree (with each other and with `expected`), depth must be 16-bit, and the valid depth
/// must not lie entirely beyond [`MAX_PLAUSIBLE_DEPTH_M`] or entirely under
/// [`MIN_PLAUSIBLE_DEPTH_M`] (the sign of a wrong depth scale). A depth image with no valid
/// pixel is an error.
pub fn load_rgbd(
    rgb_path: &Path,
    depth_path: &Path,
    depth_scale_mm: f64,
    expected: Option<(u32, u32)>,
) -> Result<FrameImages> {
    if !(depth_scale_mm > 0.0 && depth_scale_mm.is_finite()) {
        return Err(DataError::Config {
            field: "depth_scale".into(),
            reason: format!("{depth_scale_mm} is not a positive number of mm per raw unit"),
        });
    }
    let rgb = imageio::read_rgb(rgb_path, expected)?;
    let raw = imageio::read_depth_raw(depth_path, None)?;
    if (raw.width(), raw.height()) != (rgb.width(), rgb.height()) {
        return Err(DataError::invalid(
            depth_path,
            "size",
            format!(
                "depth is {}x{} but the RGB image {} is {}x{}",
                raw.width(),
                raw.height(),
                rgb_path.display(),
                rgb.width(),
                rgb.height()
            ),
        ));
    }
    let depth_m = imageio::depth_to_metres(&raw, depth_scale_mm);
    check_depth_plausible(&depth_m, depth_path, depth_scale_mm)?;
    FrameImages::new(rgb, depth_m)
}

/// The plausibility check of [`load_rgbd`] on depth in metres.
pub fn check_depth_plausible(depth_m: &[f32], path: &Path, depth_scale_mm: f64) -> Result<()> {
    let valid: Vec<f32> = depth_m
        .iter()
        .copied()
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if valid.is_empty() {
        return Err(DataError::invalid(
            path,
            "depth",
            "no pixel has a depth reading",
        ));
    }
    let (lo, hi) = valid
        .iter()
        .fold((f32::INFINITY, 0.0f32), |(a, b), &d| (a.min(d), b.max(d)));
    let hint = |what: &str| {
        format!(
            "every depth reading is {what} ({:.3}..{:.3} m at a depth scale of {depth_scale_mm} \
             mm per unit); the depth scale is probably wrong (BOP default 1.0, YCB-Video 0.1; \
             raw value x scale = mm)",
            lo, hi
        )
    };
    if f64::from(lo) > MAX_PLAUSIBLE_DEPTH_M {
        return Err(DataError::invalid(
            path,
            "depth_scale",
            hint(&format!("farther than {MAX_PLAUSIBLE_DEPTH_M} m")),
        ));
    }
    if f64::from(hi) < MIN_PLAUSIBLE_DEPTH_M {
        return Err(DataError::invalid(
            path,
            "depth_scale",
            hint(&format!(
                "nearer than {:.0} mm",
                MIN_PLAUSIBLE_DEPTH_M * MM_PER_M
            )),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, ImageBuffer, Luma, RgbImage};

    fn write_pair(
        dir: &Path,
        w: u32,
        h: u32,
        raw: u16,
        dw: u32,
    ) -> (std::path::PathBuf, std::path::PathBuf) {
        let rgb = dir.join("a.png");
        let depth = dir.join("a_depth.png");
        imageio::write_rgb(&rgb, &RgbImage::new(w, h)).unwrap();
        let d: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_pixel(dw, h, Luma([raw]));
        imageio::write_depth16(&depth, &d).unwrap();
        (rgb, depth)
    }

    #[test]
    fn camera_files_of_both_layouts_and_their_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.json");
        std::fs::write(
            &p,
            r#"{"fx": 500, "fy": 501, "cx": 320, "cy": 240, "width": 640, "height": 480, "depth_scale": 0.1}"#,
        )
        .unwrap();
        let c = read_camera(&p).unwrap();
        assert_eq!(
            c.intrinsics,
            Intrinsics::new(500.0, 501.0, 320.0, 240.0).unwrap()
        );
        assert_eq!(c.size, Some((640, 480)));
        assert_eq!(c.depth_scale_mm, Some(0.1));
        std::fs::write(&p, r#"{"cam_K": [500, 0, 320, 0, 501, 240, 0, 0, 1]}"#).unwrap();
        let c = read_camera(&p).unwrap();
        assert_eq!(c.intrinsics.fy, 501.0);
        assert_eq!((c.size, c.depth_scale_mm), (None, None));
        for (text, field) in [
            (r#"{"fx": 500, "fy": 500, "cx": 1}"#, "cy"),
            (r#"{"fx": "a", "fy": 500, "cx": 1, "cy": 1}"#, "fx"),
            (r#"{"cam_K": [1, 2]}"#, "cam_K"),
            (r#"{"fx": -5, "fy": 500, "cx": 1, "cy": 1}"#, "fx/fy/cx/cy"),
            (
                r#"{"fx": 5, "fy": 5, "cx": 1, "cy": 1, "width": 64}"#,
                "width/height",
            ),
            (
                r#"{"fx": 5, "fy": 5, "cx": 1, "cy": 1, "depth_scale": 0}"#,
                "depth_scale",
            ),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = read_camera(&p).unwrap_err().to_string();
            assert!(
                e.contains(field) && e.contains("camera.json"),
                "{text}: {e}"
            );
        }
        let e = read_camera(&dir.path().join("none.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.json"), "{e}");
    }

    #[test]
    fn rgbd_pairs_load_in_metres_and_bad_pairs_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let (rgb, depth) = write_pair(dir.path(), 8, 6, 850, 8);
        let f = load_rgbd(&rgb, &depth, 1.0, Some((8, 6))).unwrap();
        assert!((f.depth_m[0] - 0.85).abs() < 1e-6);
        let f = load_rgbd(&rgb, &depth, 0.1, None).unwrap();
        assert!((f.depth_m[5] - 0.085).abs() < 1e-6);
        // A depth scale that puts everything beyond 20 m.
        let e = load_rgbd(&rgb, &depth, 100.0, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("farther than 20 m") && e.contains("depth scale"),
            "{e}"
        );
        // And one that puts everything under 2 cm.
        let e = load_rgbd(&rgb, &depth, 0.01, None).unwrap_err().to_string();
        assert!(e.contains("nearer than 20 mm"), "{e}");
        // Sizes that differ.
        let (rgb2, depth2) = write_pair(dir.path(), 8, 6, 850, 9);
        let e = load_rgbd(&rgb2, &depth2, 1.0, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("9x6") && e.contains("8x6") && e.contains("a_depth.png"),
            "{e}"
        );
        // The camera's size disagrees.
        let (rgb, depth) = write_pair(dir.path(), 8, 6, 850, 8);
        let e = load_rgbd(&rgb, &depth, 1.0, Some((640, 480)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("640x480"), "{e}");
        // 8-bit depth.
        imageio::write_mask(&depth, &GrayImage::from_pixel(8, 6, Luma([200]))).unwrap();
        let e = load_rgbd(&rgb, &depth, 1.0, None).unwrap_err().to_string();
        assert!(e.contains("8-bit depth"), "{e}");
        // No reading at all.
        let (rgb, depth) = write_pair(dir.path(), 8, 6, 0, 8);
        let e = load_rgbd(&rgb, &depth, 1.0, None).unwrap_err().to_string();
        assert!(e.contains("no pixel has a depth"), "{e}");
        assert!(load_rgbd(&rgb, &depth, f64::NAN, None).is_err());
    }
}
