//! What the pickle machine may construct, and nothing else: the allowed globals
//! (`OrderedDict`, the `_rebuild_tensor*` / `_rebuild_parameter*` calls, storage classes,
//! dtypes), the values they build (dicts, tensor specs checked against their storage, storage
//! references from persistent ids) and the calls themselves.

use std::rc::Rc;

use tch::Kind;

use super::pickle::{PResult, Unpickler};

/// More dimensions than any real tensor has; guards the stride arithmetic.
const MAX_TENSOR_DIMS: usize = 64;

/// The element types this reader supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(super) enum Dtype {
    F32,
    F64,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl Dtype {
    pub(super) fn kind(self) -> Kind {
        match self {
            Self::F32 => Kind::Float,
            Self::F64 => Kind::Double,
            Self::F16 => Kind::Half,
            Self::BF16 => Kind::BFloat16,
            Self::I64 => Kind::Int64,
            Self::I32 => Kind::Int,
            Self::I16 => Kind::Int16,
            Self::I8 => Kind::Int8,
            Self::U8 => Kind::Uint8,
            Self::Bool => Kind::Bool,
        }
    }

    pub(super) fn size(self) -> u64 {
        match self {
            Self::F64 | Self::I64 => 8,
            Self::F32 | Self::I32 => 4,
            Self::F16 | Self::BF16 | Self::I16 => 2,
            Self::I8 | Self::U8 | Self::Bool => 1,
        }
    }

    /// `torch.<name>` as a dtype (`torch.float32`, `torch.long`, …).
    fn from_torch_name(name: &str) -> Option<Self> {
        Some(match name {
            "float32" | "float" => Self::F32,
            "float64" | "double" => Self::F64,
            "float16" | "half" => Self::F16,
            "bfloat16" => Self::BF16,
            "int64" | "long" => Self::I64,
            "int32" | "int" => Self::I32,
            "int16" | "short" => Self::I16,
            "int8" => Self::I8,
            "uint8" => Self::U8,
            "bool" => Self::Bool,
            _ => return None,
        })
    }

    /// `torch.<name>` as a typed storage class (`torch.FloatStorage`, …).
    fn from_storage_name(name: &str) -> Option<Self> {
        Some(match name {
            "FloatStorage" => Self::F32,
            "DoubleStorage" => Self::F64,
            "HalfStorage" => Self::F16,
            "BFloat16Storage" => Self::BF16,
            "LongStorage" => Self::I64,
            "IntStorage" => Self::I32,
            "ShortStorage" => Self::I16,
            "CharStorage" => Self::I8,
            "ByteStorage" => Self::U8,
            "BoolStorage" => Self::Bool,
            _ => return None,
        })
    }
}

/// The callables a pickle may name; nothing else can be constructed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Global {
    OrderedDict,
    RebuildTensor,
    RebuildTensorV2,
    RebuildTensorV3,
    RebuildParameter,
    RebuildParameterWithState,
    /// A storage class: typed, or `None` for `UntypedStorage` (bytes).
    Storage(Option<Dtype>),
}

pub(super) fn lookup_global(module: &str, name: &str) -> PResult<Value> {
    if matches!(module, "torch" | "torch.cuda")
        && let Some(dtype) = Dtype::from_storage_name(name)
    {
        return Ok(Value::Global(Global::Storage(Some(dtype))));
    }
    if module == "torch"
        && let Some(dtype) = Dtype::from_torch_name(name)
    {
        return Ok(Value::Dtype(dtype));
    }
    let global = match (module, name) {
        ("collections", "OrderedDict") => Global::OrderedDict,
        ("torch._utils", "_rebuild_tensor") => Global::RebuildTensor,
        ("torch._utils", "_rebuild_tensor_v2") => Global::RebuildTensorV2,
        ("torch._utils", "_rebuild_tensor_v3") => Global::RebuildTensorV3,
        ("torch._utils", "_rebuild_parameter") => Global::RebuildParameter,
        ("torch._utils", "_rebuild_parameter_with_state") => Global::RebuildParameterWithState,
        ("torch" | "torch.storage", "UntypedStorage") => Global::Storage(None),
        _ => {
            return Err(format!(
                "global `{module}.{name}` is not allowed: this reader builds only OrderedDicts, \
                 tensors, parameters, storages and dtypes, and never runs code from the file"
            ));
        }
    };
    Ok(Value::Global(global))
}

