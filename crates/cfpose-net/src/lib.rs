//! The Correlation Fusion network in tch/libtorch (paper Section III, `reference_spec.md`).
//!
//! The models, losses and trainers use tch (`Tensor`, `nn` layers, `no_grad`) directly;
//! [`engine`] holds what is global to the process: device selection, the thread count,
//! seeding, the inference precision and facts about the linked libtorch (DESIGN.md engine
//! notes).
//!
//! From a camera frame to poses: load weights with [`infer::Estimator::load`], then call
//! [`infer::Estimator::estimate`] with the RGB-D frame, its intrinsics and the objects' masks
//! (or `None` to let the segmentation network find them). On a generated frame:
//!
//! ```
//! use cfpose_data::masks::InstanceMask;
//! use cfpose_net::checkpoint::{Bundle, ModelCard, ObjectEntry};
//! use cfpose_net::infer::Estimator;
//! use cfpose_net::model::ModelConfig;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // A generated 320x240 frame of two built-in objects, with their GT poses and masks.
//! let ex = cfpose_data::synth::example_frame(320, 240, 2, 7)?;
//!
//! // Weights: a fresh `small` model for the nine built-in objects here; in practice
//! // `cfpose train --out runs/NAME` writes them and `Estimator::load("runs/NAME", ..)` reads
//! // them.
//! let dir = tempfile::tempdir()?;
//! let objects = ObjectEntry::builtin();
//! let config = ModelConfig::small().with_objects(objects.len());
//! let card = ModelCard::new(config, objects, "doc example".into())?;
//! Bundle::new(card, tch::Device::Cpu)?.save(dir.path())?;
//! let est = Estimator::load(dir.path(), tch::Device::Cpu)?;
//!
//! let (w, h) = (ex.frame.width(), ex.frame.height());
//! let masks: Vec<InstanceMask> = ex
//!     .instances
//!     .iter()
//!     .map(|i| InstanceMask::new(i.obj_id, w, h, i.mask.clone()))
//!     .collect::<Result<_, _>>()?;
//! let poses = est.estimate(&ex.frame, &ex.intrinsics, Some(&masks))?;
//! assert_eq!(poses.len(), ex.instances.len());
//! for (p, gt) in poses.iter().zip(&ex.instances) {
//!     assert_eq!((p.obj_id, p.refine_iterations), (gt.obj_id, 2));
//!     assert!(p.confidence > 0.0 && p.estimator_s > 0.0);
//!     // A rotation and a translation in metres, model -> camera (accurate once trained).
//!     assert!(p.pose.orthonormality_error() < 1e-9 && p.pose.t.iter().all(|v| v.is_finite()));
//!     println!("{}: t = {:?} m (GT {:?})", p.name, p.pose.t_array(), gt.pose.t_array());
//! }
//! # Ok(()) }
//! ```

pub mod checkpoint;
pub mod engine;
pub mod error;
pub mod infer;
pub mod loss;
pub mod mask_source;
pub mod model;
pub mod optim;
pub mod preset;
pub mod pth;
pub mod seg;
pub mod train;

pub use engine::{DeviceSpec, EngineInfo};
pub use error::{NetError, Result};
pub use tch::Device;
