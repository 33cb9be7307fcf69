//! Weight files: safetensors read and written atomically, and named tensors copied into a
//! `VarStore` with every name and shape checked.
//!
//! A checkpoint of the wrong preset or architecture never loads silently: a missing variable,
//! an unexpected tensor or a shape mismatch is an error that names the file, the tensor and
//! both shapes, never a libtorch panic.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::Path;

use safetensors::tensor::{Dtype, View};
use tch::{Device, Tensor, nn::VarStore};

use crate::{NetError, Result};

/// At most this many names are listed in a missing/unexpected/shape error.
const MAX_LISTED_NAMES: usize = 8;

/// Writes every variable of `vs` (all of them, trainable or not) to a safetensors file at
/// `path`, atomically, in the variables' dtypes.
pub fn save_varstore(path: &Path, vs: &VarStore) -> Result<()> {
    let mut named: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .map(|(name, t)| (name, t.detach().to_device(Device::Cpu).contiguous()))
        .collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    write_safetensors(path, &named)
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

/// Writes `path` atomically with [`cfpose_data::io::write_atomic_with`], but into an existing
/// folder only (a missing folder is an error, not created); file-system errors are
/// [`NetError::CheckpointIo`] naming `path`.
pub(crate) fn write_file_atomic(
    path: &Path,
    fill: impl FnOnce(&mut fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(NetError::CheckpointIo {
            path: path.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("the folder {} does not exist", dir.display()),
            ),
        });
    }
    cfpose_data::io::write_atomic_with(path, fill).map_err(|e| match e {
        cfpose_data::DataError::Io { path, source } => NetError::CheckpointIo { path, source },
        other => other.into(),
    })
}

/// One tensor's bytes as the safetensors encoder takes them.
struct TensorBytes {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for TensorBytes {
    fn dtype(&self) -> Dtype {
        self.dtype
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }

    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Writes named tensors to a safetensors file at `path` atomically (the folder must exist),
/// byte for byte what `Tensor::write_safetensors` writes. On failure `path` keeps its old
/// content (or stays absent).
pub fn write_safetensors<S: AsRef<str>, T: AsRef<Tensor>>(
    path: &Path,
    tensors: &[(S, T)],
) -> Result<()> {
    let bad = |reason: String| NetError::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let views = tensors
        .iter()
        .map(|(name, t)| {
            let name = name.as_ref();
            let t = t.as_ref().to_device(Device::Cpu).contiguous();
            let dtype =
                Dtype::try_from(t.kind()).map_err(|e| bad(format!("tensor {name}: {e}")))?;
            let numel = t.numel();
            let mut data = vec![0u8; numel * t.kind().elt_size_in_bytes()];
            t.f_copy_data_u8(&mut data, numel)
                .map_err(|e| bad(format!("tensor {name}: {e}")))?;
            let shape = t
                .size()
                .iter()
                .map(|&d| usize::try_from(d).unwrap_or_default())
                .collect();
            Ok((name, TensorBytes { dtype, shape, data }))
        })
        .collect::<Result<Vec<_>>>()?;
    let bytes = safetensors::tensor::serialize(views, &None)
        .map_err(|e| bad(format!("encoding safetensors: {e}")))?;
    write_file_atomic(path, |f| f.write_all(&bytes))
}

/// How strictly [`load_into`] matches names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoadRules {
    /// Variables of the store that the checkpoint may lack (kept at their current values):
    /// names containing any of these fragments, e.g. `"mmcl"` for correlation parameters,
    /// which DenseFusion's checkpoints do not have.
    pub allow_missing: &'static [&'static str],
    /// Ignore checkpoint tensors that the store has no variable for.
    pub ignore_unexpected: bool,
}

