//! Reading PyTorch checkpoints (`torch.save` files) without Python.
//!
//! tch's `VarStore::load` cannot read an `OrderedDict` state_dict, and DenseFusion's released
//! `.pth` files are exactly that, in the legacy (pre-1.6) layout (DESIGN.md engine notes;
//! key names in `reference_spec.md` §17). [`load_state_dict`] reads both layouts `torch.save`
//! writes:
//!
//! * **zip** (torch >= 1.6): an archive with `<name>/data.pkl`, one `<name>/data/<key>` file per
//!   storage and `<name>/byteorder`;
//! * **legacy**: five pickles in a row (magic number, protocol version, `sys_info`, the object,
//!   the list of storage keys), then per storage an 8-byte little-endian element count and the
//!   raw bytes.
//!
//! Tensors come back on the CPU with the stored dtype, shape, strides and storage offset: tensors
//! that shared a storage in Python share one here too (a transpose stays non-contiguous, a slice
//! stays a view), as with `torch.load`. `requires_grad` and backward hooks are dropped.
//!
//! # Security
//!
//! A pickle is a program: `torch.load` without `weights_only=True` runs any callable the file
//! names. This reader has its own small pickle machine that **never runs code from the file**.
//! It knows a fixed list of globals (`collections.OrderedDict`, `torch._utils._rebuild_tensor*`,
//! `_rebuild_parameter*`, the storage types and the `torch.<dtype>` names) and builds the
//! corresponding values itself; any other global (`os.system`, `builtins.eval`, a numpy
//! reconstructor, an `argparse.Namespace` of training options …) is an error. Every length read
//! from the file is checked against the bytes that remain before anything is allocated, so
//! truncated or corrupt files give an error naming the file and what broke, never a panic.
//!
//! # Wrapped state dicts
//!
//! When the top-level object is a dict whose values are not all tensors (`{'epoch': 3,
//! 'state_dict': …}`), the state dict is taken from the first of [`STATE_DICT_WRAPPER_KEYS`]
//! that holds a dict of tensors; [`LoadOptions::state_dict_key`] names the key explicitly.
//!
//! ```no_run
//! let weights = cfpose_net::pth::load_state_dict("pose_model.pth".as_ref())?;
//! for (key, tensor) in &weights {
//!     println!("{key}: {:?} {:?}", tensor.size(), tensor.kind());
//! }
//! # Ok::<(), cfpose_net::NetError>(())
//! ```
//!
//! The reader in three parts: [`pickle`]'s machine runs the opcodes (stack, marks, memo);
//! `objects` holds what it may construct (dicts, the tensor rebuild calls, storage references,
//! dtypes) and nothing else; `tensors` splits the two file layouts into the main pickle and
//! the storages' bytes and turns those into tch tensors with their dtype, shape and strides.
//! This file finds the state dict among the constructed objects.

mod objects;
mod pickle;
mod tensors;

use std::collections::BTreeMap;
use std::path::Path;
use std::rc::Rc;

use tch::Tensor;

use crate::{NetError, Result};
use objects::{Obj, TensorSpec, Value};
use pickle::PResult;
use tensors::StorageTensors;

/// Keys of a wrapping dict searched, in this order, for the state dict.
pub const STATE_DICT_WRAPPER_KEYS: [&str; 4] = ["state_dict", "model_state_dict", "model", "net"];

/// How [`load_state_dict_with`] finds the state dict inside the file.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// The key of the top-level dict that holds the state dict (`"state_dict"`, `"model"`);
    /// `None` applies the rule of the module docs.
    pub state_dict_key: Option<String>,
}

/// Reads the state dict of a PyTorch checkpoint (zip or legacy layout, detected from the first
/// bytes), finding a wrapped one by the rule of the module docs.
pub fn load_state_dict(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    load_state_dict_with(path, &LoadOptions::default())
}

/// [`load_state_dict`] with options.
pub fn load_state_dict_with(
    path: &Path,
    options: &LoadOptions,
) -> Result<BTreeMap<String, Tensor>> {
    let bytes = std::fs::read(path).map_err(|source| NetError::CheckpointIo {
        path: path.to_path_buf(),
        source,
    })?;
    read_state_dict(&bytes, options).map_err(|reason| NetError::Checkpoint {
        path: path.to_path_buf(),
        reason,
    })
}

