//! Reading the images of a frame (RGB, 16-bit depth, masks, labels) with size and type checks,
//! and atomic PNG writers for the synthetic-data generator.
//!
//! Every reader takes the size the dataset states (`expected = Some((width, height))`) and
//! reports a mismatch as an error naming the file and both sizes, so a wrong image never
//! reaches the sample builder silently. Depth stays raw (16-bit units) until
//! [`depth_to_metres`] applies the frame's `depth_scale_mm`.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, GrayImage, ImageBuffer, ImageFormat, Luma, RgbImage};

use crate::{DataError, Result, io};

/// A raw 16-bit depth image (sensor units; multiply by `depth_scale_mm` for millimetres).
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// Mask value of an object pixel, as BOP writes masks.
pub const MASK_ON: u8 = 255;

/// Channel value of a white (object) pixel in LineMOD's 3-channel masks.
const WHITE: u8 = 255;

fn image_error(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::Image {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Decodes any supported image file (PNG in the default build).
fn decode(path: &Path) -> Result<DynamicImage> {
    let bytes = io::read_bytes(path)?;
    image::load_from_memory(&bytes).map_err(|e| image_error(path, format!("cannot decode: {e}")))
}

/// Checks `(width, height)` against the expected size, when one is given.
fn check_size(path: &Path, actual: (u32, u32), expected: Option<(u32, u32)>) -> Result<()> {
    match expected {
        Some(want) if want != actual => Err(image_error(
            path,
            format!(
                "size {}x{}, expected {}x{} (width x height)",
                actual.0, actual.1, want.0, want.1
            ),
        )),
        _ => Ok(()),
    }
}

/// A short name of the pixel layout, for error messages.
fn layout_name(img: &DynamicImage) -> &'static str {
    match img {
        DynamicImage::ImageLuma8(_) => "8-bit grey",
        DynamicImage::ImageLumaA8(_) => "8-bit grey+alpha",
        DynamicImage::ImageRgb8(_) => "8-bit RGB",
        DynamicImage::ImageRgba8(_) => "8-bit RGBA",
        DynamicImage::ImageLuma16(_) => "16-bit grey",
        DynamicImage::ImageLumaA16(_) => "16-bit grey+alpha",
        DynamicImage::ImageRgb16(_) => "16-bit RGB",
        DynamicImage::ImageRgba16(_) => "16-bit RGBA",
        _ => "floating-point or other",
    }
}

/// Reads the `(width, height)` of an image from its header only (no pixel decoding).
pub fn png_size(path: &Path) -> Result<(u32, u32)> {
    image::ImageReader::open(path)
        .map_err(|e| DataError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?
        .into_dimensions()
        .map_err(|e| image_error(path, format!("cannot read header: {e}")))
}

/// Reads an 8-bit colour image as RGB. Alpha is dropped (some YCB-Video `-color.png` carry
/// it, DenseFusion drops it too); grey images are replicated into the three channels.
/// 16-bit colour is rejected.
pub fn read_rgb(path: &Path, expected: Option<(u32, u32)>) -> Result<RgbImage> {
    let img = decode(path)?;
    check_size(path, (img.width(), img.height()), expected)?;
    match img {
        DynamicImage::ImageRgb8(rgb) => Ok(rgb),
        DynamicImage::ImageRgba8(_)
        | DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLumaA8(_) => Ok(img.to_rgb8()),
        other => Err(image_error(
            path,
            format!(
                "{} colour image; expected 8-bit RGB, RGBA or grey",
                layout_name(&other)
            ),
        )),
    }
}

/// Reads a 16-bit single-channel depth PNG, raw units. An 8-bit file is an error (it would
/// silently lose range).
pub fn read_depth_raw(path: &Path, expected: Option<(u32, u32)>) -> Result<DepthImage> {
    let img = decode(path)?;
    check_size(path, (img.width(), img.height()), expected)?;
    match img {
        DynamicImage::ImageLuma16(d) => Ok(d),
        DynamicImage::ImageLuma8(_) => Err(image_error(path, "8-bit depth; expected 16-bit")),
        other => Err(image_error(
            path,
            format!(
                "{} depth; expected 16-bit single-channel",
                layout_name(&other)
            ),
        )),
    }
}

/// Converts raw depth to metres, row-major, one value per pixel: `raw * depth_scale_mm /
/// 1000`. A raw 0 (no reading) stays 0.
pub fn depth_to_metres(raw: &DepthImage, depth_scale_mm: f64) -> Vec<f32> {
    let scale_m = depth_scale_mm / crate::MM_PER_M;
    raw.as_raw()
        .iter()
        .map(|&v| (f64::from(v) * scale_m) as f32)
        .collect()
}

/// Reads an object mask and returns it as 255 (object) / 0 (background).
///
/// A single-channel file counts every nonzero pixel as object (BOP masks are 255/0). A
/// 3-channel file (LineMOD `mask/`) counts white pixels, (255, 255, 255), as object, the
/// exact comparison DenseFusion's loader makes. Alpha, when present, is ignored.
pub fn read_mask(path: &Path, expected: Option<(u32, u32)>) -> Result<GrayImage> {
    let img = decode(path)?;
    check_size(path, (img.width(), img.height()), expected)?;
    let binarise = |on: bool| if on { MASK_ON } else { 0 };
    match img {
        DynamicImage::ImageLuma8(g) => Ok(GrayImage::from_fn(g.width(), g.height(), |x, y| {
            Luma([binarise(g[(x, y)][0] != 0)])
        })),
        DynamicImage::ImageLumaA8(_) => {
            let g = img.to_luma8();
            Ok(GrayImage::from_fn(g.width(), g.height(), |x, y| {
                Luma([binarise(g[(x, y)][0] != 0)])
            }))
        }
        DynamicImage::ImageRgb8(_) | DynamicImage::ImageRgba8(_) => {
            let c = img.to_rgb8();
            Ok(GrayImage::from_fn(c.width(), c.height(), |x, y| {
                Luma([binarise(c[(x, y)].0.iter().all(|&v| v == WHITE))])
            }))
        }
        other => Err(image_error(
            path,
            format!(
                "{} mask; expected 8-bit grey or 8-bit RGB",
                layout_name(&other)
            ),
        )),
    }
}

/// Reads an 8-bit per-pixel class label image (YCB-Video `-label.png`: class index, 0 =
/// background), values unchanged.
pub fn read_label(path: &Path, expected: Option<(u32, u32)>) -> Result<GrayImage> {
    let img = decode(path)?;
    check_size(path, (img.width(), img.height()), expected)?;
    match img {
        DynamicImage::ImageLuma8(g) => Ok(g),
        other => Err(image_error(
            path,
            format!(
                "{} label image; expected 8-bit single-channel",
                layout_name(&other)
            ),
        )),
    }
}

/// Encodes as PNG in memory and writes atomically.
fn write_png(path: &Path, img: DynamicImage) -> Result<()> {
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, ImageFormat::Png)
        .map_err(|e| image_error(path, format!("cannot encode PNG: {e}")))?;
    io::write_atomic(path, buf.get_ref())
}

/// Writes an 8-bit RGB PNG atomically (whatever the extension says, the content is PNG).
pub fn write_rgb(path: &Path, img: &RgbImage) -> Result<()> {
    write_png(path, DynamicImage::ImageRgb8(img.clone()))
}

/// Writes a 16-bit single-channel depth PNG (raw units) atomically.
pub fn write_depth16(path: &Path, img: &DepthImage) -> Result<()> {
    write_png(path, DynamicImage::ImageLuma16(img.clone()))
}

/// Writes an 8-bit single-channel mask PNG (255 = object) atomically.
pub fn write_mask(path: &Path, img: &GrayImage) -> Result<()> {
    write_png(path, DynamicImage::ImageLuma8(img.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, Rgba, RgbaImage};

    fn tmp() -> tempfile::TempDir {
        tempfile::tempdir().unwrap()
    }

    #[test]
    fn rgb_round_trip_drops_alpha_and_accepts_grey() {
        let d = tmp();
        let p = d.path().join("a/rgb.png");
        let img = RgbImage::from_fn(4, 3, |x, y| Rgb([x as u8, y as u8, 7]));
        write_rgb(&p, &img).unwrap();
        assert_eq!(read_rgb(&p, Some((4, 3))).unwrap(), img);
        assert_eq!(png_size(&p).unwrap(), (4, 3));

        let rgba = RgbaImage::from_fn(2, 2, |x, _| Rgba([10, 20, x as u8, 0]));
        let pa = d.path().join("rgba.png");
        DynamicImage::ImageRgba8(rgba).save(&pa).unwrap();
        let back = read_rgb(&pa, None).unwrap();
        assert_eq!(back[(1, 0)], Rgb([10, 20, 1]));

        let pg = d.path().join("grey.png");
        write_mask(&pg, &GrayImage::from_pixel(2, 2, Luma([90]))).unwrap();
        assert_eq!(read_rgb(&pg, None).unwrap()[(0, 0)], Rgb([90, 90, 90]));
    }

    #[test]
    fn size_mismatch_names_file_and_both_sizes() {
        let d = tmp();
        let p = d.path().join("000003.png");
        write_rgb(&p, &RgbImage::new(4, 3)).unwrap();
        let e = read_rgb(&p, Some((640, 480))).unwrap_err().to_string();
        assert!(
            e.contains("000003.png") && e.contains("4x3") && e.contains("640x480"),
            "{e}"
        );
        let e = read_mask(&p, Some((3, 4))).unwrap_err().to_string();
        assert!(e.contains("expected 3x4"), "{e}");
    }

    #[test]
    fn depth_reads_16_bit_and_rejects_8_bit() {
        let d = tmp();
        let p = d.path().join("depth.png");
        let raw = DepthImage::from_fn(3, 2, |x, y| Luma([(x * 1000 + y) as u16]));
        write_depth16(&p, &raw).unwrap();
        let back = read_depth_raw(&p, Some((3, 2))).unwrap();
        assert_eq!(back, raw);
        let m = depth_to_metres(&back, 0.1);
        assert_eq!(m[0], 0.0);
        assert!((m[2] - 0.2).abs() < 1e-7, "{m:?}"); // raw 2000 * 0.1 mm
        assert_eq!(m.len(), 6);

        let p8 = d.path().join("depth8.png");
        write_mask(&p8, &GrayImage::new(3, 2)).unwrap();
        let e = read_depth_raw(&p8, None).unwrap_err().to_string();
        assert!(
            e.contains("depth8.png") && e.contains("8-bit depth; expected 16-bit"),
            "{e}"
        );
    }

    #[test]
    fn masks_binarise_grey_and_white_rgb() {
        let d = tmp();
        let pg = d.path().join("m.png");
        write_mask(
            &pg,
            &GrayImage::from_fn(3, 1, |x, _| Luma([[0, 1, 255][x as usize]])),
        )
        .unwrap();
        assert_eq!(read_mask(&pg, None).unwrap().into_raw(), vec![0, 255, 255]);

        let pc = d.path().join("lm.png");
        let c = RgbImage::from_fn(3, 1, |x, _| {
            [Rgb([255, 255, 255]), Rgb([255, 0, 0]), Rgb([0, 0, 0])][x as usize]
        });
        write_rgb(&pc, &c).unwrap();
        assert_eq!(read_mask(&pc, None).unwrap().into_raw(), vec![255, 0, 0]);
    }

    #[test]
    fn label_keeps_values_and_rejects_colour() {
        let d = tmp();
        let p = d.path().join("label.png");
        let l = GrayImage::from_fn(2, 2, |x, y| Luma([(x + 2 * y) as u8]));
        write_mask(&p, &l).unwrap();
        assert_eq!(read_label(&p, Some((2, 2))).unwrap(), l);
        let pc = d.path().join("c.png");
        write_rgb(&pc, &RgbImage::new(2, 2)).unwrap();
        let e = read_label(&pc, None).unwrap_err().to_string();
        assert!(e.contains("c.png") && e.contains("8-bit RGB"), "{e}");
    }

    #[test]
    fn garbage_and_missing_files_are_errors_with_the_path() {
        let d = tmp();
        let p = d.path().join("bad.png");
        std::fs::write(&p, b"not a png").unwrap();
        assert!(
            read_rgb(&p, None)
                .unwrap_err()
                .to_string()
                .contains("bad.png")
        );
        assert!(png_size(&p).unwrap_err().to_string().contains("bad.png"));
        let missing = d.path().join("none.png");
        assert!(
            png_size(&missing)
                .unwrap_err()
                .to_string()
                .contains("none.png")
        );
    }
}
