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

use std::borrow::Cow;
use std::collections::hash_map::Entry;
use std::collections::{BTreeMap, HashMap};
use std::io::{Cursor, Read};
use std::path::Path;
use std::rc::Rc;

use tch::{Kind, Tensor};

use crate::{NetError, Result};

/// Keys of a wrapping dict searched, in this order, for the state dict.
pub const STATE_DICT_WRAPPER_KEYS: [&str; 4] = ["state_dict", "model_state_dict", "model", "net"];

/// The number the legacy layout's first pickle holds (`torch.serialization.MAGIC_NUMBER`).
const LEGACY_MAGIC: u128 = 0x1950_a86a_20f9_469c_fc6c;
/// The legacy layout's protocol version (`torch.serialization.PROTOCOL_VERSION`).
const LEGACY_PROTOCOL_VERSION: i64 = 1001;
/// How a zip archive starts (a local file header).
const ZIP_MAGIC: &[u8] = b"PK\x03\x04";
/// The highest pickle protocol there is (Python 3.8+).
const MAX_PICKLE_PROTOCOL: u8 = 5;
/// More dimensions than any real tensor has; guards the stride arithmetic.
const MAX_TENSOR_DIMS: usize = 64;
/// Cap on an uncompressed `data.pkl`, so a forged zip entry cannot exhaust memory.
const MAX_PICKLE_BYTES: u64 = 1 << 30;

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

/// Errors inside this module are plain messages; the public functions add the path.
type PResult<T> = std::result::Result<T, String>;

