//! Bounding box -> crop, as the reference computes it (`reference_spec.md` §12.2).
//!
//! A tight box (from the object mask, a GT box or a detector ROI) has its height and width
//! snapped up to the next entry of the border list (multiples of [`BORDER_STEP_PX`]), is
//! re-centred on the tight box's centre and shifted (never shrunk) into the image. On
//! 640 x 480 images this is exactly DenseFusion's `get_bbox`; on other sizes the border list
//! is extended in steps of 40 up to the image size, and a snapped side larger than the image
//! becomes the whole image side.

use serde::{Deserialize, Serialize};

/// Step of the reference border list, pixels; every reference crop side is a multiple of it.
pub const BORDER_STEP_PX: u32 = 40;
/// First entry of the reference border list: extents 1..39 snap to 40.
const BORDER_FIRST: i64 = -1;

/// A box of pixels in a frame: rows `rmin..rmax`, columns `cmin..cmax` (max exclusive).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PixelBox {
    pub rmin: u32,
    pub rmax: u32,
    pub cmin: u32,
    pub cmax: u32,
}

impl PixelBox {
    /// Rows covered.
    pub fn height(&self) -> u32 {
        self.rmax.saturating_sub(self.rmin)
    }

    /// Columns covered.
    pub fn width(&self) -> u32 {
        self.cmax.saturating_sub(self.cmin)
    }

    /// Whether the box covers no pixel.
    pub fn is_empty(&self) -> bool {
        self.height() == 0 || self.width() == 0
    }

    /// The tight box of the `true` pixels of a row-major `width x height` mask, or `None`
    /// when no pixel is set.
    pub fn from_mask(mask: &[bool], width: u32, height: u32) -> Option<PixelBox> {
        debug_assert_eq!(mask.len(), width as usize * height as usize);
        let w = width as usize;
        let (mut rmin, mut rmax, mut cmin, mut cmax) = (u32::MAX, 0, u32::MAX, 0);
        for (r, row) in mask.chunks_exact(w.max(1)).enumerate() {
            let Some(first) = row.iter().position(|&m| m) else {
                continue;
            };
            let last = row.iter().rposition(|&m| m).unwrap_or(first);
            rmin = rmin.min(r as u32);
            rmax = r as u32 + 1;
            cmin = cmin.min(first as u32);
            cmax = cmax.max(last as u32 + 1);
        }
        (rmin != u32::MAX).then_some(PixelBox {
            rmin,
            rmax,
            cmin,
            cmax,
        })
    }

    /// A GT box `[x, y, w, h]` (BOP `bbox_obj`/`bbox_visib`, LineMOD `obj_bb`) as the
    /// reference converts it: `[y, y + h, x, x + w]`, clipped to `rmin, cmin >= 0`,
    /// `rmax <= height - 1`, `cmax <= width - 1` (the reference clips the exclusive maximum
    /// to the last index, 479 and 639). `None` when nothing is left.
    pub fn from_xywh(xywh: [i32; 4], width: u32, height: u32) -> Option<PixelBox> {
        let [x, y, w, h] = xywh.map(i64::from);
        let clip = |lo: i64, hi: i64, dim: u32| {
            let last = i64::from(dim) - 1;
            (lo.clamp(0, last.max(0)), hi.clamp(0, last.max(0)))
        };
        let (rmin, rmax) = clip(y, y + h, height);
        let (cmin, cmax) = clip(x, x + w, width);
        let b = PixelBox {
            rmin: rmin as u32,
            rmax: rmax as u32,
            cmin: cmin as u32,
            cmax: cmax as u32,
        };
        (!b.is_empty()).then_some(b)
    }
}

/// How a tight box becomes the network's image crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropMode {
    /// The reference crop: sides snapped to the border list, shifted into the image; crops
    /// differ in size from sample to sample.
    Reference,
    /// The snapped box made square on its larger side (clamped to the image, so it is square
    /// unless the image is too small), then resized to `size x size`: every sample has the
    /// same crop size, so batches stack.
    Resize { size: u32 },
}

/// The border list for an image: `[-1, 40, 80, ...]` up to one step past the larger image
/// side (`[-1, 40, ..., 680]` for 640 x 480, as the reference).
pub fn border_list(width: u32, height: u32) -> Vec<i64> {
    let steps = width.max(height).div_ceil(BORDER_STEP_PX) + 1;
    std::iter::once(BORDER_FIRST)
        .chain((1..=steps).map(|k| i64::from(k * BORDER_STEP_PX)))
        .collect()
}