/// A storage named by a persistent id.
#[derive(Debug)]
pub(super) struct StorageRef {
    pub(super) key: String,
    /// `None` for an untyped (byte) storage.
    pub(super) dtype: Option<Dtype>,
    /// Elements of `dtype` (bytes when untyped) in the whole storage.
    pub(super) numel: u64,
    /// A legacy storage view: (offset, length) in elements within the root storage.
    pub(super) view: Option<(u64, u64)>,
}

impl StorageRef {
    fn elem_size(&self) -> u64 {
        self.dtype.map_or(1, Dtype::size)
    }

    pub(super) fn byte_len(&self) -> PResult<u64> {
        self.numel
            .checked_mul(self.elem_size())
            .ok_or_else(|| format!("storage `{}`: {} elements overflow", self.key, self.numel))
    }

    /// The byte range of the (view of the) storage a tensor indexes into.
    pub(super) fn view_bytes(&self) -> PResult<(u64, u64)> {
        let total = self.byte_len()?;
        match self.view {
            None => Ok((0, total)),
            Some((offset, len)) => {
                let es = self.elem_size();
                let start = offset.checked_mul(es);
                let end = offset.checked_add(len).and_then(|e| e.checked_mul(es));
                match (start, end) {
                    (Some(start), Some(end)) if end <= total => Ok((start, end - start)),
                    _ => Err(format!(
                        "storage `{}`: view of {len} elements at {offset} exceeds its {} elements",
                        self.key, self.numel
                    )),
                }
            }
        }
    }
}

/// What `_rebuild_tensor*` was called with, checked against the storage's declared size.
#[derive(Debug)]
pub(super) struct TensorSpec {
    pub(super) storage: Rc<StorageRef>,
    pub(super) dtype: Dtype,
    pub(super) offset: i64,
    pub(super) size: Vec<i64>,
    pub(super) stride: Vec<i64>,
}

/// A pickle value. Containers live in the machine's arena ([`Obj`]) and are referenced by
/// index, so that memo entries see later mutation and no drop recurses.
#[derive(Debug, Clone)]
pub(super) enum Value {
    None,
    Bool(bool),
    Int(i64),
    /// An integer wider than 64 bits, little-endian two's complement.
    BigInt(Rc<[u8]>),
    /// A float or a byte string: checkpoints hold them beside the tensors (`'best': 0.25`), and
    /// no tensor needs their value.
    Float,
    Str(Rc<str>),
    Bytes,
    Obj(usize),
    Global(Global),
    Dtype(Dtype),
    Storage(Rc<StorageRef>),
    Tensor(Rc<TensorSpec>),
}

impl Value {
    pub(super) fn type_name(&self, objs: &[Obj]) -> &'static str {
        match self {
            Self::None => "None",
            Self::Bool(_) => "a bool",
            Self::Int(_) | Self::BigInt(_) => "an int",
            Self::Float => "a float",
            Self::Str(_) => "a str",
            Self::Bytes => "bytes",
            Self::Obj(id) => match objs.get(*id) {
                Some(Obj::Tuple(_)) => "a tuple",
                Some(Obj::List(_)) => "a list",
                Some(Obj::Dict(_)) => "a dict",
                None => "a dangling object",
            },
            Self::Global(_) => "a class or function",
            Self::Dtype(_) => "a dtype",
            Self::Storage(_) => "a storage",
            Self::Tensor(_) => "a tensor",
        }
    }
}

#[derive(Debug)]
pub(super) enum Obj {
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
}