/// Copies `tensors` into the variables of `vs` by name (dtype converted to the variable's).
/// `path` names the checkpoint in errors. Returns how many variables were filled.
pub fn load_into(
    vs: &mut VarStore,
    tensors: &BTreeMap<String, Tensor>,
    path: &Path,
    rules: &LoadRules,
) -> Result<usize> {
    let err = |reason: String| NetError::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let mut vars = vs.variables();
    let mut filled = 0;
    for (name, var) in vars.iter_mut() {
        match tensors.get(name) {
            Some(src) => {
                if src.size() != var.size() {
                    return Err(err(format!(
                        "tensor {name}: the model expects shape {:?}, the checkpoint has {:?} \
                         (another preset or number of objects?)",
                        var.size(),
                        src.size()
                    )));
                }
                let value = src.to_kind(var.kind()).to_device(var.device());
                tch::no_grad(|| var.copy_(&value));
                filled += 1;
            }
            None if rules.allow_missing.iter().any(|f| name.contains(f)) => {}
            None => return Err(err(format!("tensor {name} is missing from the checkpoint"))),
        }
    }
    if !rules.ignore_unexpected
        && let Some(extra) = tensors.keys().find(|k| !vars.contains_key(*k))
    {
        return Err(err(format!(
            "tensor {extra} has no variable in the model (another architecture?)"
        )));
    }
    Ok(filled)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelConfig, PoseRefineNet};
    use tch::Kind;

    /// True when two stores hold the same variable names with equal values (to `tol` absolute).
    fn stores_equal(a: &VarStore, b: &VarStore, tol: f64) -> bool {
        let (va, vb) = (a.variables(), b.variables());
        va.len() == vb.len()
            && va.iter().all(|(k, x)| {
                vb.get(k).is_some_and(|y| {
                    x.size() == y.size()
                        && (x.to_kind(Kind::Double) - y.to_kind(Kind::Double))
                            .abs()
                            .max()
                            .double_value(&[])
                            <= tol
                })
            })
    }

    fn refiner_store(seed: i64) -> VarStore {
        tch::manual_seed(seed);
        let vs = VarStore::new(Device::Cpu);
        PoseRefineNet::new(&vs.root(), &ModelConfig::small()).unwrap();
        vs
    }

    #[test]
    fn copies_by_name_and_checks_shapes_and_names() {
        let src = refiner_store(1);
        let mut dst = refiner_store(2);
        assert!(!stores_equal(&src, &dst, 0.0));
        let tensors: BTreeMap<String, Tensor> = src
            .variables()
            .into_iter()
            .map(|(k, v)| (k, v.detach().copy()))
            .collect();
        let n = load_into(
            &mut dst,
            &tensors,
            Path::new("w.pth"),
            &LoadRules::default(),
        )
        .unwrap();
        assert_eq!(n, tensors.len());
        assert!(stores_equal(&src, &dst, 0.0));

        // A wrong shape names the tensor and both shapes.
        let mut bad = tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.shallow_clone()))
            .collect::<BTreeMap<_, _>>();
        let key = bad.keys().next().unwrap().clone();
        bad.insert(
            key.clone(),
            Tensor::zeros([3, 3], (Kind::Float, Device::Cpu)),
        );
        let e = load_into(&mut dst, &bad, Path::new("w.pth"), &LoadRules::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("w.pth") && e.contains(&key) && e.contains("[3, 3]"),
            "{e}"
        );

        // Missing and unexpected tensors.
        let mut missing = tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.shallow_clone()))
            .collect::<BTreeMap<_, _>>();
        missing.remove(&key);
        let e = load_into(
            &mut dst,
            &missing,
            Path::new("w.pth"),
            &LoadRules::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
        let mut extra = tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.shallow_clone()))
            .collect::<BTreeMap<_, _>>();
        extra.insert(
            "bogus.weight".into(),
            Tensor::zeros([1], (Kind::Float, Device::Cpu)),
        );
        assert!(load_into(&mut dst, &extra, Path::new("w.pth"), &LoadRules::default()).is_err());
        let lenient = LoadRules {
            ignore_unexpected: true,
            ..LoadRules::default()
        };
        assert!(load_into(&mut dst, &extra, Path::new("w.pth"), &lenient).is_ok());
    }
}
