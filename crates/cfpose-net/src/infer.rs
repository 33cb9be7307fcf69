//! Inference: samples → poses with the estimator and K refiner iterations, the objects of
//! one frame in one batch.
//!
//! [`Estimator::load`] reads a weights folder (a run directory, its `best/`, or an imported
//! DenseFusion model). [`Estimator::estimate`] takes one RGB-D frame, its intrinsics and the
//! objects' masks (or none: then the segmentation network loaded with
//! [`Estimator::with_segmenter`] finds them) and returns one [`ObjectPose`] per object;
//! [`Estimator::estimate_samples`] does the same for samples built by `cfpose_data::sample`,
//! and [`infer_dataset`] runs a whole split and returns BOP19 result rows with the time per
//! image.
//!
//! Below the estimator, on stacked tensors: [`estimate_poses`] and [`refine_poses`] run the
//! networks in micro-batches ([`INFERENCE_MICRO_BATCH`]) with stage times and hypothesis
//! pooling; the networks themselves are in [`crate::model`].
//!
//! The crate docs hold a runnable example of [`Estimator::estimate`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cfpose_data::masks::{BACKGROUND, InstanceMask, LabelMap};
use cfpose_data::poses_file::{FrameRecord, LostRecord, ObjectRecord, StageTimesMs};
use cfpose_data::sample::{
    CropMode, LostSample, ObjectInput, Sample, SampleConfig, SampleId, SampleOutcome, SampleSet,
    SampleSetConfig, build_sample, set::MaskSource,
};
use cfpose_data::{Dataset, Estimate, RgbdFrame};
use cfpose_geom::icp::{self, IcpConfig, IcpModel};
use cfpose_geom::turns::{self, TurnConfig};
use cfpose_geom::{Intrinsics, Pose};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::checkpoint::{self, Bundle, MODEL_CARD_FILE};
use crate::engine::Precision;
use crate::model::BatchPose;
use crate::seg::Segmenter;
use crate::train::{BEST_DIR, CONFIG_FILE, RunConfig, batch};
use crate::{NetError, Result};

mod batching;
mod estimation;

pub use batching::{INFERENCE_MICRO_BATCH, micro_batches};
pub use estimation::{Estimation, StageTimes, estimate_poses, refine_poses};

/// Model points are not needed at inference.
const NO_MODEL_POINTS: usize = 0;

/// The pose of one object, with what produced it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectPose {
    /// The dataset's object id.
    pub obj_id: u32,
    /// The object's name in the weights' object table.
    pub name: String,
    /// The final pose (refined when refinement ran, then by the depth ICP when it ran and
    /// its result was taken), model → camera, metres.
    pub pose: Pose,
    /// The estimator's best hypothesis before refinement.
    pub unrefined: Pose,
    /// The estimator's confidence of that hypothesis, in (0, 1).
    pub confidence: f64,
    /// Refiner iterations applied.
    pub refine_iterations: usize,
    /// Seconds in the estimator and in the refiner, for the batch this object was in,
    /// divided by the batch size.
    pub estimator_s: f64,
    pub refiner_s: f64,
    /// Seconds of segmentation and sample building for the frame, divided by its objects
    /// (0 where the caller built the samples).
    pub segmentation_s: f64,
    pub sampling_s: f64,
    /// Whether the depth ICP ([`EstimateOptions::icp`]) took its result; `None` when it did
    /// not run (off, or no surface points for the object).
    pub icp_accepted: Option<bool>,
    /// Seconds of the depth ICP for this object, the turn hypotheses included.
    pub icp_s: f64,
    /// Whether a turn hypothesis ([`EstimateOptions::turns`]) replaced the pose; `None` when
    /// they were not tried (off, or no surface points).
    #[serde(default)]
    pub turned: Option<bool>,
    /// How well the final pose explains the object's masked depth and colours
    /// ([`cfpose_geom::turns::score`]: the share of depth points within 1 cm of the model
    /// times one plus the colour correlation, less the share of the model the pose puts in
    /// free space); `None` when neither the ICP nor the turns ran,
    /// or the object has no surface points. [`Self::score`] ranks by it.
    #[serde(default)]
    pub fit: Option<f64>,
}

impl ObjectPose {
    /// The ranking score of the pose (what `results.csv` writes as `score`, and what the
    /// evaluator sorts one object's estimates of an image by): the depth-and-colour [`fit`]
    /// where it was measured, else the estimator's [`confidence`]. A segment of the wrong
    /// object (a grey box the segmenter took for the can) gets a confident network pose but
    /// leaves most of its depth points unexplained, so among several masks of one object the
    /// one that fits the model wins.
    ///
    /// [`fit`]: Self::fit
    /// [`confidence`]: Self::confidence
    pub fn score(&self) -> f64 {
        self.fit.unwrap_or(self.confidence)
    }
}

/// What [`Estimator::check_segments`] changed in a label map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SegmentChecks {
    /// Components of a duplicated object painted background.
    pub cleared: usize,
    /// Components of a duplicated object renamed the classifier's second choice.
    pub renamed: usize,
    /// Pixels added by the growth.
    pub grown: usize,
}

/// The label other than background that `map` has on most of the pixels of `mask`, when it
/// has it on more than half of them.
fn majority_label(map: &LabelMap, mask: &[bool]) -> Option<u32> {
    let mut votes: BTreeMap<u32, usize> = BTreeMap::new();
    let mut n = 0usize;
    for (&l, &on) in map.labels.iter().zip(mask) {
        if on {
            n += 1;
            *votes.entry(l).or_default() += 1;
        }
    }
    votes
        .into_iter()
        .filter(|&(l, _)| l != BACKGROUND)
        .max_by_key(|&(_, c)| c)
        .filter(|&(_, c)| 2 * c > n)
        .map(|(l, _)| l)
}

/// Which components taken off their object ([`Estimator::keep_best_fitting`]) are renamed:
/// `tries` holds per component the object it would be renamed, its fit as the object it
/// was named and its fit renamed (`None` without a pose). Per object, of the components that
/// fit it better than what they were named, the one that fits it best (ties: the first);
/// returns object → index into `tries`.
fn renamings(tries: &[(u32, f64, Option<f64>)]) -> BTreeMap<u32, usize> {
    let mut best: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
    for (j, &(obj, named, renamed)) in tries.iter().enumerate() {
        let Some(f) = renamed.filter(|&f| f > named) else {
            continue;
        };
        let e = best.entry(obj).or_insert((f, j));
        if f > e.0 {
            *e = (f, j);
        }
    }
    best.into_iter().map(|(obj, (_, j))| (obj, j)).collect()
}

