//! Copying named tensors (a PyTorch state dict read by [`crate::pth`], or our own weights)
//! into a `VarStore`, with every name and shape checked.
//!
//! A checkpoint of the wrong preset or architecture never loads silently: a missing variable,
//! an unexpected tensor or a shape mismatch is an error that names the tensor and both shapes.

use std::collections::BTreeMap;
use std::path::Path;

use tch::{Tensor, nn::VarStore};

use crate::{NetError, Result};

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
        let vs = VarStore::new(tch::Device::Cpu);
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
            Tensor::zeros([3, 3], (Kind::Float, tch::Device::Cpu)),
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
            Tensor::zeros([1], (Kind::Float, tch::Device::Cpu)),
        );
        assert!(load_into(&mut dst, &extra, Path::new("w.pth"), &LoadRules::default()).is_err());
        let lenient = LoadRules {
            ignore_unexpected: true,
            ..LoadRules::default()
        };
        assert!(load_into(&mut dst, &extra, Path::new("w.pth"), &lenient).is_ok());
    }
}