fn read_state_dict(bytes: &[u8], options: &LoadOptions) -> PResult<BTreeMap<String, Tensor>> {
    let loaded = if bytes.starts_with(ZIP_MAGIC) {
        load_zip(bytes)?
    } else if bytes.first() == Some(&op::PROTO) {
        load_legacy(bytes)?
    } else {
        return Err("neither a zip archive nor a legacy pickle: not a PyTorch checkpoint".into());
    };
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
// Dtypes and the values the pickle machine builds.

/// The element types this reader supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Dtype {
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
    fn kind(self) -> Kind {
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

    fn size(self) -> u64 {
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
enum Global {
    OrderedDict,
    RebuildTensor,
    RebuildTensorV2,
    RebuildTensorV3,
    RebuildParameter,
    RebuildParameterWithState,
    /// A storage class: typed, or `None` for `UntypedStorage` (bytes).
    Storage(Option<Dtype>),
}

fn lookup_global(module: &str, name: &str) -> PResult<Value> {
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
struct StorageRef {
    key: String,
    /// `None` for an untyped (byte) storage.
    dtype: Option<Dtype>,
    /// Elements of `dtype` (bytes when untyped) in the whole storage.
    numel: u64,
    /// A legacy storage view: (offset, length) in elements within the root storage.
    view: Option<(u64, u64)>,
}

impl StorageRef {
    fn elem_size(&self) -> u64 {
        self.dtype.map_or(1, Dtype::size)
    }

    fn byte_len(&self) -> PResult<u64> {
        self.numel
            .checked_mul(self.elem_size())
            .ok_or_else(|| format!("storage `{}`: {} elements overflow", self.key, self.numel))
    }

    /// The byte range of the (view of the) storage a tensor indexes into.
    fn view_bytes(&self) -> PResult<(u64, u64)> {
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
struct TensorSpec {
    storage: Rc<StorageRef>,
    dtype: Dtype,
    offset: i64,
    size: Vec<i64>,
    stride: Vec<i64>,
}

/// A pickle value. Containers live in the machine's arena ([`Obj`]) and are referenced by
/// index, so that memo entries see later mutation and no drop recurses.
#[derive(Debug, Clone)]
enum Value {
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
    fn type_name(&self, objs: &[Obj]) -> &'static str {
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
enum Obj {
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
}

// ---------------------------------------------------------------------------------------------
// The pickle machine.

/// The opcodes handled (names as in CPython's `pickletools`).
mod op {
    pub const MARK: u8 = b'(';
    pub const STOP: u8 = b'.';
    pub const POP: u8 = b'0';
    pub const POP_MARK: u8 = b'1';
    pub const DUP: u8 = b'2';
    pub const BINFLOAT: u8 = b'G';
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const BININT2: u8 = b'M';
    pub const NONE: u8 = b'N';
    pub const BINPERSID: u8 = b'Q';
    pub const REDUCE: u8 = b'R';
    pub const BINSTRING: u8 = b'T';
    pub const SHORT_BINSTRING: u8 = b'U';
    pub const BINUNICODE: u8 = b'X';
    pub const BINBYTES: u8 = b'B';
    pub const SHORT_BINBYTES: u8 = b'C';
    pub const APPEND: u8 = b'a';
    pub const BUILD: u8 = b'b';
    pub const GLOBAL: u8 = b'c';
    pub const DICT: u8 = b'd';
    pub const APPENDS: u8 = b'e';
    pub const BINGET: u8 = b'h';
    pub const LONG_BINGET: u8 = b'j';
    pub const LIST: u8 = b'l';
    pub const BINPUT: u8 = b'q';
    pub const LONG_BINPUT: u8 = b'r';
    pub const SETITEM: u8 = b's';
    pub const TUPLE: u8 = b't';
    pub const SETITEMS: u8 = b'u';
    pub const EMPTY_DICT: u8 = b'}';
    pub const EMPTY_LIST: u8 = b']';
    pub const EMPTY_TUPLE: u8 = b')';
    pub const PROTO: u8 = 0x80;
    pub const NEWOBJ: u8 = 0x81;
    pub const TUPLE1: u8 = 0x85;
    pub const TUPLE2: u8 = 0x86;
    pub const TUPLE3: u8 = 0x87;
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const LONG1: u8 = 0x8a;
    pub const LONG4: u8 = 0x8b;
    pub const SHORT_BINUNICODE: u8 = 0x8c;
    pub const BINUNICODE8: u8 = 0x8d;
    pub const BINBYTES8: u8 = 0x8e;
    pub const EMPTY_SET: u8 = 0x8f;
    pub const MEMOIZE: u8 = 0x94;
    pub const FRAME: u8 = 0x95;
    pub const STACK_GLOBAL: u8 = 0x93;
}

/// One pickle's machine: a stack, marks, a memo and the arena of containers.
#[derive(Debug)]
struct Unpickler<'a> {
    data: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    objs: Vec<Obj>,
    /// Storages named by persistent ids (`None` where the pickle may not name any).
    storages: Option<HashMap<String, Rc<StorageRef>>>,
}

impl<'a> Unpickler<'a> {
    fn new(data: &'a [u8], allow_storages: bool) -> Self {
        Self {
            data,
            pos: 0,
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            objs: Vec::new(),
            storages: allow_storages.then(HashMap::new),
        }
    }

    /// Runs to STOP and returns the value built; `self.pos` is then just past the STOP.
    fn load(&mut self) -> PResult<Value> {
        loop {
            let at = self.pos;
            match self.step() {
                Ok(Some(value)) => return Ok(value),
                Ok(None) => {}
                Err(e) => return Err(format!("pickle byte {at}: {e}")),
            }
        }
    }

    fn take(&mut self, n: usize) -> PResult<&'a [u8]> {
        let data = self.data;
        let end = self
            .pos
            .checked_add(n)
            .filter(|&end| end <= data.len())
            .ok_or_else(|| {
                format!(
                    "truncated: {n} bytes wanted, {} left",
                    data.len() - self.pos.min(data.len())
                )
            })?;
        let out = &data[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self) -> PResult<[u8; N]> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    fn len_u32(&mut self) -> PResult<usize> {
        Ok(u32::from_le_bytes(self.array()?) as usize)
    }

    fn len_u64(&mut self) -> PResult<usize> {
        let n = u64::from_le_bytes(self.array()?);
        usize::try_from(n).map_err(|_| format!("length {n} too large"))
    }

    fn line(&mut self) -> PResult<&'a str> {
        let rest = &self.data[self.pos.min(self.data.len())..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or("truncated: no newline after GLOBAL")?;
        let line = self.take(n + 1)?;
        std::str::from_utf8(&line[..n]).map_err(|_| "GLOBAL name is not UTF-8".to_string())
    }

    fn pop(&mut self) -> PResult<Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err("stack underflow".into());
        }
        self.stack.pop().ok_or_else(|| "stack underflow".into())
    }

    /// The top of the stack above the last MARK.
    fn top(&self) -> PResult<&Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err("stack empty above the MARK".into());
        }
        self.stack.last().ok_or_else(|| "stack empty".into())
    }

    fn pop_mark(&mut self) -> PResult<Vec<Value>> {
        let mark = self.marks.pop().ok_or("no MARK on the stack")?;
        if mark > self.stack.len() {
            return Err("MARK beyond the stack".into());
        }
        Ok(self.stack.split_off(mark))
    }

    fn push_obj(&mut self, obj: Obj) {
        self.objs.push(obj);
        self.stack.push(Value::Obj(self.objs.len() - 1));
    }

    fn memo_get(&self, index: u32) -> PResult<Value> {
        self.memo
            .get(&index)
            .cloned()
            .ok_or_else(|| format!("memo entry {index} is not set"))
    }

    fn memo_put(&mut self, index: u32) -> PResult<()> {
        let value = self.top()?.clone();
        self.memo.insert(index, value);
        Ok(())
    }

    fn str_value(bytes: &[u8]) -> PResult<Value> {
        std::str::from_utf8(bytes)
            .map(|s| Value::Str(s.into()))
            .map_err(|_| "string is not UTF-8".to_string())
    }

    fn int_value(bytes: &[u8]) -> Value {
        if bytes.len() <= 8 {
            let fill = if bytes.last().is_some_and(|&b| b & 0x80 != 0) {
                0xff
            } else {
                0
            };
            let mut le = [fill; 8];
            le[..bytes.len()].copy_from_slice(bytes);
            Value::Int(i64::from_le_bytes(le))
        } else {
            Value::BigInt(bytes.into())
        }
    }

    /// The dict at the top of the stack (for SETITEM(S)).
    fn top_dict(&mut self) -> PResult<&mut Vec<(Value, Value)>> {
        let top = self.top()?.clone();
        match top {
            Value::Obj(id) => match self.objs.get_mut(id) {
                Some(Obj::Dict(items)) => Ok(items),
                _ => Err("SETITEM on something that is not a dict".into()),
            },
            _ => Err("SETITEM on something that is not a dict".into()),
        }
    }

    /// The list at the top of the stack (for APPEND(S)).
    fn top_list(&mut self) -> PResult<&mut Vec<Value>> {
        let top = self.top()?.clone();
        match top {
            Value::Obj(id) => match self.objs.get_mut(id) {
                Some(Obj::List(items)) => Ok(items),
                _ => Err("APPEND on something that is not a list".into()),
            },
            _ => Err("APPEND on something that is not a list".into()),
        }
    }

    fn pairs(items: Vec<Value>) -> PResult<Vec<(Value, Value)>> {
        if !items.len().is_multiple_of(2) {
            return Err("odd number of items for a dict".into());
        }
        let mut out = Vec::with_capacity(items.len() / 2);
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            out.push((k, v));
        }
        Ok(out)
    }

    fn tuple_items(&self, value: &Value, what: &str) -> PResult<Vec<Value>> {
        match value {
            Value::Obj(id) => match self.objs.get(*id) {
                Some(Obj::Tuple(items)) => Ok(items.clone()),
                _ => Err(format!("{what} is not a tuple")),
            },
            _ => Err(format!(
                "{what} is {}, not a tuple",
                value.type_name(&self.objs)
            )),
        }
    }

    /// One opcode; `Some` at STOP.
    fn step(&mut self) -> PResult<Option<Value>> {
        let [code] = self.array()?;
        match code {
            op::PROTO => {
                let [version] = self.array()?;
                if version > MAX_PICKLE_PROTOCOL {
                    return Err(format!("unknown pickle protocol {version}"));
                }
            }
            op::FRAME => {
                self.array::<8>()?;
            }
            op::STOP => {
                let value = self.pop()?;
                return Ok(Some(value));
            }
            op::MARK => self.marks.push(self.stack.len()),
            op::POP => {
                if self.stack.len() == self.marks.last().copied().unwrap_or(0) {
                    self.pop_mark()?;
                } else {
                    self.pop()?;
                }
            }
            op::POP_MARK => {
                self.pop_mark()?;
            }
            op::DUP => {
                let value = self.top()?.clone();
                self.stack.push(value);
            }
            op::NONE => self.stack.push(Value::None),
            op::NEWTRUE => self.stack.push(Value::Bool(true)),
            op::NEWFALSE => self.stack.push(Value::Bool(false)),
            op::BININT => {
                let v = i32::from_le_bytes(self.array()?);
                self.stack.push(Value::Int(v.into()));
            }
            op::BININT1 => {
                let [v] = self.array()?;
                self.stack.push(Value::Int(v.into()));
            }
            op::BININT2 => {
                let v = u16::from_le_bytes(self.array()?);
                self.stack.push(Value::Int(v.into()));
            }
            op::LONG1 => {
                let [n] = self.array()?;
                let bytes = self.take(n.into())?;
                self.stack.push(Self::int_value(bytes));
            }
            op::LONG4 => {
                let n = i32::from_le_bytes(self.array()?);
                let n = usize::try_from(n).map_err(|_| "negative LONG4 length".to_string())?;
                let bytes = self.take(n)?;
                self.stack.push(Self::int_value(bytes));
            }
            op::BINFLOAT => {
                self.array::<8>()?;
                self.stack.push(Value::Float);
            }
            op::SHORT_BINUNICODE | op::BINUNICODE | op::BINUNICODE8 => {
                let n = match code {
                    op::SHORT_BINUNICODE => usize::from(self.array::<1>()?[0]),
                    op::BINUNICODE => self.len_u32()?,
                    _ => self.len_u64()?,
                };
                let bytes = self.take(n)?;
                self.stack.push(Self::str_value(bytes)?);
            }
            op::SHORT_BINSTRING | op::BINSTRING => {
                let n = if code == op::SHORT_BINSTRING {
                    usize::from(self.array::<1>()?[0])
                } else {
                    let n = i32::from_le_bytes(self.array()?);
                    usize::try_from(n).map_err(|_| "negative BINSTRING length".to_string())?
                };
                let bytes = self.take(n)?;
                // Python 2 `str`: text when it is valid UTF-8, bytes otherwise.
                let value = Self::str_value(bytes).unwrap_or(Value::Bytes);
                self.stack.push(value);
            }
            op::SHORT_BINBYTES | op::BINBYTES | op::BINBYTES8 => {
                let n = match code {
                    op::SHORT_BINBYTES => usize::from(self.array::<1>()?[0]),
                    op::BINBYTES => self.len_u32()?,
                    _ => self.len_u64()?,
                };
                self.take(n)?;
                self.stack.push(Value::Bytes);
            }
            op::EMPTY_DICT => self.push_obj(Obj::Dict(Vec::new())),
            op::EMPTY_LIST => self.push_obj(Obj::List(Vec::new())),
            op::EMPTY_TUPLE => self.push_obj(Obj::Tuple(Vec::new())),
            op::EMPTY_SET => return Err("sets are not supported".into()),
            op::DICT => {
                let items = self.pop_mark()?;
                let pairs = Self::pairs(items)?;
                self.push_obj(Obj::Dict(pairs));
            }
            op::LIST => {
                let items = self.pop_mark()?;
                self.push_obj(Obj::List(items));
            }
            op::TUPLE => {
                let items = self.pop_mark()?;
                self.push_obj(Obj::Tuple(items));
            }
            op::TUPLE1 | op::TUPLE2 | op::TUPLE3 => {
                let n = usize::from(code - op::TUPLE1 + 1);
                let mut items = Vec::with_capacity(n);
                for _ in 0..n {
                    items.push(self.pop()?);
                }
                items.reverse();
                self.push_obj(Obj::Tuple(items));
            }
            op::APPEND => {
                let value = self.pop()?;
                self.top_list()?.push(value);
            }
            op::APPENDS => {
                let items = self.pop_mark()?;
                self.top_list()?.extend(items);
            }
            op::SETITEM => {
                let value = self.pop()?;
                let key = self.pop()?;
                self.top_dict()?.push((key, value));
            }
            op::SETITEMS => {
                let items = self.pop_mark()?;
                let pairs = Self::pairs(items)?;
                self.top_dict()?.extend(pairs);
            }
            op::BINPUT => {
                let [i] = self.array()?;
                self.memo_put(i.into())?;
            }
            op::LONG_BINPUT => {
                let i = u32::from_le_bytes(self.array()?);
                self.memo_put(i)?;
            }
            op::MEMOIZE => {
                let i = u32::try_from(self.memo.len()).map_err(|_| "memo too large".to_string())?;
                self.memo_put(i)?;
            }
            op::BINGET => {
                let [i] = self.array()?;
                let value = self.memo_get(i.into())?;
                self.stack.push(value);
            }
            op::LONG_BINGET => {
                let i = u32::from_le_bytes(self.array()?);
                let value = self.memo_get(i)?;
                self.stack.push(value);
            }
            op::GLOBAL => {
                let module = self.line()?;
                let name = self.line()?;
                self.stack.push(lookup_global(module, name)?);
            }
            op::STACK_GLOBAL => {
                let name = self.pop()?;
                let module = self.pop()?;
                match (module, name) {
                    (Value::Str(module), Value::Str(name)) => {
                        self.stack.push(lookup_global(&module, &name)?);
                    }
                    _ => return Err("STACK_GLOBAL wants two strings".into()),
                }
            }
            op::REDUCE | op::NEWOBJ => {
                let args = self.pop()?;
                let callable = self.pop()?;
                let args = self.tuple_items(&args, "call arguments")?;
                let value = self.call(&callable, args)?;
                self.stack.push(value);
            }
            op::BUILD => {
                // OrderedDict's `_metadata` and a parameter's state: nothing a tensor needs.
                let _state = self.pop()?;
                match self.top()? {
                    Value::Tensor(_) => {}
                    Value::Obj(id) if matches!(self.objs.get(*id), Some(Obj::Dict(_))) => {}
                    other => {
                        return Err(format!(
                            "BUILD on {}, only dicts and tensors take state",
                            other.type_name(&self.objs)
                        ));
                    }
                }
            }
            op::BINPERSID => {
                let pid = self.pop()?;
                let storage = self.persistent_load(&pid)?;
                self.stack.push(Value::Storage(storage));
            }
            other => return Err(format!("unsupported pickle opcode 0x{other:02x}")),
        }
        Ok(None)
    }

    /// REDUCE / NEWOBJ of one of the known globals.
    fn call(&mut self, callable: &Value, args: Vec<Value>) -> PResult<Value> {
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
    fn persistent_load(&mut self, pid: &Value) -> PResult<Rc<StorageRef>> {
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

// ---------------------------------------------------------------------------------------------
// The two file layouts.

/// The main pickle (its arena and top value) and the bytes of each storage it names.
#[derive(Debug)]
struct Loaded<'a> {
    pickle: Vec<Obj>,
    top: Value,
    storage_bytes: HashMap<String, Cow<'a, [u8]>>,
}

/// A short pickle with no storages (the legacy header pickles).
fn small_pickle(data: &[u8], what: &str) -> PResult<(Value, Vec<Obj>, usize)> {
    let mut up = Unpickler::new(data, false);
    let value = up.load().map_err(|e| format!("{what}: {e}"))?;
    Ok((value, up.objs, up.pos))
}

fn load_legacy(bytes: &[u8]) -> PResult<Loaded<'_>> {
    let mut pos = 0;
    let (magic, _, n) = small_pickle(bytes, "legacy magic number")?;
    pos += n;
    let magic_ok = match magic {
        Value::BigInt(le) if le.len() <= 16 => {
            let mut buf = [0u8; 16];
            buf[..le.len()].copy_from_slice(&le);
            u128::from_le_bytes(buf) == LEGACY_MAGIC
        }
        _ => false,
    };
    if !magic_ok {
        return Err(
            "bad magic number: not a legacy PyTorch checkpoint (a tar-era file or some \
                    other pickle)"
                .into(),
        );
    }
    let (version, _, n) = small_pickle(&bytes[pos..], "legacy protocol version")?;
    pos += n;
    if !matches!(version, Value::Int(LEGACY_PROTOCOL_VERSION)) {
        return Err("unsupported legacy protocol version".into());
    }
    let (sys_info, objs, n) = small_pickle(&bytes[pos..], "legacy sys_info")?;
    pos += n;
    if let Value::Obj(id) = sys_info
        && let Some(Obj::Dict(items)) = objs.get(id)
    {
        let big_endian = items.iter().any(|(k, v)| {
            matches!(k, Value::Str(k) if &**k == "little_endian") && matches!(v, Value::Bool(false))
        });
        if big_endian {
            return Err("written on a big-endian machine; only little-endian is supported".into());
        }
    }

    let mut main = Unpickler::new(&bytes[pos..], true);
    let top = main.load().map_err(|e| format!("main pickle: {e}"))?;
    pos += main.pos;
    let storages = main.storages.take().unwrap_or_default();

    let (keys, key_objs, n) = small_pickle(&bytes[pos..], "legacy storage key list")?;
    pos += n;
    let keys: Vec<String> = match keys {
        Value::Obj(id) => match key_objs.get(id) {
            Some(Obj::List(items)) => items
                .iter()
                .map(|k| match k {
                    Value::Str(k) => Ok(k.to_string()),
                    _ => Err("storage key list holds a non-string".to_string()),
                })
                .collect::<PResult<_>>()?,
            _ => return Err("storage key list is not a list".into()),
        },
        _ => return Err("storage key list is not a list".into()),
    };

    let mut storage_bytes = HashMap::new();
    for key in keys {
        let storage = storages
            .get(&key)
            .ok_or_else(|| format!("storage `{key}` is listed but no tensor names it"))?;
        let header = bytes
            .get(pos..pos + 8)
            .ok_or_else(|| format!("storage `{key}`: truncated before its size"))?;
        let mut count = [0u8; 8];
        count.copy_from_slice(header);
        let count = u64::from_le_bytes(count);
        pos += 8;
        if count != storage.numel {
            return Err(format!(
                "storage `{key}`: {count} elements stored, {} declared",
                storage.numel
            ));
        }
        let len = storage.byte_len()?;
        let data = usize::try_from(len)
            .ok()
            .and_then(|len| bytes.get(pos..pos.checked_add(len)?))
            .ok_or_else(|| {
                format!(
                    "storage `{key}`: truncated, {len} bytes wanted, {} left",
                    bytes.len() - pos.min(bytes.len())
                )
            })?;
        pos += data.len();
        storage_bytes.insert(key, Cow::Borrowed(data));
    }
    Ok(Loaded {
        pickle: main.objs,
        top,
        storage_bytes,
    })
}

/// The zip layout; storage entries are copied out of the archive (they may be compressed).
fn load_zip(bytes: &[u8]) -> PResult<Loaded<'static>> {
    let zip_err = |what: &str, e: zip::result::ZipError| format!("zip archive, {what}: {e}");
    let mut archive =
        zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| zip_err("directory", e))?;
    let prefix = archive
        .file_names()
        .filter_map(|name| name.strip_suffix("data.pkl"))
        .find(|prefix| {
            prefix.is_empty() || (prefix.ends_with('/') && prefix.matches('/').count() == 1)
        })
        .map(str::to_string)
        .ok_or("zip archive has no `<name>/data.pkl`: not a PyTorch checkpoint")?;

    let mut read_entry = |name: &str, limit: u64| -> PResult<Option<Vec<u8>>> {
        let mut entry = match archive.by_name(name) {
            Ok(entry) => entry,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(zip_err(name, e)),
        };
        // Grow with the data actually read, never from a declared size.
        let mut out = Vec::new();
        (&mut entry)
            .take(limit.saturating_add(1))
            .read_to_end(&mut out)
            .map_err(|e| format!("zip entry `{name}`: {e}"))?;
        if out.len() as u64 > limit {
            return Err(format!("zip entry `{name}` is larger than {limit} bytes"));
        }
        Ok(Some(out))
    };

    if let Some(order) = read_entry(&format!("{prefix}byteorder"), 16)?
        && order.trim_ascii() != b"little"
    {
        return Err(format!(
            "byteorder `{}`: only little-endian checkpoints are supported",
            String::from_utf8_lossy(&order)
        ));
    }
    let pickle = read_entry(&format!("{prefix}data.pkl"), MAX_PICKLE_BYTES)?
        .ok_or("zip archive lost its data.pkl")?;
    let mut main = Unpickler::new(&pickle, true);
    let top = main.load().map_err(|e| format!("data.pkl: {e}"))?;
    let storages = main.storages.take().unwrap_or_default();

    let mut storage_bytes = HashMap::new();
    for (key, storage) in &storages {
        let name = format!("{prefix}data/{key}");
        let len = storage.byte_len()?;
        let data = read_entry(&name, len)?
            .ok_or_else(|| format!("storage `{key}`: no zip entry `{name}`"))?;
        if data.len() as u64 != len {
            return Err(format!(
                "storage `{key}`: {} bytes stored, {len} declared",
                data.len()
            ));
        }
        storage_bytes.insert(key.clone(), Cow::Owned(data));
    }
    Ok(Loaded {
        pickle: main.objs,
        top,
        storage_bytes,
    })
}

