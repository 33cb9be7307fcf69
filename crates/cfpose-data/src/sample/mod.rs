//! Training and inference samples: one (frame, object) pair turned into the network's inputs
//! (`reference_spec.md` §3, §12), as plain vectors (no tensors; `cfpose-net` stacks them).
//!
//! The steps, in the reference's order:
//! 1. a tight box from the object mask (or a GT box / detector ROI), snapped to the border
//!    list and shifted into the image ([`crop`], §12.2);
//! 2. the crop's pixels that are on the mask and have a finite, positive depth; exactly N of
//!    them: a random ascending subset, or wrap padding when there are fewer ([`choose`], §3);
//!    no such pixel gives [`SampleOutcome::Lost`], never a panic;
//! 3. back-projection with the frame's intrinsics, depth already in metres (§12.3 step 10);
//! 4. the crop normalised on the 0-255 scale with ImageNet mean/std ([`normalise`], §12.4);
//! 5. M model points (a random subset in file order) and the target: those points under the
//!    GT pose (§12.3 step 12);
//! 6. in training ([`Augment`]): colour jitter, occluders pasted from other frames,
//!    background replacement and RGB noise on synthetic frames, translation noise added to
//!    the cloud and the target (§12.3).
//!
//! [`build_sample`] does steps 1-5 on any frame held in memory (inference, or a custom
//! loader). [`SampleSet`] lists the items of a [`crate::Dataset`] (every (frame, instance)
//! pair, or one item per frame with a random object per epoch as the reference trains), loads
//! images, applies the augmentation and re-draws objects with too few valid pixels in
//! training (as the reference re-draws its random object). [`Loader`] runs it in worker
//! threads and hands out batches in a fixed order.
//!
//! **Batches with reference crops.** Reference crops differ in size, so the reference trains
//! with batch size 1. [`SampleSet::get_batch`] builds a real batch in two passes: it computes
//! every item's snapped crop size, takes the largest height and the largest width of the
//! batch, and crops every item at that common size around its own box centre (shifted into
//! the image), so `choose` indexes each larger crop. With one item this is exactly the
//! reference crop. [`CropMode::Resize`] gives every sample the same size directly.
//!
//! **Determinism.** Every random draw of a sample comes from a ChaCha8 generator seeded from
//! (set seed, epoch, item index), so samples do not depend on the shuffle, on the batch
//! position or on the number of worker threads. A sample's content does depend on its batch
//! in reference-crop mode (the common crop size).
//!
//! Speed: `cargo bench -p cfpose-data --bench sample`.

pub mod augment;
pub mod build;
pub mod choose;
pub mod crop;
pub mod loader;
pub mod set;

use cfpose_geom::{DepthView, Pose};
use serde::{Deserialize, Serialize};

pub use augment::{Augment, Background, ColorJitter, Occluder};
pub use build::{FrameImages, GtInput, ObjectInput, build_sample};
pub use choose::choose_indices;
pub use crop::{CropMode, PixelBox, crop_box, place_crop, snapped_size};
pub use loader::{EpochBatches, Loader, LoaderConfig};
pub use set::{
    Batch, BoxSource, ItemMode, MaskSource, SampleItem, SampleSet, SampleSetConfig, SyntheticFrames,
};

/// ImageNet channel means, applied to 0-255 values without dividing by 255 (§12.4).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (§12.4).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// N of the reference on YCB-Video.
pub const YCBV_NUM_POINTS: usize = 1000;
/// N of the reference on LineMOD.
pub const LINEMOD_NUM_POINTS: usize = 500;
/// Model points in the estimator loss (both datasets).
pub const REFERENCE_NUM_MODEL_POINTS: usize = 500;
/// Model points in the refiner stage on YCB-Video.
pub const YCBV_REFINE_NUM_MODEL_POINTS: usize = 2600;
/// Least valid pixels of a training object: the reference re-draws unless more than
/// `minimum_num_pt = 50`.
pub const TRAIN_MIN_VALID_PIXELS: usize = 51;

/// The reference's normalisation of one 0-255 value of channel `ch` (0 = R).
#[inline]
pub fn normalise(value: f32, ch: usize) -> f32 {
    (value - IMAGENET_MEAN[ch]) / IMAGENET_STD[ch]
}

/// What a sample holds and how its crop is made.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SampleConfig {
    /// N: pixels (points) per sample.
    pub num_points: usize,
    /// M: model points per sample (0 = none).
    pub num_model_points: usize,
    pub crop: CropMode,
    /// Fewer valid pixels (on the mask, with depth) than this and the sample is lost
    /// (1 = only an empty selection is lost, as at evaluation).
    pub min_valid_pixels: usize,
    /// Keep the depth image around the crop ([`Sample::view`]) for the turns' free-space
    /// check ([`cfpose_geom::turns::free_space`]): on at inference, off in training, which
    /// has no use for it.
    #[serde(default)]
    pub depth_view: bool,
}

