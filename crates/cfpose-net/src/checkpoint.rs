//! Our own weight files: safetensors with the model config beside them, and the import of
//! DenseFusion's released PyTorch checkpoints into that format (DESIGN.md "Runs on disk",
//! `reference_spec.md` §17).
//!
//! A **bundle** is a folder holding
//!
//! * `model.toml`: a [`ModelCard`], i.e. the format version, the [`ModelConfig`] that fixes every
//!   shape, the object table (network class index = position in it) and where the weights came
//!   from;
//! * `estimator.safetensors`: the [`PoseNet`] variables under their DenseFusion names;
//! * `refiner.safetensors`: the [`PoseRefineNet`] variables, when the card says it has one.
//!
//! Every file is written atomically (a temporary file in the same folder, synced, then renamed
//! over the target), so an interrupted or failed save leaves what was there before. Loading is
//! strict: every variable of the network must be in the file with its shape and the file may
//! hold nothing else; a violation is an error naming the file, the tensor and both shapes (or
//! listing the missing and unexpected names), never a libtorch panic.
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

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn::VarStore};

use crate::model::{Fusion, ModelConfig, PoseNet, PoseRefineNet, count_parameters};
use crate::weights::{LoadRules, load_into};
use crate::{NetError, Result};

/// The model card's file name inside a bundle.
pub const MODEL_CARD_FILE: &str = "model.toml";
/// The estimator's weights inside a bundle.
pub const ESTIMATOR_FILE: &str = "estimator.safetensors";
/// The refiner's weights inside a bundle.
pub const REFINER_FILE: &str = "refiner.safetensors";
/// The model card format this build writes and reads.
pub const MODEL_CARD_FORMAT: u32 = 1;
/// Optional: the objects' model points (one `[P, 3]` f32 tensor in metres per object, named
/// `obj_NNNNNN`), for overlays and 3D boxes at prediction time.
pub const POINTS_FILE: &str = "points.safetensors";
/// Model points kept per object in [`POINTS_FILE`].
pub const POINTS_PER_OBJECT: usize = 2000;

/// The name fragment of the correlation (MMCL) variables, which DenseFusion's checkpoints lack.
pub const MMCL_NAME_FRAGMENT: &str = "mmcl";
/// The leading key segment `torch.nn.DataParallel` adds when a whole model is wrapped.
pub const DATA_PARALLEL_PREFIX: &str = "module.";
/// At most this many names are listed in a missing/unexpected/shape error.
const MAX_LISTED_NAMES: usize = 8;

/// YCB-Video classes, 1-based id = position + 1 (`reference_spec.md` §12.1, classes.txt).
pub use cfpose_data::dataset::ycbv::YCBV_CLASSES as YCBV_CLASS_NAMES;
/// Symmetric YCB-Video classes, 0-based class indices (§12.1).
pub const YCBV_SYMMETRIC: [usize; 5] = [12, 15, 18, 19, 20];
/// Names of LineMOD objects 1..=15 (index = id − 1; standard LineMOD numbering, §12.1).
pub use cfpose_data::dataset::linemod::LINEMOD_NAMES;
/// LineMOD object ids in network order (DenseFusion's `objlist`, §12.1).
pub use cfpose_data::dataset::linemod::LINEMOD_OBJ_IDS as LM_OBJ_IDS;
/// Symmetric LineMOD objects, 0-based network indices: eggbox (10) and glue (11) (§12.1).
pub const LM_SYMMETRIC: [usize; 2] = [7, 8];
/// LineMOD model diameters in millimetres, network order (models_info.yml, §13.3).
pub const LM_DIAMETERS_MM: [f64; 13] = [
    102.098_656_63,
    247.506_242_33,
    172.492_248_65,
    201.403_585_97,
    154.545_518_08,
    261.471_781_02,
    108.999_201_02,
    164.627_588_48,
    175.889_334_22,
    145.542_874_71,
    278.078_117_33,
    282.601_293_99,
    212.358_251_48,
];

// ---------------------------------------------------------------------------------------------
// The model card.

/// One object class of a model: its dataset id and what the loss and the metrics need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectEntry {
    /// The dataset's own object id (YCB class id, LineMOD / BOP object id).
    pub obj_id: u32,
    /// A human-readable name (`"024_bowl"`, `"ape"`).
    pub name: String,
    /// Whether the loss and evaluation use ADD-S for it.
    pub symmetric: bool,
    /// Model diameter in metres, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter_m: Option<f64>,
}