impl Unpickler<'_> {
    /// REDUCE / NEWOBJ of one of the known globals.
    pub(super) fn call(&mut self, callable: &Value, args: Vec<Value>) -> PResult<Value> {
        let Value::Global(global) = callable else {
            return Err(format!("cannot call {}", callable.type_name(&self.objs)));
        };
        match global {
            Global::OrderedDict => {
                let pairs = match args.as_slice() {
                    [] => Vec::new(),
                    [items] => self.pair_list(items)?,
                    _ => return Err("OrderedDict takes at most one argument".into()),
                };
                self.objs.push(Obj::Dict(pairs));
                Ok(Value::Obj(self.objs.len() - 1))
            }
            Global::RebuildTensor | Global::RebuildTensorV2 | Global::RebuildTensorV3 => {
                let (arity, dtype_arg) = match global {
                    Global::RebuildTensor => (4..=4, None),
                    Global::RebuildTensorV2 => (6..=7, None),
                    _ => (7..=8, Some(6)),
                };
                if !arity.contains(&args.len()) {
                    return Err(format!("{global:?} called with {} arguments", args.len()));
                }
                let Value::Storage(storage) = &args[0] else {
                    return Err(format!(
                        "{global:?}: first argument is {}, not a storage",
                        args[0].type_name(&self.objs)
                    ));
                };
                let dtype = match dtype_arg.map(|i| &args[i]) {
                    Some(Value::Dtype(dtype)) => *dtype,
                    Some(other) => {
                        return Err(format!(
                            "{global:?}: dtype argument is {}",
                            other.type_name(&self.objs)
                        ));
                    }
                    None => storage.dtype.unwrap_or(Dtype::U8),
                };
                let offset = match args[1] {
                    Value::Int(v) => v,
                    _ => return Err("storage offset is not an int".into()),
                };
                let size = self.int_tuple(&args[2], "size")?;
                let stride = self.int_tuple(&args[3], "stride")?;
                let spec = TensorSpec {
                    storage: Rc::clone(storage),
                    dtype,
                    offset,
                    size,
                    stride,
                };
                check_tensor(&spec)?;
                Ok(Value::Tensor(Rc::new(spec)))
            }
            Global::RebuildParameter | Global::RebuildParameterWithState => {
                let arity = if *global == Global::RebuildParameter {
                    3
                } else {
                    4
                };
                match args.first() {
                    Some(tensor @ Value::Tensor(_)) if args.len() == arity => Ok(tensor.clone()),
                    _ => Err(format!(
                        "{global:?} wants a tensor and {} more arguments",
                        arity - 1
                    )),
                }
            }
            Global::Storage(_) => Err("storage classes cannot be called".into()),
        }
    }

    fn int_tuple(&self, value: &Value, what: &str) -> PResult<Vec<i64>> {
        let items = self.tuple_items(value, what)?;
        if items.len() > MAX_TENSOR_DIMS {
            return Err(format!("{what} has {} dimensions", items.len()));
        }
        items
            .iter()
            .map(|v| match v {
                Value::Int(i) => Ok(*i),
                other => Err(format!(
                    "{what} holds {}, not an int",
                    other.type_name(&self.objs)
                )),
            })
            .collect()
    }

    /// `OrderedDict([(k, v), …])`.
    fn pair_list(&self, items: &Value) -> PResult<Vec<(Value, Value)>> {
        let list = match items {
            Value::Obj(id) => match self.objs.get(*id) {
                Some(Obj::List(items) | Obj::Tuple(items)) => items,
                _ => return Err("OrderedDict argument is not a list".into()),
            },
            _ => return Err("OrderedDict argument is not a list".into()),
        };
        list.iter()
            .map(
                |pair| match self.tuple_items(pair, "OrderedDict item")?.as_slice() {
                    [k, v] => Ok((k.clone(), v.clone())),
                    _ => Err("OrderedDict item is not a pair".into()),
                },
            )
            .collect()
    }

    /// `('storage', storage_type, key, location, numel[, view_metadata])`.
    pub(super) fn persistent_load(&mut self, pid: &Value) -> PResult<Rc<StorageRef>> {
        let items = self.tuple_items(pid, "persistent id")?;
        let [tag, storage_type, key, _location, numel, rest @ ..] = items.as_slice() else {
            return Err(format!(
                "persistent id has {} fields, 5 or 6 expected",
                items.len()
            ));
        };
        if !matches!(tag, Value::Str(t) if &**t == "storage") {
            return Err("persistent id is not a storage".into());
        }
        let Value::Global(Global::Storage(dtype)) = storage_type else {
            return Err("persistent id names no storage type".into());
        };
        let key = match key {
            Value::Str(k) => k.to_string(),
            Value::Int(k) => k.to_string(),
            _ => return Err("storage key is not a string".into()),
        };
        let numel = match numel {
            Value::Int(n) => u64::try_from(*n).map_err(|_| format!("storage `{key}`: size {n}"))?,
            _ => return Err(format!("storage `{key}`: size is not an int")),
        };
        let view = match rest {
            [] | [Value::None] => None,
            [meta] => match self.tuple_items(meta, "storage view")?.as_slice() {
                [_, Value::Int(offset), Value::Int(len)] => {
                    let offset = u64::try_from(*offset).map_err(|_| "negative view offset")?;
                    let len = u64::try_from(*len).map_err(|_| "negative view size")?;
                    Some((offset, len))
                }
                _ => return Err(format!("storage `{key}`: malformed view metadata")),
            },
            _ => return Err("persistent id has too many fields".into()),
        };
        let storages = self
            .storages
            .as_mut()
            .ok_or("persistent id in a pickle that holds no tensors")?;
        if let Some(known) = storages.get(&key)
            && (known.dtype != *dtype || known.numel != numel)
        {
            return Err(format!("storage `{key}` is declared twice, differently"));
        }
        let storage = Rc::new(StorageRef {
            key: key.clone(),
            dtype: *dtype,
            numel,
            view,
        });
        storage.view_bytes()?;
        storages.entry(key).or_insert_with(|| Rc::clone(&storage));
        Ok(storage)
    }
}

