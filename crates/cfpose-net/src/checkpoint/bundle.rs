//! Bundles: a model card with its networks, as a weights folder holds them, and the objects'
//! model points saved beside them.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use tch::{Device, Kind, Tensor, nn::VarStore};

use super::tensors::{load_varstore, read_safetensors, save_varstore, write_safetensors};
use super::{
    ESTIMATOR_FILE, ModelCard, POINT_COLOURS_FILE, POINTS_FILE, POINTS_PER_OBJECT, REFINER_FILE,
};
use crate::model::{ModelConfig, PoseNet, PoseRefineNet};
use crate::{NetError, Result};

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
        self.write(dir, true)
    }

    /// Like [`Self::save`], but leaves the refiner out even when the bundle holds one: the
    /// weights a user gets from a run whose refiner has not trained yet (its random weights
    /// would undo the estimator's poses; measured on a grasp row, 47.5 % success without
    /// them, 2.5 % with two iterations of them).
    pub fn save_estimator_only(&self, dir: &Path) -> Result<()> {
        self.write(dir, false)
    }

    fn write(&self, dir: &Path, with_refiner: bool) -> Result<()> {
        let mut card = self.card.clone();
        card.has_refiner = with_refiner && self.refiner.is_some();
        card.validate()?;
        fs::create_dir_all(dir).map_err(|source| NetError::CheckpointIo {
            path: dir.to_path_buf(),
            source,
        })?;
        save_varstore(&dir.join(ESTIMATOR_FILE), &self.estimator.vs)?;
        if let Some(r) = self.refiner.as_ref().filter(|_| card.has_refiner) {
            save_varstore(&dir.join(REFINER_FILE), &r.vs)?;
        }
        card.write(dir)
    }
}

/// Writes the objects' model points to `dir/`[`POINTS_FILE`] (atomically), at most
/// [`POINTS_PER_OBJECT`] per object, evenly spread over each list.
pub fn save_object_points(dir: &Path, points: &BTreeMap<u32, Vec<[f64; 3]>>) -> Result<()> {
    save_per_object(dir, POINTS_FILE, points, |p| {
        let flat: Vec<f32> = p.iter().flatten().map(|&c| c as f32).collect();
        Tensor::from_slice(&flat)
    })
}

/// Writes the colours of the objects' model points to `dir/`[`POINT_COLOURS_FILE`]
/// (atomically), thinned as [`save_object_points`] thins the points, so the two files stay
/// in step; objects without colours are left out.
pub fn save_object_colours(dir: &Path, colours: &BTreeMap<u32, Vec<[u8; 3]>>) -> Result<()> {
    save_per_object(dir, POINT_COLOURS_FILE, colours, |c| {
        let flat: Vec<u8> = c.iter().flatten().copied().collect();
        Tensor::from_slice(&flat)
    })
}

/// Writes one `[P, 3]` tensor per object (`obj_NNNNNN`) to `dir/file`, each list thinned to at
/// most [`POINTS_PER_OBJECT`] entries evenly spread over it; `flat` makes the flat tensor of
/// the thinned entries.
fn save_per_object<T: Clone>(
    dir: &Path,
    file: &str,
    lists: &BTreeMap<u32, Vec<T>>,
    flat: impl Fn(&[T]) -> Tensor,
) -> Result<()> {
    let tensors: Vec<(String, Tensor)> = lists
        .iter()
        .filter(|(_, l)| !l.is_empty())
        .map(|(id, l)| {
            let step = l.len().div_ceil(POINTS_PER_OBJECT).max(1);
            let kept: Vec<T> = l.iter().step_by(step).cloned().collect();
            (
                format!("obj_{id:06}"),
                flat(&kept).view([kept.len() as i64, 3]),
            )
        })
        .collect();
    fs::create_dir_all(dir).map_err(|source| NetError::CheckpointIo {
        path: dir.to_path_buf(),
        source,
    })?;
    write_safetensors(&dir.join(file), &tensors)
}