// ---------------------------------------------------------------------------------------------
// From the pickle's values to tensors.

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

/// One flat tensor per (storage, dtype); the state dict's tensors are strided views of them,
/// so tensors that shared a storage when saved share one again.
#[derive(Debug, Default)]
struct StorageTensors {
    flat: HashMap<(String, Dtype), Tensor>,
}

impl StorageTensors {
    fn view(
        &mut self,
        bytes: &HashMap<String, Cow<'_, [u8]>>,
        spec: &TensorSpec,
    ) -> PResult<Tensor> {
        let key = &spec.storage.key;
        let es = spec.dtype.size();
        let (view_start, _) = spec.storage.view_bytes()?;
        if view_start % es != 0 {
            return Err(format!(
                "storage `{key}`: view start not aligned to the dtype"
            ));
        }
        let flat = match self.flat.entry((key.clone(), spec.dtype)) {
            Entry::Occupied(e) => e.into_mut(),
            Entry::Vacant(e) => {
                let data = bytes
                    .get(key)
                    .ok_or_else(|| format!("storage `{key}` has no data"))?;
                let n = data.len() / es as usize;
                let data = &data[..n * es as usize];
                // Any byte other than 0 or 1 in a bool tensor is undefined for libtorch.
                let sanitised: Cow<'_, [u8]> = if spec.dtype == Dtype::Bool {
                    Cow::Owned(data.iter().map(|&b| u8::from(b != 0)).collect())
                } else {
                    Cow::Borrowed(data)
                };
                let n = i64::try_from(n).map_err(|_| format!("storage `{key}` too large"))?;
                let flat = Tensor::f_from_data_size(&sanitised, &[n], spec.dtype.kind())
                    .map_err(|e| format!("storage `{key}`: {e}"))?;
                e.insert(flat)
            }
        };
        let offset = i64::try_from(view_start / es)
            .ok()
            .and_then(|start| start.checked_add(spec.offset))
            .ok_or_else(|| format!("storage `{key}`: offset overflows"))?;
        flat.f_as_strided(spec.size.as_slice(), spec.stride.as_slice(), offset)
            .map_err(|e| format!("as_strided: {e}"))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    fn run(pickle: &[u8]) -> PResult<(Value, Vec<Obj>)> {
        let mut up = Unpickler::new(pickle, true);
        let value = up.load()?;
        assert_eq!(up.pos, pickle.len(), "STOP is the last byte");
        Ok((value, up.objs))
    }

