//! The samples of a dataset split: (frame, instance) items, image loading, training
//! augmentation and re-drawing, batches (see the [module docs](super)).

use std::collections::BTreeMap;

use image::{GrayImage, RgbImage};
use rand::seq::{IndexedRandom, SliceRandom};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::augment::{Augment, Background, JitterParams, ProceduralBackground};
use super::build::{
    BackgroundLayer, BackgroundSource, FrameImages, FrontLayer, GtInput, Layers, Noise,
    ObjectInput, build_with, object_crop,
};
use super::crop::{CropMode, PixelBox};
use super::{
    LostReason, LostSample, Sample, SampleConfig, SampleId, SampleOutcome, TRAIN_MIN_VALID_PIXELS,
};
use crate::dataset::ycbv::YCBV_REFERENCE_SYMMETRIC_OBJ_IDS;
use crate::mesh::load_mesh;
use crate::synth::sensor::GaussTable;
use crate::{DataError, Dataset, DatasetFormat, FrameInfo, GtInstance, Result, imageio, seed};

/// Other items tried when a training item has too few valid pixels, before it is lost.
pub const MAX_REDRAWS: usize = 10;
/// Synthetic YCB-Video frames live under this folder (`data_syn/000000`, ...).
pub const YCBV_SYNTHETIC_DIR: &str = "data_syn";

/// Where an object's pixel mask comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskSource {
    /// The frame's label image, pixels equal to the object id (YCB-Video `-label.png`).
    Label,
    /// The instance's visible-part mask (BOP `mask_visib`).
    Visible,
    /// The instance's full-silhouette mask (BOP `mask`, LineMOD `mask/`).
    Full,
}

/// Where the tight box comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoxSource {
    /// The object mask's tight box (YCB-Video training and testing).
    Mask,
    /// The GT visible-part box (BOP `bbox_visib`).
    GtVisible,
    /// The GT full box (BOP `bbox_obj`, LineMOD `obj_bb`).
    GtFull,
}

/// What one item of a set is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ItemMode {
    /// Every (frame, GT instance) pair (evaluation).
    #[default]
    PerInstance,
    /// One item per frame, its object drawn per epoch among the frame's instances, as the
    /// reference trains ("one (frame, randomly chosen object) pair").
    PerFrame,
}

/// Which frames count as synthetic (background replacement and RGB noise apply to them).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SyntheticFrames {
    #[default]
    None,
    All,
    /// Frames whose RGB path contains this folder name.
    PathContains(String),
}

impl SyntheticFrames {
    fn is_synthetic(&self, frame: &FrameInfo) -> bool {
        match self {
            Self::None => false,
            Self::All => true,
            Self::PathContains(dir) => frame
                .rgb_path
                .components()
                .any(|c| c.as_os_str() == dir.as_str()),
        }
    }
}

/// How a [`SampleSet`] turns its dataset into samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleSetConfig {
    pub sample: SampleConfig,
    pub mask: MaskSource,
    pub bbox: BoxSource,
    pub items: ItemMode,
    /// Object ids in network order (class index = position); `None` = every object of the
    /// dataset in ascending id order (YCB-V: id - 1, LineMOD: the position in objlist).
    pub classes: Option<Vec<u32>>,
    /// Objects whose samples are flagged symmetric; `None` = the dataset's own flags.
    pub symmetric_obj_ids: Option<Vec<u32>>,
    /// Training augmentation; `None` at evaluation.
    pub augment: Option<Augment>,
    pub synthetic: SyntheticFrames,
    /// Replace an item with too few valid pixels by another one (training), instead of
    /// reporting it lost (evaluation).
    pub redraw_lost: bool,
    pub seed: u64,
    /// Masked pixels farther than the object's diameter from the mask's median depth are
    /// dropped ([`crate::masks::drop_far_depth`]): on at evaluation, where real labels hold
    /// background depth at their edges; off in training, whose samples stay as they were.
    #[serde(default)]
    pub far_depth: bool,
}