/// Snaps an extent up to the next border: `border[tt] < extent < border[tt + 1]` gives
/// `border[tt + 1]`; an extent equal to a border entry, or past the list, is unchanged.
pub fn snap_extent(extent: u32, borders: &[i64]) -> u32 {
    let e = i64::from(extent);
    borders
        .windows(2)
        .find(|w| e > w[0] && e < w[1])
        .map_or(extent, |w| w[1] as u32)
}

/// The crop size `(height, width)` the reference gives a tight box: each side snapped, then
/// limited to the image side.
pub fn snapped_size(tight: &PixelBox, width: u32, height: u32) -> (u32, u32) {
    let borders = border_list(width, height);
    (
        snap_extent(tight.height(), &borders).min(height),
        snap_extent(tight.width(), &borders).min(width),
    )
}

/// Places a `size = (height, width)` crop on the centre of `tight`, as the reference does:
/// centre `int((min + max) / 2)`, box `centre - int(side / 2)` plus `side`, then shifted down
/// or right if it starts before the image, up or left if it ends past it. A side at least as
/// large as the image becomes the whole image side.
pub fn place_crop(tight: &PixelBox, size: (u32, u32), width: u32, height: u32) -> PixelBox {
    let axis = |lo: u32, hi: u32, side: u32, dim: u32| -> (u32, u32) {
        if side >= dim {
            return (0, dim);
        }
        let centre = (i64::from(lo) + i64::from(hi)) / 2;
        let (side, dim) = (i64::from(side), i64::from(dim));
        let mut start = centre - side / 2;
        if start < 0 {
            start = 0;
        }
        if start + side > dim {
            start = dim - side;
        }
        (start as u32, (start + side) as u32)
    };
    let (rmin, rmax) = axis(tight.rmin, tight.rmax, size.0, height);
    let (cmin, cmax) = axis(tight.cmin, tight.cmax, size.1, width);
    PixelBox {
        rmin,
        rmax,
        cmin,
        cmax,
    }
}

/// The crop size `(height, width)` in the frame that `mode` gives a tight box (before any
/// resize): [`snapped_size`], made square on the larger side for [`CropMode::Resize`].
pub fn crop_size(tight: &PixelBox, mode: CropMode, width: u32, height: u32) -> (u32, u32) {
    let (h, w) = snapped_size(tight, width, height);
    match mode {
        CropMode::Reference => (h, w),
        CropMode::Resize { .. } => {
            let side = h.max(w);
            (side.min(height), side.min(width))
        }
    }
}