/// An object of a frame that got no pose, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LostObject {
    pub obj_id: u32,
    pub reason: String,
}

/// Wall time of one frame's stages, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameTimings {
    /// The segmentation network (0 when masks were given).
    pub segmentation_s: f64,
    /// Crops, pixel choice and back-projection.
    pub sampling_s: f64,
    pub estimator_s: f64,
    pub refiner_s: f64,
    /// The depth ICP (0 when it did not run).
    pub icp_s: f64,
    pub total_s: f64,
}

/// What [`Estimator::estimate_frame`] returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePoses {
    pub poses: Vec<ObjectPose>,
    /// Objects whose mask gave no usable sample (the others still get their poses).
    pub lost: Vec<LostObject>,
    pub timings: FrameTimings,
}

impl ObjectPose {
    /// The pose as `poses.json` records it ([`cfpose_data::poses_file::ObjectRecord`]).
    pub fn record(&self) -> ObjectRecord {
        ObjectRecord {
            obj_id: self.obj_id,
            name: self.name.clone(),
            pose: (&self.pose).into(),
            confidence: self.confidence,
            refine_iterations: self.refine_iterations,
            unrefined: (&self.unrefined).into(),
            icp_accepted: self.icp_accepted,
            turned: self.turned,
            fit: self.fit,
        }
    }
}

impl FrameTimings {
    /// The stage times as `poses.json` records them (milliseconds, `None` for a stage that
    /// did not run).
    pub fn to_ms(&self) -> StageTimesMs {
        StageTimesMs::from_seconds(
            self.segmentation_s,
            self.sampling_s,
            self.estimator_s,
            self.refiner_s,
            self.icp_s,
            self.total_s,
        )
    }
}

impl FramePoses {
    /// The frame as `poses.json` records it: `name`, ids and the RGB file say which frame.
    pub fn record(&self, name: String, scene_id: u32, im_id: u32, rgb: PathBuf) -> FrameRecord {
        FrameRecord {
            name,
            scene_id,
            im_id,
            rgb,
            objects: self.poses.iter().map(ObjectPose::record).collect(),
            lost: self
                .lost
                .iter()
                .map(|l| LostRecord {
                    obj_id: l.obj_id,
                    reason: l.reason.clone(),
                })
                .collect(),
            timings_ms: self.timings.to_ms(),
        }
    }
}

/// How [`Estimator::estimate`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateOptions {
    /// Refiner iterations (0 = the estimator only; ignored without a refiner).
    pub refine: usize,
    /// The crop mode; `None` = the one the weights were trained with.
    pub crop: Option<CropMode>,
    /// Only these object ids (`None` = every object the masks hold).
    pub objects: Option<Vec<u32>>,
    /// Masks (given or segmented) with fewer pixels are dropped as noise.
    pub min_mask_pixels: usize,
    /// Segmented components smaller than this fraction of the largest component of the
    /// same object are dropped as fragments.
    pub min_fraction_of_largest: f64,
    /// Seed of the pixel choice (the same frame gives the same poses).
    pub seed: u64,
    /// How many of the most confident per-pixel hypotheses the estimator's pose averages
    /// (1 = the reference's single best; see [`estimate_poses`]).
    pub votes: usize,
    /// Depth ICP after the networks (`None`: off): the object's surface points
    /// ([`Estimator::object_points`]) fitted to its masked depth points, from the network's
    /// pose ([`cfpose_geom::icp`]). Objects without surface points are left as they are.
    pub icp: Option<IcpConfig>,
    /// Turn hypotheses after the networks (`None`: off; [`cfpose_geom::turns`]): the pose and
    /// its turns about the model's principal axes ([`TurnConfig::steps`] per revolution),
    /// each fitted to the depth by the ICP ([`Self::icp`], or its defaults, which then also
    /// fit the start), scored by the depth they explain and by how their surface colours
    /// ([`Estimator::point_colours`]) match the camera's.
    pub turns: Option<TurnConfig>,
    /// One object per class and frame in the segmentation network's output (the YCB-Video
    /// convention, as label maps are read by default): where the network gives one object
    /// several separate components, each is estimated and fitted to the depth, and only the
    /// one whose pose explains its depth and colours best ([`ObjectPose::fit`]) is kept; the
    /// others become background ([`Estimator::keep_best_fitting`]). False keeps every
    /// component as an instance of its own.
    pub one_per_object: bool,
    /// Drop each mask's pixels whose depth lies farther than the object's diameter (from the
    /// weights' card) from the mask's median depth: background the mask does not belong to
    /// ([`cfpose_data::masks::drop_far_depth`]). Objects without a diameter are left as
    /// they are.
    pub far_depth: bool,
    /// Grow each object of the segmentation network's output into the background pixels
    /// where its model, at the pose estimated from its segment, shows the measured depth
    /// within this many metres (`None`: off; [`Estimator::grow_by_fit`]). Depth
    /// segmentation cuts off what the depth alone separates from the rest of an object (the
    /// steep side of a box, a handle in the table's plane); the model puts it back.
    pub grow_masks: Option<f64>,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        Self {
            refine: crate::train::config::REFERENCE_TRAIN_REFINE_ITERATIONS,
            crop: None,
            objects: None,
            min_mask_pixels: DEFAULT_MIN_MASK_PIXELS,
            min_fraction_of_largest: DEFAULT_MIN_FRACTION_OF_LARGEST,
            seed: 0,
            votes: DEFAULT_VOTES,
            icp: None,
            turns: None,
            one_per_object: true,
            far_depth: true,
            grow_masks: Some(DEFAULT_GROW_MASKS_M),
        }
    }
}

/// Default of [`EstimateOptions::grow_masks`]: 1 cm, about three times the depth noise of
/// a structured-light camera at 1 m, and less than the height over the table of the thinnest
/// objects' tops.
pub const DEFAULT_GROW_MASKS_M: f64 = 0.01;

/// Where `cfpose predict` and the Python package look for segmentation weights inside a
/// weights folder.
pub const DEFAULT_SEG_DIR: &str = "segmentation";