impl SampleSetConfig {
    /// The reference's choices for a dataset format, for evaluation (`train = false`: no
    /// augmentation, nothing re-drawn, any non-empty selection accepted) or training
    /// (augmentation of §12.3 / §12.6, one item per frame with a random object, objects with
    /// fewer than [`TRAIN_MIN_VALID_PIXELS`] re-drawn).
    ///
    /// YCB-Video: label masks, boxes from the mask, the reference's symmetric list,
    /// `data_syn` frames synthetic. LineMOD: its masks and GT boxes, jitter and translation
    /// noise only. BOP: visible masks, boxes from the mask, occluders but no background
    /// replacement (set [`Augment::background`] for black-background renders).
    pub fn reference(format: DatasetFormat, sample: SampleConfig, train: bool) -> Self {
        let mut cfg = Self {
            sample,
            mask: MaskSource::Visible,
            bbox: BoxSource::Mask,
            items: if train {
                ItemMode::PerFrame
            } else {
                ItemMode::PerInstance
            },
            classes: None,
            symmetric_obj_ids: None,
            augment: None,
            synthetic: SyntheticFrames::None,
            redraw_lost: train,
            seed: 0,
            far_depth: !train,
        };
        let mut augment = Augment::reference();
        match format {
            DatasetFormat::Ycbv => {
                cfg.mask = MaskSource::Label;
                cfg.symmetric_obj_ids = Some(YCBV_REFERENCE_SYMMETRIC_OBJ_IDS.to_vec());
                cfg.synthetic = SyntheticFrames::PathContains(YCBV_SYNTHETIC_DIR.into());
            }
            DatasetFormat::Linemod => {
                cfg.mask = MaskSource::Full;
                cfg.bbox = BoxSource::GtFull;
                augment.occluder = None;
                augment.background = Background::Keep;
                augment.synthetic_rgb_noise_sigma = 0.0;
            }
            DatasetFormat::Bop => augment.background = Background::Keep,
        }
        if train {
            cfg.augment = Some(augment);
            cfg.sample.min_valid_pixels = cfg.sample.min_valid_pixels.max(TRAIN_MIN_VALID_PIXELS);
        }
        cfg
    }
}

/// One (frame, GT instance) pair of the set (with [`ItemMode::PerFrame`], the instance is
/// the frame's first usable one; the sampled one is drawn per epoch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SampleItem {
    /// Index into `dataset.frames`.
    pub frame: usize,
    /// Index into that frame's `instances`.
    pub instance: usize,
}

/// Samples of a batch, in request order, and the items that gave none.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Batch {
    /// The set's item indices this batch was asked for.
    pub indices: Vec<usize>,
    pub samples: Vec<Sample>,
    pub lost: Vec<LostSample>,
}