    fn storage(numel: u64, view: Option<(u64, u64)>) -> Rc<StorageRef> {
        Rc::new(StorageRef {
            key: "0".into(),
            dtype: Some(Dtype::F32),
            numel,
            view,
        })
    }

    #[test]
    fn long1_sign_extends_and_keeps_wide_ints() {
        assert!(matches!(Unpickler::int_value(&[0xff]), Value::Int(-1)));
        assert!(matches!(Unpickler::int_value(&[0x7f]), Value::Int(127)));
        assert!(matches!(
            Unpickler::int_value(&[0x00, 0x80]),
            Value::Int(-32768)
        ));
        assert!(matches!(Unpickler::int_value(&[]), Value::Int(0)));
        assert!(matches!(Unpickler::int_value(&[1; 9]), Value::BigInt(_)));
    }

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

    #[test]
    fn stack_and_mark_misuse_is_an_error() {
        assert!(run(b"\x80\x02.").is_err(), "STOP on an empty stack");
        assert!(run(b"\x80\x02K\x01(a.").is_err(), "APPEND above a MARK");
        assert!(
            run(b"\x80\x02h\x05.").is_err(),
            "GET of an unset memo entry"
        );
        assert!(run(b"\x80\x02K\x01u.").is_err(), "SETITEMS without MARK");
        assert!(run(b"\x80\x06K\x01.").is_err(), "protocol 6");
        assert!(
            run(b"\x80\x02X\xff\xff\xff\xff.").is_err(),
            "string past the end"
        );
        assert!(
            run(b"\x80\x02\x8b\xff\xff\xff\xff.").is_err(),
            "negative LONG4"
        );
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