/// Refiner iterations at evaluation (the reference's YCB-Video setting): the default of
/// `cfpose predict`, `cfpose infer` and the Python package's `Estimator`.
pub const DEFAULT_REFINE_ITERATIONS: usize = 2;

/// Default of [`EstimateOptions::votes`].
pub const DEFAULT_VOTES: usize = 1;

/// Rounds of turns ([`TurnConfig::rounds`]) with which [`Estimator::keep_best_fitting`]
/// compares an object's components: further rounds also let an object's model explain
/// another object's depth (a bowl's base fits a can seen from above), which blurs the
/// comparison. For the same reason the comparison runs no global search
/// ([`TurnConfig::global_below`] 0). The kept component is then estimated with the options'
/// own turns.
pub const COMPONENT_CHOICE_TURN_ROUNDS: usize = 1;

/// Default of [`EstimateOptions::min_fraction_of_largest`].
pub const DEFAULT_MIN_FRACTION_OF_LARGEST: f64 = 0.25;
/// Default of [`EstimateOptions::min_mask_pixels`].
pub const DEFAULT_MIN_MASK_PIXELS: usize = 30;

/// A loaded estimator (and refiner) ready for inference.
#[derive(Debug)]
pub struct Estimator {
    pub bundle: Bundle,
    pub device: Device,
    /// f32, or CUDA mixed precision ([`Estimator::with_precision`]).
    pub precision: Precision,
    /// The crop the weights were trained with (their run's `config.toml`; the reference
    /// crop for imported weights).
    pub trained_crop: CropMode,
    /// The objects' model points (metres), when the weights folder carries them: surface
    /// samples for weights trained by this version, the mesh vertices for older runs.
    pub object_points: Option<BTreeMap<u32, Vec<cfpose_geom::Vec3>>>,
    /// The colours of `object_points` (8-bit RGB, one per point), when the weights folder
    /// carries them ([`checkpoint::POINT_COLOURS_FILE`]); runs before them have none.
    pub point_colours: Option<BTreeMap<u32, Vec<[u8; 3]>>>,
    /// `object_points` indexed for the depth ICP (surface normals estimated), built on the
    /// first estimate that asks for ICP ([`Self::icp_models`]), so loads without ICP pay
    /// nothing. Reset it after changing `object_points` or `point_colours`.
    pub icp_index: std::sync::OnceLock<BTreeMap<u32, IcpModel>>,
    pub options: EstimateOptions,
    /// The segmentation network, when loaded ([`Estimator::with_segmenter`]).
    pub segmenter: Option<Segmenter>,
}

impl Estimator {
    /// Loads the weights in `dir`: its `best/` when it has one (a training run), otherwise
    /// `dir` itself (a run's latest weights or an imported model).
    pub fn load(dir: &Path, device: Device) -> Result<Self> {
        let best = dir.join(BEST_DIR);
        let from = if best.join(MODEL_CARD_FILE).is_file() {
            best
        } else {
            dir.to_path_buf()
        };
        tracing::info!(weights = %from.display(), "loading weights");
        let bundle = Bundle::load(&from, device)?;
        let (mut object_points, mut point_colours) = (None, None);
        let mut trained_crop = CropMode::Reference;
        for d in [from.as_path(), dir].into_iter().chain(from.parent()) {
            if object_points.is_none() {
                object_points = checkpoint::load_object_points(d)?;
                if let Some(p) = &object_points {
                    point_colours = checkpoint::load_object_colours(d, p)?;
                }
            }
            let p = d.join(CONFIG_FILE);
            if p.is_file() {
                let text =
                    std::fs::read_to_string(&p).map_err(|source| NetError::CheckpointIo {
                        path: p.clone(),
                        source,
                    })?;
                trained_crop = RunConfig::from_toml(&text, &p)?.data.crop;
            }
        }
        Ok(Self {
            bundle,
            device,
            precision: Precision::F32,
            trained_crop,
            object_points,
            point_colours,
            icp_index: std::sync::OnceLock::new(),
            options: EstimateOptions::default(),
            segmenter: None,
        })
    }

    /// The same estimator with `options`.
    pub fn with_options(mut self, options: EstimateOptions) -> Self {
        self.options = options;
        self
    }

    /// The name of object `obj_id` in the weights' table.
    pub fn object_name(&self, obj_id: u32) -> Option<&str> {
        self.bundle
            .card
            .objects
            .iter()
            .find(|o| o.obj_id == obj_id)
            .map(|o| o.name.as_str())
    }

    /// Poses of the objects in `frame` (camera `k`): one per mask in `masks`, or, with `None`,
    /// per instance the segmentation network finds. Objects that give no usable sample are
    /// left out (logged); [`Self::estimate_frame`] reports them and the stage times.
    ///
    /// Errors: a mask of another size than the frame, an object id the weights do not know,
    /// no masks and no segmentation network.
    pub fn estimate(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
        masks: Option<&[InstanceMask]>,
    ) -> Result<Vec<ObjectPose>> {
        let out = self.estimate_frame(frame, k, masks)?;
        for l in &out.lost {
            tracing::warn!(obj_id = l.obj_id, reason = %l.reason, "object lost");
        }
        Ok(out.poses)
    }

    /// [`Self::estimate`] with the lost objects and the per-stage times of the frame.
    pub fn estimate_frame(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
        masks: Option<&[InstanceMask]>,
    ) -> Result<FramePoses> {
        Ok(self.estimate_frame_with(frame, k, masks, &self.options)?.0)
    }