impl Batch {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The crop size all samples share, or `None` when empty or when they differ (reference
    /// crops on frames of different sizes).
    pub fn crop_hw(&self) -> Option<(u32, u32)> {
        let first = self.samples.first()?.crop_hw;
        self.samples
            .iter()
            .all(|s| s.crop_hw == first)
            .then_some(first)
    }

    /// Images stacked, `B x 3 x h x w` (meaningful when [`Self::crop_hw`] is `Some`).
    pub fn images(&self) -> Vec<f32> {
        self.samples
            .iter()
            .flat_map(|s| s.image.iter().copied())
            .collect()
    }

    /// Clouds stacked, `B x N x 3`.
    pub fn clouds_m(&self) -> Vec<f32> {
        self.samples
            .iter()
            .flat_map(|s| s.cloud_m.iter().flatten().copied())
            .collect()
    }

    /// Pixel indices stacked, `B x N`.
    pub fn chooses(&self) -> Vec<i64> {
        self.samples
            .iter()
            .flat_map(|s| s.choose.iter().copied())
            .collect()
    }

    /// Model points stacked, `B x M x 3`.
    pub fn model_points_m(&self) -> Vec<f32> {
        self.samples
            .iter()
            .flat_map(|s| s.model_points_m.iter().flatten().copied())
            .collect()
    }

    /// Targets stacked, `B x M x 3`.
    pub fn targets_m(&self) -> Vec<f32> {
        self.samples
            .iter()
            .flat_map(|s| s.target_m.iter().flatten().copied())
            .collect()
    }

    /// Class indices, `B`.
    pub fn class_indices(&self) -> Vec<i64> {
        self.samples.iter().map(|s| s.class_index as i64).collect()
    }
}

/// The samples of a dataset split.
#[derive(Debug)]
pub struct SampleSet {
    dataset: Dataset,
    cfg: SampleSetConfig,
    classes: Vec<u32>,
    items: Vec<SampleItem>,
    /// Every usable (frame, instance), ordered by frame.
    usable: Vec<SampleItem>,
    /// Per frame, its range in `usable`.
    frame_usable: Vec<std::ops::Range<usize>>,
    /// Model points per object id, metres (empty when `num_model_points` is 0).
    models: BTreeMap<u32, Vec<[f32; 3]>>,
    synthetic: Vec<bool>,
    /// Frames occluders are taken from (synthetic ones when there are any, as the
    /// reference), with enough masked instances.
    occluder_frames: Vec<usize>,
    /// Frames backgrounds are taken from (real ones when there are any).
    background_frames: Vec<usize>,
    gauss: GaussTable,
    /// Per frame, its instances as depth segmentation keeps them ([`Augment::segment_masks`]),
    /// made on first use and kept while they fit in [`SEGMENT_MASK_CACHE_BYTES`].
    segment_masks: SegmentMaskCache,
}

/// Bytes of per-frame segment label maps a [`SampleSet`] keeps (about 1,700 frames of 320×240,
/// 430 of 640×480); later frames are segmented every time they are drawn.
pub const SEGMENT_MASK_CACHE_BYTES: usize = 512 << 20;

/// Per frame, the instance label map ([`instance label`](SampleSet::segment_labels): GT
/// instance index + 1, 0 = none) of its depth segments.
#[derive(Debug)]
struct SegmentMaskCache {
    frames: Vec<std::sync::OnceLock<Option<std::sync::Arc<Vec<u32>>>>>,
    bytes: std::sync::atomic::AtomicUsize,
}

/// A loaded, augmented item ready to crop.
struct Prepared {
    item: SampleItem,
    frame: FrameImages,
    mask: Vec<bool>,
    tight_box: Option<PixelBox>,
    jitter: Option<JitterParams>,
    background: Option<(Vec<bool>, PreparedBackground)>,
    front: Option<(RgbImage, Vec<bool>, Option<JitterParams>)>,
    noise: Option<(f32, u64)>,
    add_t_m: [f32; 3],
    build_seed: u64,
}

enum PreparedBackground {
    Frame(RgbImage, Option<JitterParams>),
    Procedural(ProceduralBackground),
}

enum Prepare {
    Ready(Box<Prepared>),
    Lost(LostSample),
}

/// The mask and GT box of one instance, loaded.
struct InstanceMask {
    mask: Vec<bool>,
    tight_box: Option<PixelBox>,
}

/// Pixels set in both the mask and the valid depth.
fn count_valid(mask: &[bool], frame: &FrameImages, within: Option<&PixelBox>) -> usize {
    let w = frame.width() as usize;
    mask.iter()
        .enumerate()
        .filter(|&(i, &m)| {
            m && frame.depth_valid(i)
                && within.is_none_or(|b| {
                    let (r, c) = ((i / w) as u32, (i % w) as u32);
                    (b.rmin..b.rmax).contains(&r) && (b.cmin..b.cmax).contains(&c)
                })
        })
        .count()
}

fn gray_to_mask(img: &GrayImage, f: impl Fn(u8) -> bool) -> Vec<bool> {
    img.as_raw().iter().map(|&v| f(v)).collect()
}

impl SampleSet {
    /// Lists the items of `dataset` and loads each object's model points once.
    ///
    /// Errors: a class the dataset does not define, a frame without depth, a model that does
    /// not load or has no points, a set left with no item. Instances of other objects, or
    /// without the configured mask or box, are skipped (counted in a debug log); in training
    /// (`redraw_lost`) so are instances whose stated visible pixel count is below the minimum.
    pub fn new(dataset: Dataset, cfg: SampleSetConfig) -> Result<Self> {
        let classes = match &cfg.classes {
            Some(c) => c.clone(),
            None => dataset.objects.keys().copied().collect(),
        };
        for &id in &classes {
            if !dataset.objects.contains_key(&id) {
                return Err(DataError::UnknownObject {
                    path: dataset.root.clone(),
                    line: None,
                    obj_id: id,
                });
            }
        }
        if let CropMode::Resize { size: 0 } = cfg.sample.crop {
            return Err(DataError::Config {
                field: "crop.size".into(),
                reason: "must be at least 1".into(),
            });
        }
        let mut usable = Vec::new();
        let mut frame_usable = Vec::with_capacity(dataset.frames.len());
        let mut skipped = 0usize;
        for (fi, frame) in dataset.frames.iter().enumerate() {
            let start = usable.len();
            if frame.depth_path.is_none() {
                return Err(DataError::invalid(
                    &frame.rgb_path,
                    "depth_path",
                    "frame has no depth image; the sample builder needs depth",
                ));
            }
            for (ii, inst) in frame.instances.iter().enumerate() {
                let too_small = cfg.redraw_lost
                    && inst
                        .px_counts
                        .is_some_and(|c| (c.visib as usize) < cfg.sample.min_valid_pixels);
                if classes.contains(&inst.obj_id) && Self::usable(&cfg, frame, inst) && !too_small {
                    usable.push(SampleItem {
                        frame: fi,
                        instance: ii,
                    });
                } else {
                    skipped += 1;
                }
            }
            frame_usable.push(start..usable.len());
        }
        let items: Vec<SampleItem> = match cfg.items {
            ItemMode::PerInstance => usable.clone(),
            ItemMode::PerFrame => frame_usable
                .iter()
                .filter(|r| !r.is_empty())
                .map(|r| usable[r.start])
                .collect(),
        };
        if items.is_empty() {
            return Err(DataError::invalid(
                &dataset.root,
                "items",
                format!(
                    "no (frame, instance) pair of split {:?} has the configured mask and box \
                     and a class in the list ({skipped} instances skipped)",
                    dataset.split
                ),
            ));
        }
        let mut models = BTreeMap::new();
        if cfg.sample.num_model_points > 0 {
            for &id in &classes {
                let info = &dataset.objects[&id];
                let mesh = load_mesh(&info.eval_model_path, info.eval_model_unit)?;
                if mesh.vertices_m.is_empty() {
                    return Err(DataError::invalid(
                        &info.eval_model_path,
                        "vertices",
                        "model has no points",
                    ));
                }
                let pts = mesh
                    .vertices_m
                    .iter()
                    .map(|p| p.map(|v| v as f32))
                    .collect();
                models.insert(id, pts);
            }
        }
        let synthetic: Vec<bool> = dataset
            .frames
            .iter()
            .map(|f| cfg.synthetic.is_synthetic(f))
            .collect();
        let min_objects = cfg
            .augment
            .and_then(|a| a.occluder)
            .map_or(usize::MAX, |o| o.objects.max(1));
        let maskable = |f: &FrameInfo| {
            f.instances
                .iter()
                .filter(|i| Self::has_mask(cfg.mask, f, i))
                .count()
        };
        let pool = |want_synthetic: bool, extra: &dyn Fn(&FrameInfo) -> bool| -> Vec<usize> {
            let matching: Vec<usize> = (0..dataset.frames.len())
                .filter(|&i| synthetic[i] == want_synthetic && extra(&dataset.frames[i]))
                .collect();
            if matching.is_empty() {
                (0..dataset.frames.len())
                    .filter(|&i| extra(&dataset.frames[i]))
                    .collect()
            } else {
                matching
            }
        };
        let occluder_frames = pool(true, &|f| maskable(f) >= min_objects);
        let background_frames = pool(false, &|_| true);
        tracing::debug!(
            items = items.len(),
            skipped,
            classes = classes.len(),
            occluder_frames = occluder_frames.len(),
            "sample set"
        );
        let segment_masks = SegmentMaskCache {
            frames: if cfg.augment.is_some_and(|a| a.segment_masks > 0.0) {
                (0..dataset.frames.len())
                    .map(|_| std::sync::OnceLock::new())
                    .collect()
            } else {
                Vec::new()
            },
            bytes: 0.into(),
        };
        Ok(Self {
            dataset,
            cfg,
            classes,
            items,
            usable,
            frame_usable,
            models,
            synthetic,
            occluder_frames,
            background_frames,
            gauss: GaussTable::new(),
            segment_masks,
        })
    }