impl ObjectEntry {
    /// The table of the built-in objects (`cfpose_data::objects`, ids 1..=9), symmetric where
    /// they have a symmetry.
    pub fn builtin() -> Vec<Self> {
        cfpose_data::objects::builtin_objects()
            .into_iter()
            .map(|o| Self {
                obj_id: o.obj_id,
                name: o.name.to_string(),
                symmetric: !(o.symmetries.discrete.is_empty()
                    && o.symmetries.continuous.is_empty()),
                diameter_m: Some(cfpose_data::synth::model_diameter(&o.mesh.vertices_m)),
            })
            .collect()
    }

    /// The entry of a dataset's object (its id, name, ADD-S flag and diameter).
    pub fn from_info(info: &cfpose_data::ObjectInfo) -> Self {
        Self {
            obj_id: info.obj_id,
            name: info.name.clone(),
            symmetric: info.symmetric,
            diameter_m: Some(info.diameter_m),
        }
    }
}

/// What `model.toml` holds: everything needed to rebuild the networks of a bundle and to map
/// their class indices to dataset objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// [`MODEL_CARD_FORMAT`] when written by this build.
    pub format_version: u32,
    /// Where the weights came from (`"imported from DenseFusion: pose_model.pth"`, a run name).
    pub source: String,
    /// Whether the bundle holds [`REFINER_FILE`]; [`Bundle::save`] sets it.
    pub has_refiner: bool,
    /// The architecture; fixes every tensor shape.
    pub config: ModelConfig,
    /// The object classes; the network class index is the position in this list.
    pub objects: Vec<ObjectEntry>,
}

impl ModelCard {
    /// A card of the current format (no refiner yet), checked with [`ModelCard::validate`].
    pub fn new(config: ModelConfig, objects: Vec<ObjectEntry>, source: String) -> Result<Self> {
        let card = Self {
            format_version: MODEL_CARD_FORMAT,
            source,
            has_refiner: false,
            config,
            objects,
        };
        card.validate()?;
        Ok(card)
    }

    /// Checks the format version, the config ([`ModelConfig::validate`]) and that the object
    /// table has `num_objects` entries with distinct ids and positive diameters.
    pub fn validate(&self) -> Result<()> {
        self.problem().map_or(Ok(()), |p| Err(NetError::Config(p)))
    }

    /// The first problem of the card, naming its field.
    fn problem(&self) -> Option<String> {
        if self.format_version != MODEL_CARD_FORMAT {
            return Some(format!(
                "format_version: {} is not supported (this build reads {MODEL_CARD_FORMAT})",
                self.format_version
            ));
        }
        if let Err(e) = self.config.validate() {
            return Some(format!("config: {}", strip_config_prefix(&e)));
        }
        let n = self.config.num_objects;
        if usize::try_from(n).ok() != Some(self.objects.len()) {
            return Some(format!(
                "objects: {} entries, but config.num_objects is {n}",
                self.objects.len()
            ));
        }
        let mut seen = HashMap::new();
        for (i, o) in self.objects.iter().enumerate() {
            if let Some(j) = seen.insert(o.obj_id, i) {
                return Some(format!(
                    "objects[{i}].obj_id: {} is also the id of objects[{j}]",
                    o.obj_id
                ));
            }
            if let Some(d) = o.diameter_m
                && !(d.is_finite() && d > 0.0)
            {
                return Some(format!(
                    "objects[{i}].diameter_m: must be positive metres, got {d}"
                ));
            }
        }
        None
    }

    /// The network class index of a dataset object id.
    pub fn class_index(&self, obj_id: u32) -> Option<usize> {
        self.objects.iter().position(|o| o.obj_id == obj_id)
    }