    /// [`Self::estimate_frame`] under `opts`, with the index of each pose's mask (in `masks`,
    /// or in the segmented ones).
    fn estimate_frame_with(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
        masks: Option<&[InstanceMask]>,
        opts: &EstimateOptions,
    ) -> Result<(FramePoses, Vec<usize>)> {
        let t0 = Instant::now();
        let (w, h) = (frame.width(), frame.height());
        let segmented;
        let (masks, t_seg) = match masks {
            // Given masks: the stage did not run, and reports no time.
            Some(m) => (m, 0.0),
            None => {
                segmented = if opts.one_per_object {
                    self.segment_one_per_object(frame, k)?
                } else {
                    self.segment(frame)?
                };
                (&segmented[..], t0.elapsed().as_secs_f64())
            }
        };
        let mut lost = Vec::new();
        // The masks without their far depth and their pixel counts, where any was dropped.
        let near: Vec<Option<(Vec<bool>, usize)>> = masks
            .iter()
            .map(|m| {
                let d = self
                    .bundle
                    .card
                    .objects
                    .iter()
                    .find(|o| o.obj_id == m.obj_id)
                    .and_then(|o| o.diameter_m)
                    .filter(|_| opts.far_depth && m.mask.len() == frame.depth_m.len())?;
                let mut near = m.mask.clone();
                let dropped = cfpose_data::masks::drop_far_depth(&mut near, &frame.depth_m, d);
                (dropped > 0).then(|| (near, m.pixel_count() - dropped))
            })
            .collect();
        let (mut inputs, mut seeds) = (Vec::new(), Vec::new());
        for (i, m) in masks.iter().enumerate() {
            if (m.width, m.height) != (w, h) {
                return Err(NetError::Input {
                    what: format!("mask {i} (object {})", m.obj_id),
                    reason: format!("{}x{} for a {w}x{h} frame", m.width, m.height),
                });
            }
            let Some(class_index) = self
                .bundle
                .card
                .objects
                .iter()
                .position(|o| o.obj_id == m.obj_id)
            else {
                return Err(NetError::Input {
                    what: format!("mask {i}"),
                    reason: format!(
                        "object id {} is not one these weights know (they know {:?})",
                        m.obj_id,
                        self.obj_ids()
                    ),
                });
            };
            if opts
                .objects
                .as_ref()
                .is_some_and(|o| !o.contains(&m.obj_id))
            {
                continue;
            }
            // The pixels of the mask in use (without its far depth).
            let px = near[i]
                .as_ref()
                .map_or_else(|| m.pixel_count(), |(_, n)| *n);
            if px < opts.min_mask_pixels.max(1) {
                lost.push(LostObject {
                    obj_id: m.obj_id,
                    reason: format!(
                        "mask has {px} pixels (fewer than {})",
                        opts.min_mask_pixels.max(1)
                    ),
                });
                continue;
            }
            seeds.push(opts.seed ^ (u64::from(m.obj_id) << 40) ^ px as u64);
            inputs.push(ObjectInput {
                id: SampleId {
                    scene_id: 0,
                    im_id: 0,
                    gt_index: Some(i),
                },
                obj_id: m.obj_id,
                class_index,
                symmetric: self.bundle.card.objects[class_index].symmetric,
                mask: near[i].as_ref().map_or(&m.mask, |(n, _)| n),
                tight_box: None,
                gt: None,
            });
        }
        let mut cfg = self.sample_config(opts.crop.unwrap_or(self.trained_crop));
        // Only the depth fit's score reads the window ([`measure_fit`], [`try_turns`]).
        cfg.depth_view = opts.icp.is_some() || opts.turns.is_some();
        let mut samples = Vec::new();
        // Each object keeps its own snapped crop (the reference's); `estimate_samples` batches
        // the objects whose crops agree in size. A common crop for the whole frame would give
        // small objects the largest object's crop and cost more than it saves.
        for (input, seed) in inputs.iter().zip(&seeds) {
            // The pixel choice depends on the object and its mask, not on the other objects
            // of the frame.
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(*seed);
            let out = build_sample(frame, k, input, &cfg, None, &mut rng)?;
            match out {
                SampleOutcome::Sample(s) => samples.push(*s),
                SampleOutcome::Lost(l) => lost.push(LostObject {
                    obj_id: l.obj_id,
                    reason: l.reason.to_string(),
                }),
            }
        }
        let t_sample = t0.elapsed().as_secs_f64() - t_seg;
        let mut poses = self.estimate_samples_with(&samples, opts.refine, opts)?;
        let mask_of = samples
            .iter()
            .map(|s| s.id.gt_index.unwrap_or(usize::MAX))
            .collect();
        let n = poses.len().max(1) as f64;
        for p in &mut poses {
            p.segmentation_s = t_seg / n;
            p.sampling_s = t_sample / n;
        }
        let timings = FrameTimings {
            segmentation_s: t_seg,
            sampling_s: t_sample,
            estimator_s: poses.iter().map(|p| p.estimator_s).sum(),
            refiner_s: poses.iter().map(|p| p.refiner_s).sum(),
            icp_s: poses.iter().map(|p| p.icp_s).sum(),
            total_s: t0.elapsed().as_secs_f64(),
        };
        Ok((
            FramePoses {
                poses,
                lost,
                timings,
            },
            mask_of,
        ))
    }