    /// Frame `f`'s depth segments labelled with the GT instance covering most of each
    /// ([`crate::depth_seg::segment_oracle`] over the instances' masks): per pixel the
    /// instance's index + 1, 0 for none. From the cache when it is there.
    fn segment_labels(&self, f: usize, frame: &FrameImages) -> Result<std::sync::Arc<Vec<u32>>> {
        use std::sync::atomic::Ordering;
        let slot = self.segment_masks.frames.get(f);
        if let Some(Some(l)) = slot.and_then(|s| s.get()) {
            return Ok(l.clone());
        }
        let info = &self.dataset.frames[f];
        let (w, h) = (frame.width(), frame.height());
        let mut gt = vec![crate::masks::BACKGROUND; w as usize * h as usize];
        let mut label = None;
        for (k, inst) in info.instances.iter().enumerate() {
            if !Self::has_mask(self.cfg.mask, info, inst) {
                continue;
            }
            let m = self.load_instance_mask(info, inst, &mut label)?;
            for (g, on) in gt.iter_mut().zip(m.mask) {
                if on {
                    *g = k as u32 + 1;
                }
            }
        }
        let gt = crate::masks::LabelMap::new(w, h, gt)?;
        let cfg = crate::depth_seg::DepthRefineConfig::default();
        let labels =
            crate::depth_seg::segment_oracle(&gt, frame.rgb.as_raw(), &frame.depth_m, &cfg)
                .map_err(|e| match e {
                    DataError::Config { field, reason } => DataError::invalid(
                        &info.rgb_path,
                        &field,
                        format!("segmenting the frame for segment masks: {reason}"),
                    ),
                    other => other,
                })?;
        let labels = std::sync::Arc::new(labels.labels);
        if let Some(slot) = slot
            && slot.get().is_none()
        {
            let n = 4 * labels.len();
            let fits = self
                .segment_masks
                .bytes
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |b| {
                    (b + n <= SEGMENT_MASK_CACHE_BYTES).then_some(b + n)
                })
                .is_ok();
            let _ = slot.set(fits.then(|| labels.clone()));
        }
        Ok(labels)
    }