    /// The class indices of the symmetric objects, ascending.
    pub fn symmetric_classes(&self) -> Vec<usize> {
        self.objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.symmetric)
            .map(|(i, _)| i)
            .collect()
    }

    /// Parses and validates a card from TOML text; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let err = |reason: String| NetError::ModelCard {
            path: path.to_path_buf(),
            reason,
        };
        // Syntax first: then a later error's position is inside well-formed tables.
        if let Err(e) = text.parse::<toml::Table>() {
            return Err(err(describe_toml_error(text, &e, false)));
        }
        let card: Self =
            toml::from_str(text).map_err(|e| err(describe_toml_error(text, &e, true)))?;
        match card.problem() {
            Some(p) => Err(err(p)),
            None => Ok(card),
        }
    }

    /// The card as TOML text (validated first).
    pub fn to_toml(&self) -> Result<String> {
        self.validate()?;
        toml::to_string(self).map_err(|e| NetError::Config(format!("model card to TOML: {e}")))
    }

    /// Reads `dir/model.toml`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(MODEL_CARD_FILE);
        let text = fs::read_to_string(&path).map_err(|source| NetError::CheckpointIo {
            path: path.clone(),
            source,
        })?;
        Self::from_toml(&text, &path)
    }

    /// Writes `dir/model.toml` atomically (the folder must exist).
    pub fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MODEL_CARD_FILE);
        let text = self.to_toml().map_err(|e| NetError::ModelCard {
            path: path.clone(),
            reason: strip_config_prefix(&e),
        })?;
        write_atomic(&path, |tmp| {
            fs::write(tmp, &text).map_err(|source| NetError::CheckpointIo {
                path: path.clone(),
                source,
            })
        })
    }
}

/// The message of a [`NetError::Config`] without its `model config: ` prefix.
fn strip_config_prefix(e: &NetError) -> String {
    match e {
        NetError::Config(m) => m.clone(),
        other => other.to_string(),
    }
}

/// A one-line reason for a TOML error: the line number and the parser's message, and for an
/// error in well-formed TOML (`with_field`) the dotted field at the error's position, from the
/// key on that line and the table headers above it (for a missing field, the table).
pub(crate) fn describe_toml_error(text: &str, e: &toml::de::Error, with_field: bool) -> String {
    let msg = e.message().trim().replace('\n', " ");
    let Some(span) = e.span() else {
        return msg;
    };
    let before = text.get(..span.start).unwrap_or(text);
    let line_idx = before.matches('\n').count();
    let line_no = line_idx + 1;
    if !with_field {
        return format!("line {line_no}: {msg}");
    }
    let table_only = msg.starts_with("missing field");
    let mut table = String::new();
    let mut array_len: HashMap<String, usize> = HashMap::new();
    let mut key = None;
    for (i, line) in text.lines().enumerate().take(line_idx + 1) {
        let t = line.trim();
        if let Some(name) = t.strip_prefix("[[") {
            let name = name.split("]]").next().unwrap_or("").trim().to_string();
            let n = array_len.entry(name.clone()).or_default();
            table = format!("{name}[{n}]");
            *n += 1;
        } else if let Some(name) = t.strip_prefix('[') {
            table = name.split(']').next().unwrap_or("").trim().to_string();
        } else if i == line_idx
            && !table_only
            && let Some((k, _)) = t.split_once('=')
        {
            key = Some(k.trim().trim_matches('"').to_string());
        }
    }
    let field = match (table.is_empty(), key) {
        (true, None) => String::new(),
        (true, Some(k)) => k,
        (false, None) => table,
        (false, Some(k)) => format!("{table}.{k}"),
    };
    if field.is_empty() && table_only {
        format!("top level: {msg}")
    } else if field.is_empty() {
        format!("line {line_no}: {msg}")
    } else {
        format!("field `{field}` (line {line_no}): {msg}")
    }
}

// ---------------------------------------------------------------------------------------------
// Weight files.

/// Writes every variable of `vs` (all of them, trainable or not) to a safetensors file at
/// `path`, atomically, in the variables' dtypes.
pub fn save_varstore(path: &Path, vs: &VarStore) -> Result<()> {
    let mut named: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .map(|(name, t)| (name, t.detach().to_device(Device::Cpu).contiguous()))
        .collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    write_atomic(path, |tmp| {
        Tensor::write_safetensors(&named, tmp).map_err(|e| NetError::Checkpoint {
            path: path.to_path_buf(),
            reason: format!("writing safetensors: {e}"),
        })
    })
}

/// Reads every tensor of a safetensors file (on the CPU, with the stored dtypes). A missing,
/// truncated or corrupt file is an error naming it.
pub fn read_safetensors(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    // A separate open gives an I/O error its own variant (tch folds it into its message).
    fs::File::open(path).map_err(|source| NetError::CheckpointIo {
        path: path.to_path_buf(),
        source,
    })?;
    let tensors = Tensor::read_safetensors(path).map_err(|e| NetError::Checkpoint {
        path: path.to_path_buf(),
        reason: format!("not a readable safetensors file ({e})"),
    })?;
    Ok(tensors.into_iter().collect())
}