fn read_state_dict(bytes: &[u8], options: &LoadOptions) -> PResult<BTreeMap<String, Tensor>> {
    let loaded = tensors::load_layout(bytes)?;
    let entries = find_state_dict(&loaded.pickle, &loaded.top, options)?;
    let mut storages = StorageTensors::default();
    let mut out = BTreeMap::new();
    for (key, spec) in entries {
        let tensor = storages
            .view(&loaded.storage_bytes, &spec)
            .map_err(|e| format!("tensor `{key}`: {e}"))?;
        out.insert(key, tensor);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Finding the state dict among the constructed objects.

fn dict_items<'o>(objs: &'o [Obj], value: &Value) -> Option<&'o [(Value, Value)]> {
    match value {
        Value::Obj(id) => match objs.get(*id) {
            Some(Obj::Dict(items)) => Some(items),
            _ => None,
        },
        _ => None,
    }
}

fn lookup<'o>(items: &'o [(Value, Value)], key: &str) -> Option<&'o Value> {
    // The last of duplicate keys wins, as in Python.
    items
        .iter()
        .rev()
        .find(|(k, _)| matches!(k, Value::Str(k) if &**k == key))
        .map(|(_, v)| v)
}

/// A dict whose keys are all strings and whose values are all tensors.
fn as_state_dict(objs: &[Obj], items: &[(Value, Value)]) -> PResult<Vec<(String, Rc<TensorSpec>)>> {
    items
        .iter()
        .map(|(k, v)| {
            let Value::Str(key) = k else {
                return Err(format!("a key is {}, not a str", k.type_name(objs)));
            };
            match v {
                Value::Tensor(spec) => Ok((key.to_string(), Rc::clone(spec))),
                other => Err(format!(
                    "key `{key}` holds {}, not a tensor",
                    other.type_name(objs)
                )),
            }
        })
        .collect()
}

/// The state dict of the file, by [`LoadOptions`] or the rule of the module docs.
fn find_state_dict(
    objs: &[Obj],
    top: &Value,
    options: &LoadOptions,
) -> PResult<Vec<(String, Rc<TensorSpec>)>> {
    let items = dict_items(objs, top)
        .ok_or_else(|| format!("the saved object is {}, not a dict", top.type_name(objs)))?;
    if let Some(key) = &options.state_dict_key {
        let inner = lookup(items, key).ok_or_else(|| format!("no top-level key `{key}`"))?;
        let inner = dict_items(objs, inner).ok_or_else(|| {
            format!(
                "top-level key `{key}` holds {}, not a dict",
                inner.type_name(objs)
            )
        })?;
        return as_state_dict(objs, inner).map_err(|e| format!("`{key}`: {e}"));
    }
    let direct = match as_state_dict(objs, items) {
        Ok(entries) => return Ok(entries),
        Err(e) => e,
    };
    for key in STATE_DICT_WRAPPER_KEYS {
        if let Some(inner) = lookup(items, key).and_then(|v| dict_items(objs, v))
            && let Ok(entries) = as_state_dict(objs, inner)
        {
            return Ok(entries);
        }
    }
    Err(format!(
        "not a state dict ({direct}), and none of the keys {STATE_DICT_WRAPPER_KEYS:?} holds one"
    ))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use pickle::tests::run;

    #[test]
    fn memoised_dict_sees_later_setitems() {
        // d = {}; memo[0] = d; d['a'] = 1; (d, memo[0]) — both are the same dict.
        let pickle = b"\x80\x02}q\x00X\x01\x00\x00\x00aK\x01sh\x00\x86.";
        let (value, objs) = run(pickle).unwrap();
        let Value::Obj(t) = value else { panic!() };
        let Obj::Tuple(items) = &objs[t] else {
            panic!()
        };
        for item in items {
            let pairs = dict_items(&objs, item).unwrap();
            assert_eq!(pairs.len(), 1);
            assert!(matches!(pairs[0].1, Value::Int(1)));
        }
    }
}
