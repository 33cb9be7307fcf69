//! Our own weight files: safetensors with the model config beside them, and the import of
//! DenseFusion's released PyTorch checkpoints into that format (DESIGN.md "Runs on disk",
//! `reference_spec.md` §17).
//!
//! A **bundle** is a folder holding
//!
//! * `model.toml`: a [`ModelCard`], i.e. the format version, the [`ModelConfig`](crate::model::ModelConfig) that fixes every
//!   shape, the object table (network class index = position in it) and where the weights came
//!   from;
//! * `estimator.safetensors`: the [`PoseNet`](crate::model::PoseNet) variables under their DenseFusion names;
//! * `refiner.safetensors`: the [`PoseRefineNet`](crate::model::PoseRefineNet) variables, when the card says it has one.
//!
//! Every file is written atomically (`cfpose_data::io::write_atomic_with`: a temporary file in
//! the same folder, synced, then renamed over the target), so an interrupted or failed save
//! leaves what was there before. Loading is strict: every variable of the network must be in
//! the file with its shape and the file may hold nothing else; a violation is an error naming
//! the file, the tensor and both shapes (or listing the missing and unexpected names), never a
//! libtorch panic.
//!
//! ```no_run
//! use cfpose_net::checkpoint::{Bundle, import_densefusion, paper_card};
//! use cfpose_net::model::Fusion;
//! let card = paper_card("paper-ycbv", Fusion::DenseFusion, "DenseFusion release".into())?;
//! let (bundle, report) = import_densefusion(
//!     "pose_model.pth".as_ref(),
//!     Some("pose_refine_model.pth".as_ref()),
//!     card,
//! )?;
//! bundle.save("weights/ycbv".as_ref())?;
//! let again = Bundle::load("weights/ycbv".as_ref(), tch::Device::Cpu)?;
//! # let _ = (report, again);
//! # Ok::<(), cfpose_net::NetError>(())
//! ```
//!
//! The module by job: [`card`] (`model.toml` and the TOML card reading shared with `seg.toml`),
//! [`tensors`] (safetensors files and strict loading into a `VarStore`), [`bundle`] (the
//! folder of card and networks), [`import`] (the paper presets' object tables and DenseFusion's
//! `.pth` files).

pub mod bundle;
pub mod card;
pub mod import;
pub mod tensors;

pub use bundle::{
    Bundle, Network, load_object_colours, load_object_points, object_surface_samples,
    save_object_colours, save_object_points, save_object_samples,
};
pub(crate) use card::{
    CardFile, card_from_toml, card_to_toml, nested_problem, read_card, validate_card, write_card,
};
pub use card::{ModelCard, ObjectEntry};
pub use import::{
    DATA_PARALLEL_PREFIX, ImportReport, LINEMOD_DIAMETERS_MM, LINEMOD_NAMES,
    LINEMOD_SYMMETRIC_OBJ_IDS, LM_OBJ_IDS, MMCL_NAME_FRAGMENT, NetImport, YCBV_CLASS_NAMES,
    YCBV_REFERENCE_SYMMETRIC_OBJ_IDS, import_densefusion, paper_card, paper_objects,
};
pub use tensors::{
    LoadRules, check_tensors, load_into, load_varstore, read_safetensors, save_varstore,
    write_safetensors,
};

/// The model card's file name inside a bundle.
pub const MODEL_CARD_FILE: &str = "model.toml";
/// The estimator's weights inside a bundle.
pub const ESTIMATOR_FILE: &str = "estimator.safetensors";
/// The refiner's weights inside a bundle.
pub const REFINER_FILE: &str = "refiner.safetensors";
/// The model card format this build writes and reads.
pub const MODEL_CARD_FORMAT: u32 = 1;
/// Optional: the objects' model points (one `[P, 3]` f32 tensor in metres per object, named
/// `obj_NNNNNN`), for overlays, 3D boxes and the depth ICP at prediction time: surface samples
/// of the mesh ([`cfpose_data::mesh::Mesh::surface_points`]; runs before ICP kept the vertices).
pub const POINTS_FILE: &str = "points.safetensors";
/// Optional beside [`POINTS_FILE`]: the colours of those points (one `[P, 3]` u8 tensor per
/// object, named as its points), for the appearance check of the turn hypotheses
/// (`cfpose_geom::turns`). Runs before it have none.
pub const POINT_COLOURS_FILE: &str = "point_colours.safetensors";
/// Model points kept per object in [`POINTS_FILE`].
pub const POINTS_PER_OBJECT: usize = 2000;