/// The crop of a tight box in a `width x height` frame under `mode`.
pub fn crop_box(tight: &PixelBox, mode: CropMode, width: u32, height: u32) -> PixelBox {
    place_crop(tight, crop_size(tight, mode, width, height), width, height)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(rmin: u32, rmax: u32, cmin: u32, cmax: u32) -> PixelBox {
        PixelBox {
            rmin,
            rmax,
            cmin,
            cmax,
        }
    }

    #[test]
    fn border_list_matches_the_reference_at_640x480() {
        let want: Vec<i64> = std::iter::once(-1)
            .chain((1..=17).map(|k| k * 40))
            .collect();
        assert_eq!(border_list(640, 480), want);
        assert_eq!(*border_list(96, 72).last().unwrap(), 160);
        assert_eq!(*border_list(1280, 720).last().unwrap(), 1320);
    }

    #[test]
    fn snapping_rounds_up_and_keeps_border_values() {
        let bl = border_list(640, 480);
        assert_eq!(snap_extent(1, &bl), 40);
        assert_eq!(snap_extent(39, &bl), 40);
        assert_eq!(snap_extent(40, &bl), 40);
        assert_eq!(snap_extent(41, &bl), 80);
        assert_eq!(snap_extent(120, &bl), 120);
        assert_eq!(snap_extent(121, &bl), 160);
        assert_eq!(snap_extent(601, &bl), 640);
        assert_eq!(snap_extent(680, &bl), 680);
        assert_eq!(snap_extent(700, &bl), 700);
    }

    #[test]
    fn reference_boxes_by_hand() {
        // Tight box rows 100..150 (50 -> 80), columns 200..230 (30 -> 40).
        // Centre (125, 215): rows 85..165, columns 195..235.
        let c = crop_box(&b(100, 150, 200, 230), CropMode::Reference, 640, 480);
        assert_eq!(c, b(85, 165, 195, 235));
        // Exactly 80 x 120: unchanged sides, centre (140, 360).
        let c = crop_box(&b(100, 180, 300, 420), CropMode::Reference, 640, 480);
        assert_eq!(c, b(100, 180, 300, 420));
        // Odd sum: centre int((101 + 150) / 2) = 125.
        let c = crop_box(&b(101, 150, 0, 40), CropMode::Reference, 640, 480);
        assert_eq!((c.rmin, c.rmax), (85, 165));
    }

    #[test]
    fn boxes_shift_into_the_image_at_each_border() {
        let crop = |t| crop_box(&t, CropMode::Reference, 640, 480);
        // Top-left: 10 x 10 at the corner -> 40 x 40 starting at 0.
        assert_eq!(crop(b(0, 10, 0, 10)), b(0, 40, 0, 40));
        // Bottom-right: 30 rows, 50 columns (-> 80) ending at the border.
        assert_eq!(crop(b(450, 480, 590, 640)), b(440, 480, 560, 640));
        // Left only: centre column 3 -> starts at 0, rows untouched.
        assert_eq!(crop(b(200, 240, 0, 6)), b(200, 240, 0, 40));
        // Bottom only.
        assert_eq!(crop(b(470, 480, 300, 340)), b(440, 480, 300, 340));
    }

    #[test]
    fn crops_never_exceed_a_small_image() {
        // 96 x 72 image, object 50 rows x 70 columns -> snapped 80 x 80 -> rows limited to
        // all 72; columns centred on 45: 5..85.
        let c = crop_box(&b(10, 60, 10, 80), CropMode::Reference, 96, 72);
        assert_eq!(c, b(0, 72, 5, 85));
        // Wider than the image: the whole width.
        let c = crop_box(&b(0, 20, 0, 96), CropMode::Reference, 96, 72);
        assert_eq!(c, b(0, 40, 0, 96));
        // A whole 640 x 480 frame: 480 rows stay 480, 640 columns stay 640.
        let c = crop_box(&b(0, 480, 0, 640), CropMode::Reference, 640, 480);
        assert_eq!(c, b(0, 480, 0, 640));
        // Tiny image: 30 x 20.
        let c = crop_box(&b(5, 10, 5, 10), CropMode::Resize { size: 80 }, 30, 20);
        assert_eq!(c, b(0, 20, 0, 30));
    }

    #[test]
    fn resize_mode_uses_the_larger_side() {
        // 50 rows -> 80, 130 columns -> 160: square 160, centre (125, 265).
        let c = crop_box(
            &b(100, 150, 200, 330),
            CropMode::Resize { size: 80 },
            640,
            480,
        );
        assert_eq!(c, b(45, 205, 185, 345));
        assert_eq!((c.height(), c.width()), (160, 160));
    }

    #[test]
    fn place_crop_with_a_larger_common_size() {
        // A batch-wide 120 x 160 crop around the 40 x 40 box at (125, 215).
        let c = place_crop(&b(105, 145, 195, 235), (120, 160), 640, 480);
        assert_eq!(c, b(65, 185, 135, 295));
        let c = place_crop(&b(0, 10, 630, 640), (120, 160), 640, 480);
        assert_eq!(c, b(0, 120, 480, 640));
    }

    #[test]
    fn boxes_from_masks_and_gt() {
        let (w, h) = (5u32, 4u32);
        let mut m = vec![false; 20];
        assert_eq!(PixelBox::from_mask(&m, w, h), None);
        m[6] = true; // (1, 1)
        m[2 * 5 + 3] = true; // (2, 3)
        assert_eq!(PixelBox::from_mask(&m, w, h), Some(b(1, 3, 1, 4)));
        // [x, y, w, h] -> rows y..y+h, columns x..x+w, clipped to the last index.
        assert_eq!(
            PixelBox::from_xywh([10, 20, 30, 40], 640, 480),
            Some(b(20, 60, 10, 40))
        );
        assert_eq!(
            PixelBox::from_xywh([-5, 470, 700, 50], 640, 480),
            Some(b(470, 479, 0, 639))
        );
        assert_eq!(PixelBox::from_xywh([700, 10, 5, 5], 640, 480), None);
    }
}