/// Loads a safetensors file written by [`save_varstore`] into `vs`, strictly: every variable
/// must be in the file with its shape and the file may hold no other tensor. The check runs
/// before anything is copied, so on error `vs` is unchanged. Dtypes are converted to the
/// variables'.
pub fn load_varstore(path: &Path, vs: &mut VarStore) -> Result<()> {
    let tensors = read_safetensors(path)?;
    check_tensors(vs, &tensors, path, &[])?;
    load_into(vs, &tensors, path, &LoadRules::default())?;
    Ok(())
}

/// Checks `tensors` against the variables of `vs` by name and shape without copying anything.
/// Variables whose names contain a fragment of `allow_missing` may be absent; their names are
/// returned (sorted). Errors name `path` and list every shape mismatch (tensor, model shape,
/// file shape), missing and unexpected name, up to a few of each.
pub fn check_tensors(
    vs: &VarStore,
    tensors: &BTreeMap<String, Tensor>,
    path: &Path,
    allow_missing: &[&str],
) -> Result<Vec<String>> {
    let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    let mut shapes = Vec::new();
    let mut missing = Vec::new();
    let mut allowed = Vec::new();
    for (name, var) in &vars {
        match tensors.get(name) {
            Some(t) if t.size() != var.size() => shapes.push(format!(
                "tensor {name}: the model expects shape {:?}, the file has {:?}",
                var.size(),
                t.size()
            )),
            Some(_) => {}
            None if allow_missing.iter().any(|f| name.contains(f)) => allowed.push(name.clone()),
            None => missing.push(name.as_str()),
        }
    }
    let unexpected: Vec<&str> = tensors
        .keys()
        .filter(|k| !vars.contains_key(*k))
        .map(String::as_str)
        .collect();
    if shapes.is_empty() && missing.is_empty() && unexpected.is_empty() {
        return Ok(allowed);
    }
    let mut parts = Vec::new();
    if !shapes.is_empty() {
        parts.push(format!(
            "{} (another preset, fusion or number of objects?)",
            list(&shapes, "; ")
        ));
    }
    if !missing.is_empty() {
        parts.push(format!(
            "{} tensor(s) of the model missing from the file: {}",
            missing.len(),
            list(&missing, ", ")
        ));
    }
    if !unexpected.is_empty() {
        parts.push(format!(
            "{} tensor(s) in the file with no variable in the model: {}",
            unexpected.len(),
            list(&unexpected, ", ")
        ));
    }
    Err(NetError::Checkpoint {
        path: path.to_path_buf(),
        reason: parts.join("; "),
    })
}

/// Up to [`MAX_LISTED_NAMES`] items joined by `sep`, then how many more.
fn list<S: AsRef<str>>(items: &[S], sep: &str) -> String {
    let mut s = items
        .iter()
        .take(MAX_LISTED_NAMES)
        .map(AsRef::as_ref)
        .collect::<Vec<_>>()
        .join(sep);
    if items.len() > MAX_LISTED_NAMES {
        s += &format!(" and {} more", items.len() - MAX_LISTED_NAMES);
    }
    s
}