/// The objects' surface samples as training keeps them: drawn from each object's full mesh
/// (`mesh_path`, with its texture or vertex colours) when the dataset has one, else from its
/// evaluation model, [`POINTS_PER_OBJECT`] per object, seeded by the object id.
pub fn object_surface_samples(
    objects: &BTreeMap<u32, cfpose_data::ObjectInfo>,
) -> Result<BTreeMap<u32, cfpose_data::mesh::SurfaceSamples>> {
    let mut out = BTreeMap::new();
    for (id, info) in objects {
        let path = info
            .mesh_path
            .as_ref()
            .filter(|p| p.is_file())
            .unwrap_or(&info.eval_model_path);
        let mesh = cfpose_data::mesh::load_mesh(path, info.eval_model_unit)?;
        let texture = mesh
            .texture_path
            .as_ref()
            .filter(|t| t.is_file())
            .and_then(|t| match cfpose_data::imageio::read_rgb(t, None) {
                Ok(img) => Some(img),
                Err(e) => {
                    tracing::warn!(
                        "{}: texture unusable ({e}); its surface samples take the vertex \
                         colours, if any",
                        path.display()
                    );
                    None
                }
            });
        out.insert(
            *id,
            mesh.surface_samples(POINTS_PER_OBJECT, u64::from(*id), texture.as_ref()),
        );
    }
    Ok(out)
}

/// Writes [`POINTS_FILE`] and, for the objects that have colours, [`POINT_COLOURS_FILE`]
/// (removing a stale one when none has).
pub fn save_object_samples(
    dir: &Path,
    samples: &BTreeMap<u32, cfpose_data::mesh::SurfaceSamples>,
) -> Result<()> {
    let points = samples
        .iter()
        .map(|(id, s)| (*id, s.points.clone()))
        .collect();
    save_object_points(dir, &points)?;
    let colours: BTreeMap<u32, Vec<[u8; 3]>> = samples
        .iter()
        .filter_map(|(id, s)| Some((*id, s.colours.clone()?)))
        .collect();
    if colours.is_empty() {
        let stale = dir.join(POINT_COLOURS_FILE);
        if stale.is_file() {
            fs::remove_file(&stale).map_err(|source| NetError::CheckpointIo {
                path: stale,
                source,
            })?;
        }
        return Ok(());
    }
    save_object_colours(dir, &colours)
}

/// The tensors of a per-object file ([`POINTS_FILE`], [`POINT_COLOURS_FILE`]) with the object
/// id of each name (`obj_NNNNNN`); a name of another form is an error.
fn read_object_tensors(path: &Path) -> Result<Vec<(u32, String, Tensor)>> {
    read_safetensors(path)?
        .into_iter()
        .map(|(name, t)| {
            let id = name
                .strip_prefix("obj_")
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| {
                    object_error(path, &name, "expected a tensor named obj_NNNNNN".into())
                })?;
            Ok((id, name, t))
        })
        .collect()
}

/// The error of tensor `name` in the per-object file `path`.
fn object_error(path: &Path, name: &str, reason: String) -> NetError {
    NetError::Checkpoint {
        path: path.to_path_buf(),
        reason: format!("{name}: {reason}"),
    }
}

/// Reads `dir/`[`POINT_COLOURS_FILE`]: `None` when the folder has none. Each object's
/// colours must match its points in `points` one for one.
pub fn load_object_colours(
    dir: &Path,
    points: &BTreeMap<u32, Vec<[f64; 3]>>,
) -> Result<Option<BTreeMap<u32, Vec<[u8; 3]>>>> {
    let path = dir.join(POINT_COLOURS_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let mut out = BTreeMap::new();
    for (id, name, t) in read_object_tensors(&path)? {
        let bad = |reason: String| object_error(&path, &name, reason);
        if t.dim() != 2 || t.size()[1] != 3 || t.kind() != Kind::Uint8 {
            return Err(bad(format!(
                "shape {:?} of {:?}, expected [P, 3] of u8",
                t.size(),
                t.kind()
            )));
        }
        let flat: Vec<u8> = Vec::try_from(t.contiguous().view([-1]))?;
        let n = flat.len() / 3;
        match points.get(&id) {
            Some(p) if p.len() == n => {}
            Some(p) => {
                return Err(bad(format!(
                    "{n} colours for {} points in {POINTS_FILE}",
                    p.len()
                )));
            }
            None => return Err(bad(format!("no points for this object in {POINTS_FILE}"))),
        }
        out.insert(
            id,
            flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        );
    }
    Ok(Some(out))
}

/// Reads `dir/`[`POINTS_FILE`]: `None` when the folder has none (imported weights).
pub fn load_object_points(dir: &Path) -> Result<Option<BTreeMap<u32, Vec<[f64; 3]>>>> {
    let path = dir.join(POINTS_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let mut out = BTreeMap::new();
    for (id, name, t) in read_object_tensors(&path)? {
        let bad = |reason: String| object_error(&path, &name, reason);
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
