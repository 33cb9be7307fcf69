//! Frames as the segmentation network sees them: the ground-truth label map of a dataset frame,
//! the normalised image, and the training augmentation (horizontal flip, colour jitter).

use cfpose_data::masks::{BACKGROUND, LabelMap};
use cfpose_data::sample::{ColorJitter, normalise};
use cfpose_data::{DataError, FrameInfo, imageio};
use image::RgbImage;
use rand::Rng;
use tch::{Device, Tensor};

use crate::Result;

/// Colour channels of a frame.
pub const CHANNELS: usize = 3;
/// The class index cross-entropy skips: pixels of an object the network has no class for.
pub const IGNORE_CLASS: i64 = -100;

/// The ground truth of a frame as object ids per pixel ([`BACKGROUND`] = no object): the
/// frame's label PNG when it has one (YCB-Video `-label.png`, pixel = object id), otherwise
/// each GT instance's visible mask (BOP `mask_visib`, LineMOD's mask) painted in annotation
/// order. An instance with no mask, in a frame without a label image, is an error naming
/// the frame: its pixels would silently count as background.
pub fn gt_label_map(frame: &FrameInfo) -> Result<LabelMap> {
    let size = Some((frame.width, frame.height));
    if let Some(path) = &frame.label_path {
        return Ok(LabelMap::read_png(path, size)?);
    }
    let mut labels = vec![BACKGROUND; frame.width as usize * frame.height as usize];
    for inst in &frame.instances {
        let path = inst
            .mask_visib_path
            .as_ref()
            .or(inst.mask_path.as_ref())
            .ok_or_else(|| {
                DataError::invalid(
                    &frame.rgb_path,
                    "mask_visib_path",
                    format!(
                        "instance {} (object {}) has no mask and the frame no label image",
                        inst.gt_index, inst.obj_id
                    ),
                )
            })?;
        let mask = imageio::read_mask(path, size)?;
        for (l, &m) in labels.iter_mut().zip(mask.as_raw()) {
            if m != 0 {
                *l = inst.obj_id;
            }
        }
    }
    Ok(LabelMap::new(frame.width, frame.height, labels)?)
}

/// Network class indices of a label map: `class_of(obj_id)`, or [`IGNORE_CLASS`] for an id
/// the network has no class for.
pub fn class_targets(labels: &LabelMap, obj_ids: &[u32]) -> Vec<i64> {
    let mut last = (u32::MAX, IGNORE_CLASS);
    labels
        .labels
        .iter()
        .map(|&id| {
            if id != last.0 {
                let c = obj_ids
                    .iter()
                    .position(|&o| o == id)
                    .map_or(IGNORE_CLASS, |c| c as i64);
                last = (id, c);
            }
            last.1
        })
        .collect()
}

/// Channel-major `3 × h × w` values of an RGB image, normalised on the 0–255 scale with the
/// pose network's ImageNet mean and std (`reference_spec.md` §12.4).
pub fn normalised_chw(rgb: &RgbImage) -> Vec<f32> {
    normalised_chw_f32(rgb.as_raw(), rgb.width() as usize * rgb.height() as usize)
}

/// [`normalised_chw`] of interleaved RGB values on the 0–255 scale (`pixels` of them).
pub fn normalised_chw_f32<T: Copy + Into<f32>>(interleaved: &[T], pixels: usize) -> Vec<f32> {
    debug_assert_eq!(interleaved.len(), pixels * CHANNELS);
    let mut out = vec![0.0f32; pixels * CHANNELS];
    for (p, px) in interleaved.chunks_exact(CHANNELS).enumerate() {
        for (ch, &v) in px.iter().enumerate() {
            out[ch * pixels + p] = normalise(v.into(), ch);
        }
    }
    out
}

