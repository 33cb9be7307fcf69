//! Writing synthetic frames: fast PNG encoding, the example contact sheet, and the output
//! folder discipline (build in a temporary sibling, then rename, so a failure never leaves a
//! half-written dataset where the user asked for one).

use std::fs;
use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};

use super::frame::Frame;
use crate::imageio::MASK_ON;
use crate::{DataError, Result};

/// Frames shown on the contact sheet.
pub const CONTACT_SHEET_FRAMES: usize = 4;
/// Tiles per row of the contact sheet.
const CONTACT_SHEET_COLUMNS: usize = 2;
/// File name of the contact sheet at the dataset root.
pub const CONTACT_SHEET: &str = "contact_sheet.png";
/// Outline colours per instance on the contact sheet, cycled.
const OUTLINE_COLORS: [[u8; 3]; 6] = [
    [255, 40, 40],
    [40, 255, 40],
    [60, 120, 255],
    [255, 230, 0],
    [255, 0, 255],
    [0, 255, 255],
];

/// zlib effort for the PNGs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum PngCompression {
    /// The `png` crate's `Compression::Fast` (fdeflate): several times faster than the
    /// default at slightly larger files; what keeps `synth` above 25 frames/s.
    #[default]
    Fast,
    /// The `png` crate's default (`Balanced`).
    Balanced,
}

fn image_error(path: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::Image {
        path: path.to_path_buf(),
        reason: format!("cannot encode PNG: {e}"),
    }
}

/// Encodes a PNG. `data` is row-major; 16-bit samples are given big-endian as PNG stores them.
fn encode_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
    compression: PngCompression,
) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width, height);
        enc.set_color(color);
        enc.set_depth(depth);
        enc.set_compression(match compression {
            PngCompression::Fast => png::Compression::Fast,
            PngCompression::Balanced => png::Compression::Balanced,
        });
        let mut writer = enc.write_header().map_err(|e| image_error(path, e))?;
        writer
            .write_image_data(data)
            .map_err(|e| image_error(path, e))?;
    }
    Ok(bytes)
}

/// Writes a file that lives inside the temporary output folder: no fsync or rename per file,
/// since the whole folder is renamed into place (or removed) at the end.
fn write_plain(path: &Path, bytes: &[u8]) -> Result<()> {
    fs::write(path, bytes).map_err(|e| DataError::io(path, e))
}

fn write_gray(path: &Path, img: &GrayImage, c: PngCompression) -> Result<()> {
    let b = encode_png(
        path,
        img.width(),
        img.height(),
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        img.as_raw(),
        c,
    )?;
    write_plain(path, &b)
}

/// Writes an RGB PNG (outside the per-file fast path too: the contact sheet).
pub fn write_rgb_png(path: &Path, img: &RgbImage, c: PngCompression) -> Result<()> {
    let b = encode_png(
        path,
        img.width(),
        img.height(),
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        img.as_raw(),
        c,
    )?;
    write_plain(path, &b)
}

/// Creates the image folders of a scene.
pub fn create_scene_dirs(scene_dir: &Path) -> Result<()> {
    for sub in ["rgb", "depth", "mask", "mask_visib"] {
        let d = scene_dir.join(sub);
        fs::create_dir_all(&d).map_err(|e| DataError::io(&d, e))?;
    }
    Ok(())
}

/// Writes a frame's rgb, depth and masks under their BOP names in `scene_dir`.
pub fn write_frame_images(
    scene_dir: &Path,
    im_id: u32,
    frame: &Frame,
    c: PngCompression,
) -> Result<()> {
    write_rgb_png(
        &scene_dir.join(format!("rgb/{im_id:06}.png")),
        &frame.rgb,
        c,
    )?;
    let depth_path = scene_dir.join(format!("depth/{im_id:06}.png"));
    let be: Vec<u8> = frame.depth.iter().flat_map(|v| v.to_be_bytes()).collect();
    let b = encode_png(
        &depth_path,
        frame.depth.width(),
        frame.depth.height(),
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &be,
        c,
    )?;
    write_plain(&depth_path, &b)?;
    for (gt, inst) in frame.instances.iter().enumerate() {
        let name = format!("{im_id:06}_{gt:06}.png");
        write_gray(&scene_dir.join("mask").join(&name), &inst.mask, c)?;
        write_gray(
            &scene_dir.join("mask_visib").join(&name),
            &inst.mask_visib,
            c,
        )?;
    }
    Ok(())
}

