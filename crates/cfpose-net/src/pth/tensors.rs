//! From the file to tensors: the two layouts `torch.save` writes (zip and legacy, see the
//! module docs of [`super`]) split into the main pickle and the bytes of each storage, and
//! those bytes turned into tch tensors with the stored dtype, shape, strides and offset.

use std::borrow::Cow;
use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::io::{Cursor, Read};

use tch::Tensor;

use super::objects::{Dtype, Obj, TensorSpec, Value};
use super::pickle::{PResult, Unpickler, op};

/// The number the legacy layout's first pickle holds (`torch.serialization.MAGIC_NUMBER`).
const LEGACY_MAGIC: u128 = 0x1950_a86a_20f9_469c_fc6c;
/// The legacy layout's protocol version (`torch.serialization.PROTOCOL_VERSION`).
const LEGACY_PROTOCOL_VERSION: i64 = 1001;
/// How a zip archive starts (a local file header).
const ZIP_MAGIC: &[u8] = b"PK\x03\x04";
/// Cap on an uncompressed `data.pkl`, so a forged zip entry cannot exhaust memory.
const MAX_PICKLE_BYTES: u64 = 1 << 30;

/// The layout of `bytes`, from their first bytes, read.
pub(super) fn load_layout(bytes: &[u8]) -> PResult<Loaded<'_>> {
    if bytes.starts_with(ZIP_MAGIC) {
        load_zip(bytes)
    } else if bytes.first() == Some(&op::PROTO) {
        load_legacy(bytes)
    } else {
        Err("neither a zip archive nor a legacy pickle: not a PyTorch checkpoint".into())
    }
}

/// The main pickle (its arena and top value) and the bytes of each storage it names.
#[derive(Debug)]
pub(super) struct Loaded<'a> {
    pub(super) pickle: Vec<Obj>,
    pub(super) top: Value,
    pub(super) storage_bytes: HashMap<String, Cow<'a, [u8]>>,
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

/// One flat tensor per (storage, dtype); the state dict's tensors are strided views of them,
/// so tensors that shared a storage when saved share one again.
#[derive(Debug, Default)]
pub(super) struct StorageTensors {
    flat: HashMap<(String, Dtype), Tensor>,
}

impl StorageTensors {
    pub(super) fn view(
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