    /// `labels` (the segmentation network's, of `frame`) with one component per object: where
    /// an object has several components (of at least [`EstimateOptions::min_mask_pixels`] and
    /// [`EstimateOptions::min_fraction_of_largest`] of its largest), each is estimated under
    /// these options (with the default depth ICP when neither ICP nor turns is on, and
    /// [`COMPONENT_CHOICE_TURN_ROUNDS`] rounds of turns) and all
    /// but the one whose pose fits its depth and colours best ([`ObjectPose::score`]) are
    /// taken off their object. With the classifier's `runner_up` map
    /// ([`Segmenter::segment_ranked`]), a component taken off is renamed the object ranked
    /// second on most of its pixels when the map has none of that object and the component
    /// fits that object better than the one it was named (the classifier's first and second
    /// choice compared by the same fit; of several components that would be renamed one
    /// object, the best fitting); the others are painted background. Objects without surface
    /// points, and maps without such duplicates, are left as they are.
    pub fn keep_best_fitting(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
        mut labels: LabelMap,
        runner_up: Option<&LabelMap>,
    ) -> Result<(LabelMap, SegmentChecks)> {
        let mut checks = SegmentChecks::default();
        let models = self.icp_models();
        let comps = labels.instances_relative(
            self.options.min_mask_pixels.max(1),
            self.options.min_fraction_of_largest,
        );
        let mut count: BTreeMap<u32, usize> = BTreeMap::new();
        for m in &comps {
            *count.entry(m.obj_id).or_default() += 1;
        }
        let dups: Vec<InstanceMask> = comps
            .into_iter()
            .filter(|m| count[&m.obj_id] > 1 && models.contains_key(&m.obj_id))
            .collect();
        if dups.is_empty() {
            return Ok((labels, checks));
        }
        let opts = self.fit_check_options();
        let (out, mask_of) = self.estimate_frame_with(frame, k, Some(&dups), &opts)?;
        // Each mask's fit, and the best-fitting mask of each object (ties: the first).
        let mut fit = vec![f64::NEG_INFINITY; dups.len()];
        let mut best: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
        for (p, &i) in out.poses.iter().zip(&mask_of) {
            if let Some(f) = fit.get_mut(i) {
                *f = p.score();
            }
            let e = best.entry(p.obj_id).or_insert((f64::NEG_INFINITY, i));
            if p.score() > e.0 {
                *e = (p.score(), i);
            }
        }
        let mut taken_off = Vec::new();
        for (i, m) in dups.iter().enumerate() {
            // A mask that gave no pose goes too when another of its object has one.
            if best.get(&m.obj_id).is_some_and(|&(_, b)| b != i) {
                for (l, &on) in labels.labels.iter_mut().zip(&m.mask) {
                    if on {
                        *l = BACKGROUND;
                    }
                }
                taken_off.push(i);
            }
        }
        checks.cleared = taken_off.len();
        if let Some(runner_up) = runner_up.filter(|r| r.labels.len() == labels.labels.len()) {
            let present: std::collections::BTreeSet<u32> = labels.labels.iter().copied().collect();
            // The components taken off whose runner-up the map lacks (their index in `dups`),
            // named that runner-up.
            let (from, masks): (Vec<usize>, Vec<InstanceMask>) = taken_off
                .iter()
                .filter_map(|&i| {
                    let m = &dups[i];
                    let y = majority_label(runner_up, &m.mask)?;
                    (!present.contains(&y) && models.contains_key(&y)).then(|| {
                        let renamed = InstanceMask {
                            obj_id: y,
                            ..m.clone()
                        };
                        (i, renamed)
                    })
                })
                .unzip();
            if !masks.is_empty() {
                let (out, mask_of) = self.estimate_frame_with(frame, k, Some(&masks), &opts)?;
                let mut as_renamed = vec![None; masks.len()];
                for (p, &j) in out.poses.iter().zip(&mask_of) {
                    if let Some(f) = as_renamed.get_mut(j) {
                        *f = Some(p.score());
                    }
                }
                let fits: Vec<(u32, f64, Option<f64>)> = masks
                    .iter()
                    .zip(&from)
                    .zip(as_renamed)
                    .map(|((m, &i), f)| (m.obj_id, fit[i], f))
                    .collect();
                let chosen = renamings(&fits);
                for (&y, &j) in &chosen {
                    for (l, &on) in labels.labels.iter_mut().zip(&masks[j].mask) {
                        if on && *l == BACKGROUND {
                            *l = y;
                        }
                    }
                }
                checks.renamed = chosen.len();
                checks.cleared -= chosen.len();
            }
        }
        tracing::debug!(
            cleared = checks.cleared,
            renamed = checks.renamed,
            "segments of duplicated objects cleared or renamed by their fit"
        );
        Ok((labels, checks))
    }

    /// The options under which [`Self::keep_best_fitting`] and [`Self::grow_by_fit`] estimate
    /// the segmentation network's objects: these options for every object, with the default
    /// depth ICP when neither ICP nor turns is on, and [`COMPONENT_CHOICE_TURN_ROUNDS`]
    /// rounds of turns.
    fn fit_check_options(&self) -> EstimateOptions {
        let mut opts = self.options.clone();
        opts.objects = None;
        if opts.icp.is_none() && opts.turns.is_none() {
            opts.icp = Some(IcpConfig::default());
        }
        if let Some(t) = opts.turns.as_mut() {
            t.rounds = COMPONENT_CHOICE_TURN_ROUNDS;
            // A comparison of fits, not a search for the best pose: no global search.
            t.global_below = 0.0;
        }
        opts
    }

    /// `labels` (the segmentation network's, of `frame`, one component per object) with each
    /// object grown into the background pixels where its model, at the pose estimated from
    /// its segment ([`Self::fit_check_options`]), shows the measured depth within `tol_m` ([`cfpose_data::masks::grow_into_model`]). Returns the map and
    /// the pixels added; objects without surface points are left as they are.
    pub fn grow_by_fit(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
        mut labels: LabelMap,
        tol_m: f64,
    ) -> Result<(LabelMap, usize)> {
        let models = self.icp_models();
        let comps: Vec<InstanceMask> = labels
            .instances_relative(
                self.options.min_mask_pixels.max(1),
                self.options.min_fraction_of_largest,
            )
            .into_iter()
            .filter(|m| models.contains_key(&m.obj_id))
            .collect();
        if comps.is_empty() {
            return Ok((labels, 0));
        }
        let opts = self.fit_check_options();
        let (out, _) = self.estimate_frame_with(frame, k, Some(&comps), &opts)?;
        let (w, h) = (frame.width(), frame.height());
        let mut added = 0;
        for p in &out.poses {
            let Some(model) = models.get(&p.obj_id) else {
                continue;
            };
            let at_pose = model.points().iter().map(|q| p.pose.transform(q));
            let model_depth = cfpose_geom::camera::splat_depth(at_pose, k, w, h, model.spacing());
            added += cfpose_data::masks::grow_into_model(
                &mut labels,
                p.obj_id,
                &frame.depth_m,
                &model_depth,
                tol_m,
            );
        }
        tracing::debug!(added, "pixels added to segments by their fit");
        Ok((labels, added))
    }

    /// `labels` (the segmentation network's, of `frame`) checked by the fit of their poses:
    /// one component per object ([`Self::keep_best_fitting`], with the classifier's
    /// `runner_up` map when given), then grown by their fit when
    /// [`EstimateOptions::grow_masks`] is set ([`Self::grow_by_fit`]). Returns the map and
    /// what was changed.
    pub fn check_segments(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
        labels: LabelMap,
        runner_up: Option<&LabelMap>,
    ) -> Result<(LabelMap, SegmentChecks)> {
        let (labels, mut checks) = self.keep_best_fitting(frame, k, labels, runner_up)?;
        match self.options.grow_masks {
            Some(tol) => {
                let (labels, grown) = self.grow_by_fit(frame, k, labels, tol)?;
                checks.grown = grown;
                Ok((labels, checks))
            }
            None => Ok((labels, checks)),
        }
    }

    /// The segmentation network's instances of `frame` with one component per object
    /// ([`Self::check_segments`]).
    fn segment_one_per_object(
        &self,
        frame: &RgbdFrame,
        k: &Intrinsics,
    ) -> Result<Vec<InstanceMask>> {
        let (labels, runner_up) = self.segmenter()?.segment_ranked(frame)?;
        let (labels, _) = self.check_segments(frame, k, labels, runner_up.as_ref())?;
        Ok(labels.instances_relative(
            self.options.min_mask_pixels.max(1),
            self.options.min_fraction_of_largest,
        ))
    }