    fn has_mask(source: MaskSource, frame: &FrameInfo, inst: &GtInstance) -> bool {
        match source {
            MaskSource::Label => frame.label_path.is_some(),
            MaskSource::Visible => inst.mask_visib_path.is_some(),
            MaskSource::Full => inst.mask_path.is_some(),
        }
    }

    fn usable(cfg: &SampleSetConfig, frame: &FrameInfo, inst: &GtInstance) -> bool {
        let has_box = match cfg.bbox {
            BoxSource::Mask => true,
            BoxSource::GtVisible => inst.bbox_visib.is_some(),
            BoxSource::GtFull => inst.bbox_obj.is_some(),
        };
        has_box && Self::has_mask(cfg.mask, frame, inst)
    }

    pub fn dataset(&self) -> &Dataset {
        &self.dataset
    }

    pub fn config(&self) -> &SampleSetConfig {
        &self.cfg
    }

    /// Object ids in network order.
    pub fn classes(&self) -> &[u32] {
        &self.classes
    }

    pub fn items(&self) -> &[SampleItem] {
        &self.items
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The model points of an object, metres (empty when the set keeps none).
    pub fn model_points_m(&self, obj_id: u32) -> &[[f32; 3]] {
        self.models.get(&obj_id).map_or(&[], Vec::as_slice)
    }

    /// The generator of item `index` in `epoch`.
    fn rng(&self, index: usize, epoch: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed::mix(&[self.cfg.seed, epoch, index as u64]))
    }

    fn sample_id(&self, item: SampleItem) -> (SampleId, u32) {
        let f = &self.dataset.frames[item.frame];
        let inst = &f.instances[item.instance];
        (
            SampleId {
                scene_id: f.scene_id,
                im_id: f.im_id,
                gt_index: Some(inst.gt_index),
            },
            inst.obj_id,
        )
    }

    /// Reads the mask of one instance (`label`: the frame's label image, read once).
    fn load_instance_mask(
        &self,
        frame: &FrameInfo,
        inst: &GtInstance,
        label: &mut Option<GrayImage>,
    ) -> Result<InstanceMask> {
        let size = Some((frame.width, frame.height));
        let missing = |field: &str| {
            DataError::invalid(
                &frame.rgb_path,
                field,
                format!("instance {} has no {field}", inst.gt_index),
            )
        };
        let mask = match self.cfg.mask {
            MaskSource::Label => {
                if label.is_none() {
                    let path = frame
                        .label_path
                        .as_ref()
                        .ok_or_else(|| missing("label_path"))?;
                    *label = Some(imageio::read_label(path, size)?);
                }
                let id = inst.obj_id;
                label
                    .as_ref()
                    .map(|l| gray_to_mask(l, |v| u32::from(v) == id))
                    .unwrap_or_default()
            }
            MaskSource::Visible => {
                let path = inst
                    .mask_visib_path
                    .as_ref()
                    .ok_or_else(|| missing("mask_visib_path"))?;
                gray_to_mask(&imageio::read_mask(path, size)?, |v| v != 0)
            }
            MaskSource::Full => {
                let path = inst
                    .mask_path
                    .as_ref()
                    .ok_or_else(|| missing("mask_path"))?;
                gray_to_mask(&imageio::read_mask(path, size)?, |v| v != 0)
            }
        };
        let (w, h) = (frame.width, frame.height);
        let tight_box = match self.cfg.bbox {
            BoxSource::Mask => None,
            BoxSource::GtVisible => inst.bbox_visib.and_then(|b| PixelBox::from_xywh(b, w, h)),
            BoxSource::GtFull => inst.bbox_obj.and_then(|b| PixelBox::from_xywh(b, w, h)),
        };
        Ok(InstanceMask { mask, tight_box })
    }

