//! Semantic segmentation of RGB-D frames (paper III-A): the networks of
//! [`crate::model::segnet`] trained on a dataset's GT masks, its weights folder, inference
//! into label maps and per-object instance masks, and its evaluation.
//!
//! Two kinds of network: per-pixel ones (the paper's SegNet, a U-Net), whose labels
//! [`Segmenter::segment`] cleans with the frame's depth ([`cfpose_data::depth_seg`]), and the
//! default segment classifier ([`segments`]), which names the frame's depth segments.
//!
//! A **weights folder** holds
//!
//! * `seg.toml`: a [`SegCard`], i.e. the format version, the [`SegNetConfig`] that fixes every
//!   shape, and the class table (index → `obj_id` and name, index 0 = background);
//! * `segnet.safetensors`: the network's variables (BatchNorm running statistics included).
//!
//! Both are written atomically and loaded strictly (a missing file, a bad field, or a tensor
//! missing, extra or of another shape is an error naming the file), as the pose bundles of
//! [`crate::checkpoint`] are. A `train-seg` run directory is itself a weights folder (the
//! latest epoch) with the best epoch in `best/`, which [`Segmenter::load`] prefers.
//!
//! ```no_run
//! use cfpose_data::sample::FrameImages;
//! use cfpose_net::seg::{Segmenter, evaluate};
//! let seg = Segmenter::load("runs/seg".as_ref(), tch::Device::Cpu)?;
//! let ds = cfpose_data::Dataset::open("data".as_ref(), None, "test", None)?;
//! let frame = FrameImages::load(&ds.frames[0])?;
//! let labels = seg.segment(&frame)?; // object id per pixel, 0 = background
//! let objects = seg.instances(&frame, 100)?; // connected instances of >= 100 pixels
//! let report = evaluate(&seg, &ds)?;
//! println!("mIoU {:?}", report.miou);
//! # let _ = (labels, objects);
//! # Ok::<(), cfpose_net::NetError>(())
//! ```
//!
//! [`SegNetConfig`]: crate::model::SegNetConfig

pub mod card;
pub mod data;
pub mod eval;
pub mod loss;
pub mod preset;
pub mod segmenter;
pub mod segments;
pub mod train;

pub use card::{SEG_CARD_FILE, SEG_WEIGHTS_FILE, SegCard, SegClass};
pub use data::gt_label_map;
pub use eval::{
    ClassIou, Confusion, LabelPost, SegReport, SegReportPaths, evaluate, evaluate_frames,
    evaluate_frames_with,
};
pub use segmenter::Segmenter;
pub use train::{
    ClassWeighting, SegDataConfig, SegEpochRecord, SegEvent, SegKeep, SegObserver, SegRunConfig,
    SegStepRecord, SegTrainConfig, SegTrainSummary, SegTrainer,
};