    /// The same estimator with a segmentation network for [`Self::estimate`] without masks
    /// and for masks from boxes.
    pub fn with_segmenter(mut self, segmenter: Segmenter) -> Self {
        self.segmenter = Some(segmenter);
        self
    }

    /// [`Self::with_segmenter`] with the segmentation weights in `dir` (`cfpose train-seg
    /// --out DIR`; its `best/` when present), on this estimator's device. Every object the
    /// segmenter labels must be one these weights know.
    pub fn with_segmenter_from(self, dir: &Path) -> Result<Self> {
        let seg = Segmenter::load(dir, self.device)?;
        let known = self.obj_ids();
        if let Some(id) = seg
            .card
            .obj_ids()
            .into_iter()
            .find(|id| *id != BACKGROUND && !known.contains(id))
        {
            return Err(NetError::Input {
                what: format!("segmentation weights {}", dir.display()),
                reason: format!(
                    "they label object {id}, which the pose weights do not know (they know \
                     {known:?})"
                ),
            });
        }
        Ok(self.with_segmenter(seg))
    }

    fn segmenter(&self) -> Result<&Segmenter> {
        self.segmenter.as_ref().ok_or_else(|| NetError::Input {
            what: "masks".into(),
            reason: "no masks were given and no segmentation weights are loaded \
                     (Estimator::with_segmenter_from, `cfpose train-seg`)"
                .into(),
        })
    }

    /// Instance masks of `frame` from the segmentation network: connected components of its
    /// labels with at least `min_mask_pixels` pixels and `min_fraction_of_largest` of the
    /// object's largest component.
    pub fn segment(&self, frame: &RgbdFrame) -> Result<Vec<InstanceMask>> {
        Ok(self.segmenter()?.segment(frame)?.instances_relative(
            self.options.min_mask_pixels.max(1),
            self.options.min_fraction_of_largest,
        ))
    }

    /// One mask per box: the pixels inside it that the segmentation network labels as the
    /// box's object (or as any object when too few are), with valid depth.
    pub fn segment_boxes(
        &self,
        frame: &RgbdFrame,
        boxes: &[cfpose_data::masks::ObjectBox],
    ) -> Result<Vec<InstanceMask>> {
        self.segmenter()?
            .segment_boxes(frame, boxes, self.options.min_mask_pixels.max(1))
    }

    /// The same estimator running at `precision` (mixed precision needs CUDA).
    pub fn with_precision(mut self, precision: Precision) -> Result<Self> {
        precision.check(self.device)?;
        self.precision = precision;
        Ok(self)
    }

    /// Whether a refiner was loaded.
    pub fn has_refiner(&self) -> bool {
        self.bundle.refiner.is_some()
    }

    /// Object ids in network order.
    pub fn obj_ids(&self) -> Vec<u32> {
        self.bundle.card.objects.iter().map(|o| o.obj_id).collect()
    }

    /// The sample settings this model expects (N from its config), with the depth view the
    /// turns' free-space check uses.
    pub fn sample_config(&self, crop: CropMode) -> SampleConfig {
        SampleConfig {
            num_points: self.bundle.card.config.num_points as usize,
            num_model_points: NO_MODEL_POINTS,
            crop,
            min_valid_pixels: 1,
            // The turns' free-space check ([`cfpose_geom::turns::free_space`]).
            depth_view: true,
        }
    }

    /// The objects' surface points indexed for the depth ICP ([`Self::icp_index`], built
    /// here on first use); objects without points are absent.
    pub fn icp_models(&self) -> &BTreeMap<u32, IcpModel> {
        self.icp_index
            .get_or_init(|| icp_models(self.object_points.as_ref(), self.point_colours.as_ref()))
    }

    /// Poses of `samples` (their `class_index` in this model's object order), batched by
    /// crop size, with `refine` refiner iterations (0 without a refiner).
    pub fn estimate_samples(&self, samples: &[Sample], refine: usize) -> Result<Vec<ObjectPose>> {
        self.estimate_samples_with(samples, refine, &self.options)
    }

    /// [`Self::estimate_samples`] with the ICP and turns of `opts`.
    fn estimate_samples_with(
        &self,
        samples: &[Sample],
        refine: usize,
        opts: &EstimateOptions,
    ) -> Result<Vec<ObjectPose>> {
        let refine = if self.has_refiner() { refine } else { 0 };
        let mut out: Vec<Option<ObjectPose>> = vec![None; samples.len()];
        for group in batch::group_by_crop(samples) {
            let chunk: Vec<Sample> = group.iter().map(|&i| samples[i].clone()).collect();
            let poses = self.estimate_batch(&chunk, refine)?;
            for (i, p) in group.into_iter().zip(poses) {
                out[i] = Some(p);
            }
        }
        let mut out: Vec<ObjectPose> = out.into_iter().flatten().collect();
        // Turns imply the ICP: the start is fitted as each turned hypothesis is.
        let icp = (opts.icp).or(opts.turns.map(|_| IcpConfig::default()));
        if let Some(cfg) = &icp {
            for (s, p) in samples.iter().zip(&mut out) {
                fit_depth(self.icp_models(), s, p, cfg);
            }
        }
        if let (Some(cfg), Some(icp)) = (&opts.turns, &icp) {
            for (s, p) in samples.iter().zip(&mut out) {
                try_turns(self.icp_models(), s, p, icp, cfg);
            }
        }
        if icp.is_some() {
            let cfg = opts.turns.unwrap_or_default();
            for (s, p) in samples.iter().zip(&mut out) {
                measure_fit(self.icp_models(), s, p, &cfg);
            }
        }
        Ok(out)
    }