/// A frame's colour image with each instance's visible mask outlined.
pub fn outlined(frame: &Frame) -> RgbImage {
    let mut img = frame.rgb.clone();
    let (w, h) = (img.width() as i64, img.height() as i64);
    for (i, inst) in frame.instances.iter().enumerate() {
        let color = OUTLINE_COLORS[i % OUTLINE_COLORS.len()];
        let on = |x: i64, y: i64| {
            x >= 0
                && y >= 0
                && x < w
                && y < h
                && inst.mask_visib.get_pixel(x as u32, y as u32).0[0] == MASK_ON
        };
        for y in 0..h {
            for x in 0..w {
                if on(x, y) && !(on(x - 1, y) && on(x + 1, y) && on(x, y - 1) && on(x, y + 1)) {
                    img.put_pixel(x as u32, y as u32, image::Rgb(color));
                }
            }
        }
    }
    img
}

/// Tiles outlined frames into one image, `CONTACT_SHEET_COLUMNS` per row.
pub fn contact_sheet(tiles: &[RgbImage]) -> RgbImage {
    let Some(first) = tiles.first() else {
        return RgbImage::new(1, 1);
    };
    let (tw, th) = (first.width(), first.height());
    let cols = tiles.len().min(CONTACT_SHEET_COLUMNS) as u32;
    let rows = tiles.len().div_ceil(CONTACT_SHEET_COLUMNS) as u32;
    let mut sheet = RgbImage::new(cols * tw, rows * th);
    for (i, t) in tiles.iter().enumerate() {
        let (cx, cy) = (
            (i % CONTACT_SHEET_COLUMNS) as u32 * tw,
            (i / CONTACT_SHEET_COLUMNS) as u32 * th,
        );
        for (x, y, p) in t.enumerate_pixels() {
            if x < tw && y < th {
                sheet.put_pixel(cx + x, cy + y, *p);
            }
        }
    }
    sheet
}

/// A temporary sibling folder of `out` that is removed on drop unless [`TempDir::keep`]
/// was called.
#[derive(Debug)]
pub struct TempDir {
    pub path: PathBuf,
    armed: bool,
}

impl TempDir {
    /// Creates `.<name>.<tag>-<pid>` next to `out` (an old one from a crashed run is cleared).
    pub fn beside(out: &Path, tag: &str) -> Result<Self> {
        let path = sibling(out, tag);
        if path.exists() {
            fs::remove_dir_all(&path).map_err(|e| DataError::io(&path, e))?;
        }
        fs::create_dir_all(&path).map_err(|e| DataError::io(&path, e))?;
        Ok(Self { path, armed: true })
    }

    /// Disarms the clean-up (the folder was renamed into place).
    pub fn keep(mut self) {
        self.armed = false;
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if self.armed {
            // Best effort: the error that got us here is what the user needs to see.
            let _ = fs::remove_dir_all(&self.path);
        }
    }
}

/// `.<name>.<tag>-<pid>` in the parent of `out`.
pub fn sibling(out: &Path, tag: &str) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    parent.join(format!(".{name}.{tag}-{}", std::process::id()))
}

/// Moves `from` to `to` by rename.
pub fn rename(from: &Path, to: &Path) -> Result<()> {
    fs::rename(from, to).map_err(|e| DataError::io(to, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_dir_is_removed_unless_kept() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("ds");
        let t = TempDir::beside(&out, "t").unwrap();
        let p = t.path.clone();
        fs::write(p.join("x"), b"1").unwrap();
        drop(t);
        assert!(!p.exists());
        let t = TempDir::beside(&out, "t").unwrap();
        let p = t.path.clone();
        t.keep();
        assert!(p.is_dir());
    }

    #[test]
    fn sixteen_bit_png_round_trips() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("d.png");
        let vals: Vec<u16> = vec![0, 1, 300, 65535, 5000, 7];
        let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
        let b = encode_png(
            &p,
            3,
            2,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &be,
            PngCompression::Fast,
        )
        .unwrap();
        write_plain(&p, &b).unwrap();
        let back = crate::imageio::read_depth_raw(&p, Some((3, 2))).unwrap();
        assert_eq!(back.as_raw(), &vals);
    }
}