/// One frame's image as the network input [1, 3, H, W] on `device`.
pub fn image_tensor(rgb: &RgbImage, device: Device) -> Tensor {
    let (w, h) = (i64::from(rgb.width()), i64::from(rgb.height()));
    Tensor::from_slice(&normalised_chw(rgb))
        .view([1, CHANNELS as i64, h, w])
        .to_device(device)
}

/// A training frame: normalised image and class targets.
#[derive(Debug, Clone, PartialEq)]
pub struct SegItem {
    pub width: u32,
    pub height: u32,
    /// `3 × h × w`, normalised.
    pub image: Vec<f32>,
    /// `h × w` class indices (or [`IGNORE_CLASS`]).
    pub target: Vec<i64>,
}

/// The augmentation of a training frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegAugment {
    /// Probability of mirroring the frame left–right (image and labels).
    pub flip_probability: f64,
    /// Colour jitter of the whole frame, `None` = none.
    pub jitter: Option<ColorJitter>,
}

/// Loads a training or validation frame: RGB, GT labels, then (with `augment`) a random
/// horizontal flip and colour jitter drawn from `rng`.
pub fn load_item(
    frame: &FrameInfo,
    obj_ids: &[u32],
    augment: Option<&SegAugment>,
    rng: &mut impl Rng,
) -> Result<SegItem> {
    let rgb = imageio::read_rgb(&frame.rgb_path, Some((frame.width, frame.height)))?;
    let labels = gt_label_map(frame)?;
    let mut target = class_targets(&labels, obj_ids);
    let (w, h) = (frame.width as usize, frame.height as usize);
    let image = match augment {
        None => normalised_chw(&rgb),
        Some(a) => {
            let mut px: Vec<f32> = rgb.as_raw().iter().map(|&v| f32::from(v)).collect();
            if rng.random_bool(a.flip_probability.clamp(0.0, 1.0)) {
                flip_rows(&mut px, w, CHANNELS);
                flip_rows(&mut target, w, 1);
            }
            if let Some(j) = &a.jitter {
                j.draw(rng).apply(&mut px);
            }
            normalised_chw_f32(&px, w * h)
        }
    };
    Ok(SegItem {
        width: frame.width,
        height: frame.height,
        image,
        target,
    })
}

/// Mirrors every row of a row-major image with `channels` interleaved values per pixel.
fn flip_rows<T>(values: &mut [T], width: usize, channels: usize) {
    for row in values.chunks_exact_mut(width * channels) {
        for x in 0..width / 2 {
            let (a, b) = (x * channels, (width - 1 - x) * channels);
            for c in 0..channels {
                row.swap(a + c, b + c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_map_ids_to_classes_and_unknown_ids_are_ignored() {
        let labels = LabelMap::new(4, 1, vec![0, 7, 3, 9]).unwrap();
        assert_eq!(class_targets(&labels, &[0, 3, 7]), [0, 2, 1, IGNORE_CLASS]);
    }

    #[test]
    fn flips_mirror_rows_and_normalisation_is_channel_major() {
        let mut v = vec![1, 2, 3, 4, 5, 6];
        flip_rows(&mut v, 3, 1);
        assert_eq!(v, [3, 2, 1, 6, 5, 4]);
        // Two RGB pixels in one row.
        let mut px = vec![1, 2, 3, 4, 5, 6];
        flip_rows(&mut px, 2, 3);
        assert_eq!(px, [4, 5, 6, 1, 2, 3]);
        let img = RgbImage::from_raw(2, 1, vec![0, 10, 20, 255, 128, 0]).unwrap();
        let n = normalised_chw(&img);
        // R of both pixels, then G, then B.
        let want = [
            normalise(0.0, 0),
            normalise(255.0, 0),
            normalise(10.0, 1),
            normalise(128.0, 1),
            normalise(20.0, 2),
            normalise(0.0, 2),
        ];
        assert_eq!(n, want);
        assert!((n[1] - (255.0 - 0.485) / 0.229).abs() < 1e-3, "0-255 scale");
    }
}