    /// Pixels of any of `instances` of a frame (from their masks, or the label image).
    fn objects_mask(&self, frame: &FrameInfo, instances: &[&GtInstance]) -> Result<Vec<bool>> {
        let mut label = None;
        let mut union = vec![false; frame.width as usize * frame.height as usize];
        for inst in instances {
            let m = self.load_instance_mask(frame, inst, &mut label)?;
            for (u, v) in union.iter_mut().zip(m.mask) {
                *u |= v;
            }
        }
        Ok(union)
    }

    /// The instance an item samples: its own, or with [`ItemMode::PerFrame`] a random usable
    /// instance of its frame.
    fn draw_instance(&self, item: SampleItem, rng: &mut ChaCha8Rng) -> SampleItem {
        match self.cfg.items {
            ItemMode::PerInstance => item,
            ItemMode::PerFrame => {
                let range = self.frame_usable[item.frame].clone();
                if range.is_empty() {
                    item
                } else {
                    self.usable[rng.random_range(range)]
                }
            }
        }
    }

    /// Loads item `index`, re-drawing in training, and draws its augmentation.
    fn prepare(&self, index: usize, epoch: u64) -> Result<Prepare> {
        let mut rng = self.rng(index, epoch);
        let build_seed: u64 = rng.random();
        let min_valid = self.cfg.sample.min_valid_pixels.max(1);
        let first = self.draw_instance(self.items[index], &mut rng);

        // The reference re-draws its object until it has enough valid pixels: first the
        // other instances of the same frame, then random items.
        let mut candidates: Vec<SampleItem> = Vec::new();
        if self.cfg.redraw_lost {
            let mut same: Vec<SampleItem> = self.usable[self.frame_usable[first.frame].clone()]
                .iter()
                .filter(|it| it.instance != first.instance)
                .copied()
                .collect();
            same.shuffle(&mut rng);
            candidates.extend(same);
            for _ in 0..MAX_REDRAWS {
                if let Some(&it) = self.items.choose(&mut rng) {
                    candidates.push(self.draw_instance(it, &mut rng));
                }
            }
            candidates.truncate(MAX_REDRAWS);
        }
        let mut loaded: Option<(usize, FrameImages, Option<GrayImage>)> = None;
        let mut chosen = None;
        // What is reported when every candidate fails: the requested item's reason.
        let mut first_lost = None;
        for item in std::iter::once(first).chain(candidates) {
            let info = &self.dataset.frames[item.frame];
            if loaded.as_ref().is_none_or(|(f, _, _)| *f != item.frame) {
                loaded = Some((item.frame, FrameImages::load(info)?, None));
            }
            let Some((_, frame, label)) = loaded.as_mut() else {
                continue;
            };
            let m = self.load_instance_mask(info, &info.instances[item.instance], label)?;
            if !self.cfg.redraw_lost {
                chosen = Some((item, m));
                break;
            }
            let valid = count_valid(&m.mask, frame, m.tight_box.as_ref());
            if valid >= min_valid {
                chosen = Some((item, m));
                break;
            }
            if first_lost.is_some() {
                continue;
            }
            let (id, obj_id) = self.sample_id(item);
            first_lost = Some(LostSample {
                id,
                obj_id,
                reason: if valid == 0 {
                    LostReason::NoValidPixels
                } else {
                    LostReason::TooFewValidPixels {
                        found: valid,
                        needed: min_valid,
                    }
                },
            });
        }
        let (Some((item, m)), Some((_, frame, label))) = (chosen, loaded) else {
            let (id, obj_id) = self.sample_id(first);
            return Ok(Prepare::Lost(first_lost.unwrap_or(LostSample {
                id,
                obj_id,
                reason: LostReason::NoValidPixels,
            })));
        };
        let mut mask = m.mask;
        if self.cfg.far_depth {
            let obj_id = self.dataset.frames[item.frame].instances[item.instance].obj_id;
            if let Some(o) = self.dataset.objects.get(&obj_id) {
                crate::masks::drop_far_depth(&mut mask, &frame.depth_m, o.diameter_m);
            }
        }
        if let Some(p) = self
            .cfg
            .augment
            .map(|a| a.segment_masks)
            .filter(|&p| p > 0.0)
            && rng.random_bool(p.min(1.0))
        {
            let labels = self.segment_labels(item.frame, &frame)?;
            let k = item.instance as u32 + 1;
            let seg: Vec<bool> = labels.iter().map(|&l| l == k).collect();
            if count_valid(&seg, &frame, m.tight_box.as_ref()) >= min_valid {
                mask = seg;
            }
        }
        let mut prepared = Prepared {
            item,
            frame,
            mask,
            tight_box: m.tight_box,
            jitter: None,
            background: None,
            front: None,
            noise: None,
            add_t_m: [0.0; 3],
            build_seed,
        };
        if let Some(aug) = &self.cfg.augment {
            self.augment(&mut prepared, label, aug, &mut rng)?;
        }
        Ok(Prepare::Ready(Box::new(prepared)))
    }