/// Distinguishes temporary files of concurrent writers in one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `path` by calling `write` on a temporary path in the same folder, syncing it and
/// renaming it over `path`. On any failure the temporary file is removed and `path` keeps its
/// old content (or stays absent). Errors name `path`, not the temporary file (`write`'s own
/// errors should too).
pub(crate) fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let io_err = |path: &Path, source| NetError::CheckpointIo {
        path: path.to_path_buf(),
        source,
    };
    let name = path.file_name().ok_or_else(|| {
        io_err(
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"),
        )
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    // Creating it first reports a missing or unwritable folder under the target's name.
    fs::File::create(&tmp).map_err(|e| io_err(path, e))?;
    let result = write(&tmp)
        .and_then(|()| {
            fs::File::open(&tmp)
                .and_then(|f| f.sync_all())
                .map_err(|e| io_err(path, e))
        })
        .and_then(|()| fs::rename(&tmp, path).map_err(|e| io_err(path, e)));
    if result.is_err() {
        // Best effort: the first error is the one to report.
        let _ = fs::remove_file(&tmp);
        return result;
    }
    // Make the rename durable; not every filesystem lets a folder be synced.
    if let Ok(d) = fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Bundles.

/// A network and the `VarStore` holding its variables.
#[derive(Debug)]
pub struct Network<M> {
    /// The variables, under the DenseFusion key names.
    pub vs: VarStore,
    /// The network built on `vs.root()`.
    pub net: M,
}

impl Network<PoseNet> {
    /// A freshly initialised estimator (from tch's global generator) on `device`.
    pub fn estimator(cfg: &ModelConfig, device: Device) -> Result<Self> {
        let vs = VarStore::new(device);
        let net = PoseNet::new(&vs.root(), cfg)?;
        Ok(Self { vs, net })
    }
}

impl Network<PoseRefineNet> {
    /// A freshly initialised refiner (from tch's global generator) on `device`.
    pub fn refiner(cfg: &ModelConfig, device: Device) -> Result<Self> {
        let vs = VarStore::new(device);
        let net = PoseRefineNet::new(&vs.root(), cfg)?;
        Ok(Self { vs, net })
    }
}

/// A model card with its networks: what a weights folder holds, in memory.
#[derive(Debug)]
pub struct Bundle {
    /// The card; `card.config` built both networks.
    pub card: ModelCard,
    /// The estimator.
    pub estimator: Network<PoseNet>,
    /// The refiner, if the model has one.
    pub refiner: Option<Network<PoseRefineNet>>,
}

impl Bundle {
    /// Freshly initialised estimator and refiner for `card` on `device`.
    pub fn new(card: ModelCard, device: Device) -> Result<Self> {
        card.validate()?;
        let estimator = Network::estimator(&card.config, device)?;
        let refiner = Some(Network::refiner(&card.config, device)?);
        Ok(Self {
            card,
            estimator,
            refiner,
        })
    }

    /// Reads `dir/model.toml`, builds the networks it describes on `device` and loads their
    /// weights strictly ([`load_varstore`]); the refiner only when the card has one.
    pub fn load(dir: &Path, device: Device) -> Result<Self> {
        let card = ModelCard::read(dir)?;
        let mut estimator = Network::estimator(&card.config, device)?;
        load_varstore(&dir.join(ESTIMATOR_FILE), &mut estimator.vs)?;
        let refiner = if card.has_refiner {
            let mut r = Network::refiner(&card.config, device)?;
            load_varstore(&dir.join(REFINER_FILE), &mut r.vs)?;
            Some(r)
        } else {
            None
        };
        Ok(Self {
            card,
            estimator,
            refiner,
        })
    }

    /// Writes the bundle to `dir` (created if needed): the weights first, then `model.toml`
    /// with `has_refiner` set from `self.refiner`, each file atomically. Without a refiner an
    /// existing `refiner.safetensors` is left alone but no longer referenced.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let mut card = self.card.clone();
        card.has_refiner = self.refiner.is_some();
        card.validate()?;
        fs::create_dir_all(dir).map_err(|source| NetError::CheckpointIo {
            path: dir.to_path_buf(),
            source,
        })?;
        save_varstore(&dir.join(ESTIMATOR_FILE), &self.estimator.vs)?;
        if let Some(r) = &self.refiner {
            save_varstore(&dir.join(REFINER_FILE), &r.vs)?;
        }
        card.write(dir)
    }
}

/// Writes the objects' model points to `dir/`[`POINTS_FILE`] (atomically), at most
/// [`POINTS_PER_OBJECT`] per object, evenly spread over each list.
pub fn save_object_points(dir: &Path, points: &BTreeMap<u32, Vec<[f64; 3]>>) -> Result<()> {
    let tensors: Vec<(String, Tensor)> = points
        .iter()
        .filter(|(_, p)| !p.is_empty())
        .map(|(id, p)| {
            let step = p.len().div_ceil(POINTS_PER_OBJECT).max(1);
            let flat: Vec<f32> = p
                .iter()
                .step_by(step)
                .flatten()
                .map(|&c| c as f32)
                .collect();
            let n = (flat.len() / 3) as i64;
            (
                format!("obj_{id:06}"),
                Tensor::from_slice(&flat).view([n, 3]),
            )
        })
        .collect();
    let named: Vec<(&str, &Tensor)> = tensors.iter().map(|(k, t)| (k.as_str(), t)).collect();
    fs::create_dir_all(dir).map_err(|source| NetError::CheckpointIo {
        path: dir.to_path_buf(),
        source,
    })?;
    let path = dir.join(POINTS_FILE);
    let tmp = dir.join(format!("{POINTS_FILE}.tmp"));
    Tensor::write_safetensors(&named, &tmp).map_err(NetError::Torch)?;
    fs::rename(&tmp, &path).map_err(|source| NetError::CheckpointIo { path, source })
}

/// Reads `dir/`[`POINTS_FILE`]: `None` when the folder has none (imported weights).
pub fn load_object_points(dir: &Path) -> Result<Option<BTreeMap<u32, Vec<[f64; 3]>>>> {
    let path = dir.join(POINTS_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let mut out = BTreeMap::new();
    for (name, t) in read_safetensors(&path)? {
        let bad = |reason: String| NetError::Checkpoint {
            path: path.clone(),
            reason: format!("{name}: {reason}"),
        };
        let id: u32 = name
            .strip_prefix("obj_")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("expected a tensor named obj_NNNNNN".into()))?;
        if t.dim() != 2 || t.size()[1] != 3 {
            return Err(bad(format!("shape {:?}, expected [P, 3]", t.size())));
        }
        let flat: Vec<f32> = Vec::try_from(t.to_kind(Kind::Float).contiguous().view([-1]))?;
        if flat.iter().any(|v| !v.is_finite()) {
            return Err(bad("holds non-finite coordinates".into()));
        }
        out.insert(
            id,
            flat.chunks_exact(3)
                .map(|c| [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])])
                .collect(),
        );
    }
    Ok(Some(out))
}