    fn estimate_batch(&self, samples: &[Sample], refine: usize) -> Result<Vec<ObjectPose>> {
        let t = batch::stack(samples, self.device)?;
        let b = samples.len() as f64;
        self.precision.run(|| {
            tch::no_grad(|| {
                let t0 = Instant::now();
                let est = estimate_poses(
                    &self.bundle.estimator.net,
                    &t.img,
                    &t.points,
                    &t.choose,
                    &t.obj,
                    self.options.votes as i64,
                    &mut StageTimes::default(),
                )?;
                let unrefined = to_poses(&est.pose)?;
                let t1 = Instant::now();
                let mut pose = est.pose.shallow_clone();
                let refiner_runs = refine > 0 && self.bundle.refiner.is_some();
                if let Some(r) = &self.bundle.refiner {
                    pose = refine_poses(&r.net, pose, &t.points, &est.emb, &t.obj, refine)?;
                }
                let refined = to_poses(&pose)?;
                // A refiner that did not run reports no time.
                let t2 = if refiner_runs { Instant::now() } else { t1 };
                let conf: Vec<f32> = Vec::try_from(
                    est.confidence
                        .to_device(Device::Cpu)
                        .to_kind(tch::Kind::Float),
                )?;
                Ok(samples
                    .iter()
                    .zip(unrefined)
                    .zip(refined)
                    .zip(conf)
                    .map(|(((s, u), p), c)| ObjectPose {
                        obj_id: s.obj_id,
                        name: self.object_name(s.obj_id).unwrap_or_default().to_string(),
                        pose: p,
                        unrefined: u,
                        confidence: f64::from(c),
                        refine_iterations: refine,
                        estimator_s: (t1 - t0).as_secs_f64() / b,
                        refiner_s: (t2 - t1).as_secs_f64() / b,
                        segmentation_s: 0.0,
                        sampling_s: 0.0,
                        icp_accepted: None,
                        icp_s: 0.0,
                        turned: None,
                        fit: None,
                    })
                    .collect())
            })
        })
    }
}

/// The depth ICP on one object: its sample's cloud (without any training offset) against its
/// surface points in `models`, from the networks' pose; records whether the result was taken
/// and the time. An object without surface points is left as it is (`icp_accepted` `None`).
pub fn fit_depth(
    models: &BTreeMap<u32, IcpModel>,
    sample: &Sample,
    pose: &mut ObjectPose,
    cfg: &IcpConfig,
) {
    let Some(model) = models.get(&sample.obj_id) else {
        return;
    };
    let t0 = Instant::now();
    let out = icp::refine(model, &observed_points(sample), &pose.pose, cfg);
    pose.pose = out.pose;
    pose.icp_accepted = Some(out.accepted);
    pose.icp_s = t0.elapsed().as_secs_f64();
}

/// The sample's cloud without any training offset: the object's masked depth points.
pub fn observed_points(sample: &Sample) -> Vec<cfpose_geom::Vec3> {
    sample
        .cloud_m
        .iter()
        .map(|p| [0, 1, 2].map(|k| f64::from(p[k] - sample.add_t_m[k])))
        .collect()
}

/// The colour of each cloud point: its pixel in the sample's crop, back from the networks'
/// normalisation to 0..255.
pub fn observed_colours(sample: &Sample) -> Option<Vec<[f32; 3]>> {
    let plane = (sample.crop_hw.0 as usize) * (sample.crop_hw.1 as usize);
    if sample.image.len() != 3 * plane {
        return None;
    }
    sample
        .choose
        .iter()
        .map(|&i| {
            let i = usize::try_from(i).ok().filter(|&i| i < plane)?;
            Some([0, 1, 2].map(|c| {
                let v = sample.image[c * plane + i] * cfpose_data::sample::IMAGENET_STD[c]
                    + cfpose_data::sample::IMAGENET_MEAN[c];
                255.0 * v
            }))
        })
        .collect()
}

/// The fit of one object's final pose to its masked depth and colours
/// ([`ObjectPose::fit`], scored as the turns score, `cfg`); objects without surface points
/// are left as they are.
pub fn measure_fit(
    models: &BTreeMap<u32, IcpModel>,
    sample: &Sample,
    pose: &mut ObjectPose,
    cfg: &TurnConfig,
) {
    let Some(model) = models.get(&sample.obj_id) else {
        return;
    };
    let rgb = observed_colours(sample);
    let fit = turns::score(
        model,
        &observed_points(sample),
        rgb.as_deref(),
        sample.view.as_ref(),
        &pose.pose,
        cfg,
    );
    pose.fit = Some(fit.total);
}

/// The turn hypotheses on one object ([`EstimateOptions::turns`]), from its pose so far:
/// records whether a turn was taken and adds the time to `icp_s`. Objects without surface
/// points are left as they are (`turned` `None`). Symmetric objects are tried too: a
/// symmetry the metric forgives is a turn that scores no better, while a quarter turn of a
/// mug whose handle the depth shows, or a can lying the wrong way, is not forgiven.
pub fn try_turns(
    models: &BTreeMap<u32, IcpModel>,
    sample: &Sample,
    pose: &mut ObjectPose,
    icp: &IcpConfig,
    cfg: &TurnConfig,
) {
    let Some(model) = models.get(&sample.obj_id) else {
        return;
    };
    let t0 = Instant::now();
    let rgb = observed_colours(sample);
    let out = turns::best_turn(
        model,
        &observed_points(sample),
        rgb.as_deref(),
        sample.view.as_ref(),
        &pose.pose,
        icp,
        cfg,
    );
    tracing::debug!(
        obj_id = sample.obj_id,
        turned = out.turned,
        hypotheses = out.hypotheses,
        start = ?out.start,
        chosen = ?out.chosen,
        "turn hypotheses"
    );
    pose.pose = out.pose;
    pose.turned = Some(out.turned);
    pose.icp_s += t0.elapsed().as_secs_f64();
}

/// The surface points of each object indexed for the depth ICP (none without points), with
/// their colours where `colours` has them.
pub fn icp_models(
    points: Option<&BTreeMap<u32, Vec<cfpose_geom::Vec3>>>,
    colours: Option<&BTreeMap<u32, Vec<[u8; 3]>>>,
) -> BTreeMap<u32, IcpModel> {
    points
        .into_iter()
        .flatten()
        .filter(|(_, p)| !p.is_empty())
        .map(|(id, p)| {
            let model = IcpModel::new(p);
            // The loader checks the counts; colours that do not match are left out.
            let model = match colours
                .and_then(|c| c.get(id))
                .filter(|c| c.len() == p.len())
            {
                Some(c) => model
                    .with_colours(c)
                    .unwrap_or_else(|e| unreachable!("counts checked: {e}")),
                None => model,
            };
            (*id, model)
        })
        .collect()
}