    /// Draws the training augmentation of a prepared item (§12.3).
    fn augment(
        &self,
        p: &mut Prepared,
        label: Option<GrayImage>,
        aug: &Augment,
        rng: &mut ChaCha8Rng,
    ) -> Result<()> {
        let info = &self.dataset.frames[p.item.frame];
        let same_size = |f: usize| {
            let o = &self.dataset.frames[f];
            f != p.item.frame && (o.width, o.height) == (info.width, info.height)
        };
        p.jitter = aug.jitter.map(|j| j.draw(rng));
        if let Some(occ) = &aug.occluder {
            let min_valid = self.cfg.sample.min_valid_pixels.max(1);
            let before = count_valid(&p.mask, &p.frame, p.tight_box.as_ref());
            let keep = min_valid.max((occ.min_kept_fraction * before as f32).ceil() as usize);
            for _ in 0..occ.tries {
                let Some(&fi) = self.occluder_frames.choose(rng) else {
                    break;
                };
                if !same_size(fi) {
                    continue;
                }
                let other = &self.dataset.frames[fi];
                let masked: Vec<&GtInstance> = other
                    .instances
                    .iter()
                    .filter(|i| Self::has_mask(self.cfg.mask, other, i))
                    .collect();
                if masked.len() < occ.objects.max(1) {
                    continue;
                }
                let picked: Vec<&GtInstance> = masked
                    .choose_multiple(rng, occ.objects.max(1))
                    .copied()
                    .collect();
                let front = self.objects_mask(other, &picked)?;
                let occluded: Vec<bool> =
                    p.mask.iter().zip(&front).map(|(&m, &f)| m && !f).collect();
                if count_valid(&occluded, &p.frame, p.tight_box.as_ref()) >= keep {
                    let rgb =
                        imageio::read_rgb(&other.rgb_path, Some((other.width, other.height)))?;
                    let jitter = aug.jitter.map(|j| j.draw(rng));
                    p.mask = occluded;
                    p.front = Some((rgb, front, jitter));
                    break;
                }
            }
        }
        let synthetic = self.synthetic[p.item.frame];
        if synthetic && aug.background != Background::Keep {
            let is_background: Vec<bool> = match (&label, self.cfg.mask) {
                (Some(l), MaskSource::Label) => gray_to_mask(l, |v| v == 0),
                _ => {
                    let all: Vec<&GtInstance> = info.instances.iter().collect();
                    self.objects_mask(info, &all)?.iter().map(|&m| !m).collect()
                }
            };
            let source = match aug.background {
                Background::OtherFrame => {
                    let pool: Vec<usize> = self
                        .background_frames
                        .iter()
                        .copied()
                        .filter(|&f| same_size(f))
                        .collect();
                    match pool.choose(rng) {
                        Some(&fi) => {
                            let o = &self.dataset.frames[fi];
                            let rgb = imageio::read_rgb(&o.rgb_path, Some((o.width, o.height)))?;
                            Some(PreparedBackground::Frame(
                                rgb,
                                aug.jitter.map(|j| j.draw(rng)),
                            ))
                        }
                        None => None,
                    }
                }
                Background::Procedural => Some(PreparedBackground::Procedural(
                    ProceduralBackground::draw(rng),
                )),
                Background::Keep => None,
            };
            p.background = source.map(|s| (is_background, s));
        }
        if synthetic && aug.synthetic_rgb_noise_sigma > 0.0 {
            p.noise = Some((aug.synthetic_rgb_noise_sigma, rng.random()));
        }
        if aug.translation_noise_m > 0.0 {
            let t = aug.translation_noise_m;
            p.add_t_m = std::array::from_fn(|_| rng.random_range(-t..=t));
        }
        Ok(())
    }