/// Size, stride and offset must stay inside the storage (and nothing may be negative).
fn check_tensor(spec: &TensorSpec) -> PResult<()> {
    if spec.size.len() != spec.stride.len() {
        return Err(format!(
            "size has {} dimensions, stride {}",
            spec.size.len(),
            spec.stride.len()
        ));
    }
    if spec.offset < 0 || spec.size.iter().chain(&spec.stride).any(|&v| v < 0) {
        return Err("negative size, stride or storage offset".into());
    }
    if spec.size.contains(&0) {
        return Ok(());
    }
    let (_, view_len) = spec.storage.view_bytes()?;
    let available = i128::from(view_len / spec.dtype.size());
    // The last element's index; i128 holds each term, the sum is checked.
    let last = spec
        .size
        .iter()
        .zip(&spec.stride)
        .try_fold(i128::from(spec.offset), |acc, (&n, &s)| {
            acc.checked_add(i128::from(n - 1) * i128::from(s))
        })
        .ok_or("size and stride overflow")?;
    if last >= available {
        return Err(format!(
            "size {:?} stride {:?} offset {} reach element {last} of storage `{}`, which holds \
             {available}",
            spec.size, spec.stride, spec.offset, spec.storage.key
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    fn storage(numel: u64, view: Option<(u64, u64)>) -> Rc<StorageRef> {
        Rc::new(StorageRef {
            key: "0".into(),
            dtype: Some(Dtype::F32),
            numel,
            view,
        })
    }

    #[test]
    fn tensor_bounds_follow_size_stride_and_offset() {
        let spec = |numel, offset, size: &[i64], stride: &[i64]| TensorSpec {
            storage: storage(numel, None),
            dtype: Dtype::F32,
            offset,
            size: size.to_vec(),
            stride: stride.to_vec(),
        };
        // A (4, 6) base's [1:3, 2:5] slice ends at element 8 + 6 + 2 = 16.
        assert!(check_tensor(&spec(24, 8, &[2, 3], &[6, 1])).is_ok());
        assert!(check_tensor(&spec(16, 8, &[2, 3], &[6, 1])).is_err());
        assert!(check_tensor(&spec(17, 8, &[2, 3], &[6, 1])).is_ok());
        // A transpose, an empty tensor anywhere, and the bad cases.
        assert!(check_tensor(&spec(24, 0, &[6, 4], &[1, 6])).is_ok());
        assert!(check_tensor(&spec(0, 0, &[0, 3], &[3, 1])).is_ok());
        assert!(check_tensor(&spec(24, -1, &[2], &[1])).is_err());
        assert!(check_tensor(&spec(24, 0, &[2], &[-1])).is_err());
        assert!(check_tensor(&spec(24, 0, &[2, 2], &[1])).is_err());
        let huge = vec![i64::MAX; MAX_TENSOR_DIMS];
        assert!(check_tensor(&spec(24, 0, &huge, &huge)).is_err());
    }

    #[test]
    fn legacy_storage_views_index_into_their_root() {
        let view = storage(10, Some((4, 6)));
        assert_eq!(view.view_bytes().unwrap(), (16, 24));
        assert!(storage(10, Some((4, 7))).view_bytes().is_err());
        assert!(storage(u64::MAX, None).byte_len().is_err());
    }

    #[test]
    fn only_known_globals_resolve() {
        assert!(matches!(
            lookup_global("torch", "HalfStorage"),
            Ok(Value::Global(Global::Storage(Some(Dtype::F16))))
        ));
        assert!(matches!(
            lookup_global("torch", "long"),
            Ok(Value::Dtype(Dtype::I64))
        ));
        for (module, name) in [
            ("os", "system"),
            ("builtins", "eval"),
            ("torch", "load"),
            ("torch._utils", "_rebuild_device_tensor_from_numpy"),
            ("posix", "system"),
        ] {
            let err = lookup_global(module, name).unwrap_err();
            assert!(err.contains("not allowed"), "{err}");
        }
    }
}