/// Poses of a batch on the host, re-orthonormalised in f64 (the network's f32 rotations
/// deviate from orthonormal by ~1e-7).
pub fn to_poses(p: &BatchPose) -> Result<Vec<Pose>> {
    let host = |t: &tch::Tensor| -> Result<Vec<f32>> {
        Ok(Vec::try_from(
            t.to_device(Device::Cpu)
                .to_kind(tch::Kind::Float)
                .contiguous()
                .view([-1]),
        )?)
    };
    let (rot, trans) = (host(&p.rot)?, host(&p.trans)?);
    let mut out = Vec::with_capacity(trans.len() / 3);
    for (r, t) in rot.chunks_exact(9).zip(trans.chunks_exact(3)) {
        let m = Matrix3::from_row_slice(&r.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
        if !m.iter().all(|x| x.is_finite()) || !t.iter().all(|x| x.is_finite()) {
            return Err(NetError::Input {
                what: "pose".into(),
                reason: "the network produced a non-finite pose".into(),
            });
        }
        let svd = m.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
            return Err(NetError::Input {
                what: "pose".into(),
                reason: "rotation SVD failed".into(),
            });
        };
        let mut r = u * vt;
        if r.determinant() < 0.0 {
            let mut u = u;
            u.column_mut(2).neg_mut();
            r = u * vt;
        }
        let t = Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]));
        out.push(Pose::new(r, t));
    }
    Ok(out)
}

/// Where inference takes its object masks from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MaskInput {
    /// The dataset's GT visible masks (or label images for YCB-Video).
    Gt,
    /// Label PNGs `DIR/SSSSSS/IIIIII.png` (scene, image id), pixel value = object id (what
    /// `cfpose predict` and a segmentation network write).
    LabelDir(PathBuf),
}

/// What [`infer_dataset`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct InferOutput {
    pub estimates: Vec<Estimate>,
    /// Objects that gave no sample (no valid pixel on their mask), per frame.
    pub lost: Vec<LostSample>,
    pub frames: usize,
    /// Mean seconds per image (sample building + network).
    pub mean_image_s: f64,
}

/// Runs the estimator (+ `refine` refiner iterations) over every GT instance of the
/// model's objects in `dataset`, the objects of a frame as one batch. Each estimate's
/// `time_s` is its image's wall time (sample building and network), as BOP19 asks.
pub fn infer_dataset(
    est: &Estimator,
    mut dataset: Dataset,
    masks: &MaskInput,
    crop: CropMode,
    refine: usize,
    on_frame: &mut dyn FnMut(usize, usize),
) -> Result<InferOutput> {
    let mut sc = SampleSetConfig::reference(dataset.format, est.sample_config(crop), false);
    sc.classes = Some(est.obj_ids());
    if let MaskInput::LabelDir(dir) = masks {
        for f in &mut dataset.frames {
            let p = cfpose_data::masks::label_png_path(dir, f.scene_id, f.im_id);
            if !p.is_file() {
                return Err(NetError::Input {
                    what: "masks".into(),
                    reason: format!(
                        "no label image {} for scene {} image {}",
                        p.display(),
                        f.scene_id,
                        f.im_id
                    ),
                });
            }
            f.label_path = Some(p);
        }
        sc.mask = MaskSource::Label;
    }
    let set = SampleSet::new(dataset, sc)?;
    // Items of a frame are contiguous in the set's order.
    let mut by_frame: Vec<Vec<usize>> = Vec::new();
    let mut last = None;
    for (i, it) in set.items().iter().enumerate() {
        if last != Some(it.frame) {
            by_frame.push(Vec::new());
            last = Some(it.frame);
        }
        if let Some(v) = by_frame.last_mut() {
            v.push(i);
        }
    }
    let (mut estimates, mut lost) = (Vec::new(), Vec::new());
    let mut total_s = 0.0;
    let frames = by_frame.len();
    for (k, items) in by_frame.iter().enumerate() {
        let t0 = Instant::now();
        let batch = match crop {
            // Resized crops share one size: one batch, each image decoded once.
            CropMode::Resize { .. } => set.get_batch(items, 0)?,
            // Reference crops keep each object's own snapped crop (as the reference evaluates);
            // `estimate_samples` batches the objects whose crops agree in size.
            CropMode::Reference => {
                let mut b = cfpose_data::sample::Batch::default();
                for &i in items {
                    match set.get(i, 0)? {
                        SampleOutcome::Sample(s) => b.samples.push(*s),
                        SampleOutcome::Lost(l) => b.lost.push(l),
                    }
                }
                b
            }
        };
        let poses = est.estimate_samples(&batch.samples, refine)?;
        let image_s = t0.elapsed().as_secs_f64();
        total_s += image_s;
        for (s, p) in batch.samples.iter().zip(poses) {
            estimates.push(Estimate {
                scene_id: s.id.scene_id,
                im_id: s.id.im_id,
                obj_id: s.obj_id,
                score: p.score(),
                pose: p.pose,
                time_s: image_s,
            });
        }
        lost.extend(batch.lost);
        on_frame(k + 1, frames);
    }
    Ok(InferOutput {
        estimates,
        lost,
        frames,
        mean_image_s: total_s / frames.max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_component_is_renamed_only_when_it_fits_better_and_best_for_its_object() {
        // (object, fit as named, fit renamed)
        let tries = [
            (5, 0.6, Some(0.5)), // fits worse renamed: stays cleared
            (6, 0.4, Some(0.7)), // better: renamed 6
            (6, 0.3, Some(0.9)), // better and the best for 6
            (7, 0.2, None),      // no pose renamed
            (8, 0.5, Some(0.5)), // a tie is not better
            (9, 0.1, Some(0.2)),
        ];
        let got: Vec<(u32, usize)> = renamings(&tries).into_iter().collect();
        assert_eq!(got, vec![(6, 2), (9, 5)]);
        assert!(renamings(&[]).is_empty());
    }

    #[test]
    fn the_majority_label_is_an_object_on_more_than_half_of_the_mask() {
        let map = LabelMap::new(4, 1, vec![3, 3, 0, 2]).unwrap();
        assert_eq!(majority_label(&map, &[true, true, true, false]), Some(3));
        // 3 on two of four: not more than half.
        assert_eq!(majority_label(&map, &[true, true, true, true]), None);
        // Background is never the answer.
        assert_eq!(majority_label(&map, &[false, false, true, false]), None);
        assert_eq!(majority_label(&map, &[false; 4]), None);
    }
}