// ---------------------------------------------------------------------------------------------
// DenseFusion import.

/// Decimals of [`LM_DIAMETERS_MM`] in the spec.
const LM_DIAMETER_DECIMALS_MM: i32 = 8;
/// Millimetres in a metre.
const MM_PER_M: f64 = 1000.0;

/// A spec diameter in metres, rounded to the spec's decimals so that `model.toml` shows the
/// spec's digits (`0.10209865663`, not `0.10209865662999999`).
fn spec_mm_to_m(d_mm: f64) -> f64 {
    let scale = 10f64.powi(LM_DIAMETER_DECIMALS_MM);
    (d_mm * scale).round() / (scale * MM_PER_M)
}

/// The built-in object table of a paper preset: the 21 YCB-Video classes (`paper-ycbv`) or the
/// 13 LineMOD objects (`paper-lm`, with diameters).
pub fn paper_objects(preset: &str) -> Result<Vec<ObjectEntry>> {
    let cfg = ModelConfig::preset(preset)?;
    if cfg == ModelConfig::paper_ycbv() {
        Ok(YCBV_CLASS_NAMES
            .iter()
            .zip(1..)
            .enumerate()
            .map(|(i, (name, obj_id))| ObjectEntry {
                obj_id,
                name: (*name).to_string(),
                symmetric: YCBV_SYMMETRIC.contains(&i),
                diameter_m: None,
            })
            .collect())
    } else if cfg == ModelConfig::paper_lm() {
        Ok(LM_OBJ_IDS
            .iter()
            .zip(LM_DIAMETERS_MM)
            .enumerate()
            .map(|(i, (&obj_id, d_mm))| ObjectEntry {
                obj_id,
                name: LINEMOD_NAMES[obj_id as usize - 1].to_string(),
                symmetric: LM_SYMMETRIC.contains(&i),
                diameter_m: Some(spec_mm_to_m(d_mm)),
            })
            .collect())
    } else {
        Err(NetError::Config(format!(
            "preset {preset:?} has no built-in object table (paper-ycbv and paper-lm do)"
        )))
    }
}

/// The card of a paper preset with another fusion variant and its built-in object table.
pub fn paper_card(preset: &str, fusion: Fusion, source: String) -> Result<ModelCard> {
    let config = ModelConfig::preset(preset)?.with_fusion(fusion);
    ModelCard::new(config, paper_objects(preset)?, source)
}

/// What the import of one PyTorch checkpoint did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetImport {
    /// The `.pth` file.
    pub path: PathBuf,
    /// Tensors in the file.
    pub tensors: usize,
    /// Elements of those tensors.
    pub file_elements: i64,
    /// Whether a leading `module.` (a DataParallel-wrapped model) was stripped from every key.
    pub stripped_data_parallel_prefix: bool,
    /// Trainable parameters of the network (the file's plus those kept at init).
    pub parameters: i64,
    /// Variables the file lacks that keep their fresh values (the MMCL ones, λ = 0).
    pub kept_at_init: Vec<String>,
}