    fn object_input<'a>(&'a self, p: &'a Prepared) -> ObjectInput<'a> {
        let info = &self.dataset.frames[p.item.frame];
        let inst = &info.instances[p.item.instance];
        let object = &self.dataset.objects[&inst.obj_id];
        let symmetric = match &self.cfg.symmetric_obj_ids {
            Some(ids) => ids.contains(&inst.obj_id),
            None => object.symmetric,
        };
        ObjectInput {
            id: SampleId {
                scene_id: info.scene_id,
                im_id: info.im_id,
                gt_index: Some(inst.gt_index),
            },
            obj_id: inst.obj_id,
            class_index: self
                .classes
                .iter()
                .position(|&c| c == inst.obj_id)
                .unwrap_or(0),
            symmetric,
            mask: &p.mask,
            tight_box: p.tight_box,
            gt: Some(GtInput {
                pose: inst.pose,
                model_points_m: self.model_points_m(inst.obj_id),
            }),
        }
    }

    fn build_prepared(&self, p: &Prepared, crop_size: Option<(u32, u32)>) -> Result<SampleOutcome> {
        let object = self.object_input(p);
        let layers = Layers {
            jitter: p.jitter,
            background: p.background.as_ref().map(|(mask, src)| BackgroundLayer {
                is_background: mask,
                source: match src {
                    PreparedBackground::Frame(rgb, jitter) => BackgroundSource::Frame {
                        rgb,
                        jitter: *jitter,
                    },
                    PreparedBackground::Procedural(b) => BackgroundSource::Procedural(*b),
                },
            }),
            noise: p.noise.map(|(sigma, seed)| Noise {
                sigma,
                table: &self.gauss,
                seed,
            }),
            front: p.front.as_ref().map(|(rgb, mask, jitter)| FrontLayer {
                rgb,
                is_front: mask,
                jitter: *jitter,
            }),
        };
        let intrinsics = &self.dataset.frames[p.item.frame].intrinsics;
        let mut rng = ChaCha8Rng::seed_from_u64(p.build_seed);
        let mut out = build_with(
            &p.frame,
            intrinsics,
            &object,
            &self.cfg.sample,
            crop_size,
            &layers,
            &mut rng,
        )?;
        if let SampleOutcome::Sample(s) = &mut out {
            s.translate(p.add_t_m);
            tracing::trace!(
                scene = s.id.scene_id,
                im = s.id.im_id,
                obj = s.obj_id,
                valid = s.num_valid,
                "sample"
            );
        }
        Ok(out)
    }

    /// The sample of item `index` in `epoch` (a batch of one: the exact reference crop).
    pub fn get(&self, index: usize, epoch: u64) -> Result<SampleOutcome> {
        let mut b = self.get_batch(&[index], epoch)?;
        Ok(match (b.samples.pop(), b.lost.pop()) {
            (Some(s), _) => SampleOutcome::Sample(Box::new(s)),
            (None, Some(l)) => SampleOutcome::Lost(l),
            (None, None) => {
                let (id, obj_id) = self.sample_id(self.items[index]);
                SampleOutcome::Lost(LostSample {
                    id,
                    obj_id,
                    reason: LostReason::NoValidPixels,
                })
            }
        })
    }

    /// The samples of items `indices` in `epoch`, with a common crop size (two passes in
    /// reference-crop mode: the largest snapped height and width of the batch).
    ///
    /// Errors: an index out of range, an image that does not load.
    pub fn get_batch(&self, indices: &[usize], epoch: u64) -> Result<Batch> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.items.len()) {
            return Err(DataError::Config {
                field: "index".into(),
                reason: format!("item {bad} of a set of {}", self.items.len()),
            });
        }
        let mut batch = Batch {
            indices: indices.to_vec(),
            ..Batch::default()
        };
        let mut ready = Vec::with_capacity(indices.len());
        for &i in indices {
            match self.prepare(i, epoch)? {
                Prepare::Ready(p) => ready.push(p),
                Prepare::Lost(l) => batch.lost.push(l),
            }
        }
        let common = match self.cfg.sample.crop {
            CropMode::Reference => ready
                .iter()
                .filter_map(|p| {
                    object_crop(&p.frame, &self.object_input(p), &self.cfg.sample, None)
                })
                .map(|c| (c.height(), c.width()))
                .reduce(|a, b| (a.0.max(b.0), a.1.max(b.1))),
            CropMode::Resize { .. } => None,
        };
        for p in &ready {
            match self.build_prepared(p, common)? {
                SampleOutcome::Sample(s) => batch.samples.push(*s),
                SampleOutcome::Lost(l) => batch.lost.push(l),
            }
        }
        Ok(batch)
    }
}