impl SampleConfig {
    /// The reference setting for N points and M model points: reference crops, any
    /// non-empty selection accepted.
    pub fn reference(num_points: usize, num_model_points: usize) -> Self {
        Self {
            num_points,
            num_model_points,
            crop: CropMode::Reference,
            min_valid_pixels: 1,
            depth_view: false,
        }
    }
}

/// Which frame and annotation a sample comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SampleId {
    pub scene_id: u32,
    pub im_id: u32,
    /// Index of the GT instance in the frame, when the object is a GT instance.
    pub gt_index: Option<usize>,
}

/// The network inputs and training targets of one (frame, object) pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub id: SampleId,
    /// The dataset's object id.
    pub obj_id: u32,
    /// 0-based network index: the object's position in the class list.
    pub class_index: usize,
    /// Whether the loss uses ADD-S for this object.
    pub symmetric: bool,
    /// The crop in the frame (rows, columns, max exclusive).
    pub crop: PixelBox,
    /// Height and width of `image` (the crop's, or the resize target's).
    pub crop_hw: (u32, u32),
    /// `3 x h x w`, channel-major, normalised per §12.4.
    pub image: Vec<f32>,
    /// N indices into the row-major `h x w` image: ascending for a random subset, wrap
    /// padded when fewer pixels were valid.
    pub choose: Vec<i64>,
    /// N camera-frame points, metres (plus `add_t_m`).
    pub cloud_m: Vec<[f32; 3]>,
    /// M model points, object frame, metres (empty without GT).
    pub model_points_m: Vec<[f32; 3]>,
    /// M model points under the GT pose, plus `add_t_m` (empty without GT).
    pub target_m: Vec<[f32; 3]>,
    /// GT pose, model -> camera, without the translation noise.
    pub pose: Option<Pose>,
    /// Translation noise added to `cloud_m` and `target_m` (zero outside training).
    pub add_t_m: [f32; 3],
    /// Valid pixels in the crop before subsampling or padding.
    pub num_valid: usize,
    /// The frame's depth around the crop, at the frame's resolution and in its pixel
    /// coordinates (the crop grown by half its longer side each way, within the frame), with
    /// the camera; `None` unless [`SampleConfig::depth_view`] asks for it. Without the
    /// translation noise of `add_t_m`.
    pub view: Option<DepthView>,
}

impl Sample {
    /// Adds a translation (the reference's `add_t`) to the cloud and the target.
    pub fn translate(&mut self, add_t_m: [f32; 3]) {
        for p in self.cloud_m.iter_mut().chain(self.target_m.iter_mut()) {
            for (c, d) in p.iter_mut().zip(add_t_m) {
                *c += d;
            }
        }
        for (c, d) in self.add_t_m.iter_mut().zip(add_t_m) {
            *c += d;
        }
    }
}

/// Why no sample could be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LostReason {
    /// The object mask (or box) has no pixel.
    EmptyMask,
    /// No pixel of the crop is on the mask with a valid depth.
    NoValidPixels,
    /// Fewer valid pixels than `min_valid_pixels`.
    TooFewValidPixels { found: usize, needed: usize },
}

impl std::fmt::Display for LostReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::EmptyMask => write!(f, "empty object mask"),
            Self::NoValidPixels => write!(f, "no pixel on the mask with valid depth"),
            Self::TooFewValidPixels { found, needed } => {
                write!(f, "{found} valid pixels, fewer than {needed}")
            }
        }
    }
}

/// A (frame, object) pair that gave no sample ("Lost detection" in the reference; YCB
/// evaluation writes a zero pose for it, LineMOD evaluation skips it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LostSample {
    pub id: SampleId,
    pub obj_id: u32,
    pub reason: LostReason,
}

/// A sample, or the reason there is none.
#[derive(Debug, Clone, PartialEq)]
pub enum SampleOutcome {
    Sample(Box<Sample>),
    Lost(LostSample),
}

impl SampleOutcome {
    /// The sample, when there is one.
    pub fn sample(self) -> Option<Sample> {
        match self {
            Self::Sample(s) => Some(*s),
            Self::Lost(_) => None,
        }
    }

    /// Whether no sample was built.
    pub fn is_lost(&self) -> bool {
        matches!(self, Self::Lost(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_is_on_the_0_255_scale() {
        assert!((normalise(0.0, 0) - (-2.117_904)).abs() < 1e-5);
        assert!((normalise(0.0, 1) - (-2.035_714)).abs() < 1e-5);
        assert!((normalise(0.0, 2) - (-1.804_444)).abs() < 1e-5);
        assert!((normalise(255.0, 0) - 1111.42).abs() < 1e-2);
        assert!((normalise(255.0, 1) - 1136.36).abs() < 1e-2);
        assert!((normalise(255.0, 2) - 1131.53).abs() < 1e-2);
    }
}