/// What [`import_densefusion`] did, per network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportReport {
    /// The estimator's import.
    pub estimator: NetImport,
    /// The refiner's, when one was given.
    pub refiner: Option<NetImport>,
}

/// Builds the networks of `card` on the CPU and fills them from DenseFusion's PyTorch
/// checkpoints (legacy or zip `torch.save` files, key names of `reference_spec.md` §17; a
/// leading `module.` on every key is stripped). Every network variable must be in the file
/// with its shape, except those whose names contain `mmcl` when `card.config.fusion` is a
/// correlation variant: they keep their fresh initialisation, whose λ = 0 makes each MMCL block
/// the identity, so the imported model computes exactly what DenseFusion computes. A tensor of
/// the file with no variable is an error too. `card.has_refiner` is set from `refiner_pth`.
pub fn import_densefusion(
    estimator_pth: &Path,
    refiner_pth: Option<&Path>,
    mut card: ModelCard,
) -> Result<(Bundle, ImportReport)> {
    card.validate()?;
    let allow_mmcl = card.config.fusion != Fusion::DenseFusion;
    let mut estimator = Network::estimator(&card.config, Device::Cpu)?;
    let est_report = import_pth(estimator_pth, &mut estimator.vs, allow_mmcl)?;
    let (refiner, ref_report) = match refiner_pth {
        Some(p) => {
            let mut r = Network::refiner(&card.config, Device::Cpu)?;
            let report = import_pth(p, &mut r.vs, allow_mmcl)?;
            (Some(r), Some(report))
        }
        None => (None, None),
    };
    card.has_refiner = refiner.is_some();
    Ok((
        Bundle {
            card,
            estimator,
            refiner,
        },
        ImportReport {
            estimator: est_report,
            refiner: ref_report,
        },
    ))
}

/// Reads one `.pth`, strips a DataParallel prefix, checks it against `vs` and copies it in.
fn import_pth(path: &Path, vs: &mut VarStore, allow_mmcl: bool) -> Result<NetImport> {
    let raw = crate::pth::load_state_dict(path)?;
    let model_has_prefix = vs
        .variables()
        .keys()
        .any(|k| k.starts_with(DATA_PARALLEL_PREFIX));
    let (tensors, stripped) = strip_data_parallel_prefix(raw, model_has_prefix);
    let allow: &[&str] = if allow_mmcl {
        &[MMCL_NAME_FRAGMENT]
    } else {
        &[]
    };
    let kept_at_init = check_tensors(vs, &tensors, path, allow)?;
    // check_tensors has already refused any other missing name.
    let rules = LoadRules {
        allow_missing: &[MMCL_NAME_FRAGMENT],
        ignore_unexpected: false,
    };
    load_into(vs, &tensors, path, &rules)?;
    debug_assert!(
        kept_at_init
            .iter()
            .filter(|n| n.contains("lambda"))
            .all(|n| vs
                .variables()
                .get(n)
                .is_some_and(|t| { t.abs().max().to_kind(Kind::Double).double_value(&[]) == 0.0 })),
        "fresh MMCL lambdas must be 0 so the import equals DenseFusion"
    );
    Ok(NetImport {
        path: path.to_path_buf(),
        tensors: tensors.len(),
        file_elements: tensors.values().map(|t| t.numel() as i64).sum(),
        stripped_data_parallel_prefix: stripped,
        parameters: count_parameters(vs),
        kept_at_init,
    })
}

/// Removes a leading `module.` from every key when all keys have one and the model's own
/// names do not start with it (a model wrapped whole in `DataParallel`). The inner
/// `cnn.model.module.` segment of DenseFusion's keys is part of the names and stays.
fn strip_data_parallel_prefix(
    tensors: BTreeMap<String, Tensor>,
    model_has_prefix: bool,
) -> (BTreeMap<String, Tensor>, bool) {
    let all_prefixed =
        !tensors.is_empty() && tensors.keys().all(|k| k.starts_with(DATA_PARALLEL_PREFIX));
    if model_has_prefix || !all_prefixed {
        return (tensors, false);
    }
    let stripped = tensors
        .into_iter()
        .map(|(k, v)| (k[DATA_PARALLEL_PREFIX.len()..].to_string(), v))
        .collect();
    (stripped, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_tables_follow_the_spec() {
        let y = paper_objects("paper-ycbv").unwrap();
        assert_eq!(y.len(), 21);
        assert_eq!(
            (y[0].obj_id, y[0].name.as_str()),
            (1, "002_master_chef_can")
        );
        assert_eq!((y[20].obj_id, y[20].name.as_str()), (21, "061_foam_brick"));
        let sym: Vec<&str> = y
            .iter()
            .filter(|o| o.symmetric)
            .map(|o| o.name.as_str())
            .collect();
        assert_eq!(
            sym,
            [
                "024_bowl",
                "036_wood_block",
                "051_large_clamp",
                "052_extra_large_clamp",
                "061_foam_brick"
            ]
        );
        let l = paper_objects("paper-lm").unwrap();
        assert_eq!(l.len(), 13);
        let ids: Vec<u32> = l.iter().map(|o| o.obj_id).collect();
        assert_eq!(ids, [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]);
        let sym: Vec<(u32, &str)> = l
            .iter()
            .filter(|o| o.symmetric)
            .map(|o| (o.obj_id, o.name.as_str()))
            .collect();
        assert_eq!(sym, [(10, "eggbox"), (11, "glue")]);
        assert_eq!(l[0].diameter_m, Some(0.102_098_656_63));
        assert!(l[12].diameter_m.unwrap() > 0.2);
        assert!(paper_objects("small").is_err());
        let card = paper_card("paper-lm", Fusion::V2, "t".into()).unwrap();
        assert_eq!(card.symmetric_classes(), [7, 8]);
        assert_eq!(card.class_index(15), Some(12));
        assert_eq!(card.class_index(3), None);
    }

    #[test]
    fn data_parallel_prefix_is_stripped_only_when_every_key_has_it() {
        let t = || Tensor::zeros([1], (Kind::Float, Device::Cpu));
        let m: BTreeMap<String, Tensor> = [
            ("module.cnn.model.module.x".to_string(), t()),
            ("module.feat.y".to_string(), t()),
        ]
        .into_iter()
        .collect();
        let (s, yes) = strip_data_parallel_prefix(m, false);
        assert!(yes);
        assert_eq!(
            s.keys().collect::<Vec<_>>(),
            ["cnn.model.module.x", "feat.y"]
        );
        let (s, yes) = strip_data_parallel_prefix(s, false);
        assert!(!yes, "the inner module. segment stays");
        assert!(s.contains_key("cnn.model.module.x"));
        let m: BTreeMap<String, Tensor> = [("module.a".to_string(), t())].into_iter().collect();
        assert!(!strip_data_parallel_prefix(m, true).1);
    }

    #[test]
    fn toml_errors_name_the_field_and_line() {
        let text = "a = 1\n[config]\nnum_points = \"x\"\n[[objects]]\nobj_id = 1\n[[objects]]\n\
                    obj_id = -3\n";
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Obj {
            obj_id: u32,
        }
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Cfg {
            num_points: String,
        }
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Doc {
            a: i64,
            config: Cfg,
            objects: Vec<Obj>,
        }
        let e = toml::from_str::<Doc>(text).unwrap_err();
        let r = describe_toml_error(text, &e, true);
        assert!(r.contains("field `objects[1].obj_id` (line 7)"), "{r}");
        let text = "a = 1\n[config]\nnum_points = 5\nobjects = []\n";
        let e = toml::from_str::<Doc>(text).unwrap_err();
        let r = describe_toml_error(text, &e, true);
        assert!(
            r.contains("config.num_points") && r.contains("line 3"),
            "{r}"
        );
    }

    #[test]
    fn atomic_write_keeps_the_old_file_when_the_writer_fails() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.bin");
        fs::write(&path, b"old").unwrap();
        let e = write_atomic(&path, |tmp| {
            fs::write(tmp, b"half").unwrap();
            Err(NetError::Config("simulated failure".into()))
        })
        .unwrap_err();
        assert!(e.to_string().contains("simulated"), "{e}");
        assert_eq!(fs::read(&path).unwrap(), b"old");
        assert_eq!(
            fs::read_dir(dir.path()).unwrap().count(),
            1,
            "temp file left"
        );
        write_atomic(&path, |tmp| {
            fs::write(tmp, b"new").map_err(|source| NetError::CheckpointIo {
                path: tmp.to_path_buf(),
                source,
            })
        })
        .unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
