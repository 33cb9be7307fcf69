//! The pickle machine: the opcodes a `torch.save` pickle uses (protocols 2–5), run on a
//! stack with marks, a memo and an arena of containers. Calls and persistent ids go to
//! [`super::objects`], which builds only the values it knows.

use std::collections::HashMap;
use std::rc::Rc;

use super::objects::{Obj, StorageRef, Value, lookup_global};

/// Errors inside the reader are plain messages; the public functions add the path.
pub(super) type PResult<T> = Result<T, String>;

/// The highest pickle protocol there is (Python 3.8+).
const MAX_PICKLE_PROTOCOL: u8 = 5;

/// The opcodes handled (names as in CPython's `pickletools`).
pub(super) mod op {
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
pub(super) struct Unpickler<'a> {
    data: &'a [u8],
    /// Just past the last opcode run (past the STOP once [`Self::load`] returned).
    pub(super) pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    /// The containers built, referenced by index from [`Value::Obj`].
    pub(super) objs: Vec<Obj>,
    /// Storages named by persistent ids (`None` where the pickle may not name any).
    pub(super) storages: Option<HashMap<String, Rc<StorageRef>>>,
}

impl<'a> Unpickler<'a> {
    pub(super) fn new(data: &'a [u8], allow_storages: bool) -> Self {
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
    pub(super) fn load(&mut self) -> PResult<Value> {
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

    pub(super) fn tuple_items(&self, value: &Value, what: &str) -> PResult<Vec<Value>> {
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
}

#[cfg(test)]
pub(super) mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    pub(in crate::pth) fn run(pickle: &[u8]) -> PResult<(Value, Vec<Obj>)> {
        let mut up = Unpickler::new(pickle, true);
        let value = up.load()?;
        assert_eq!(up.pos, pickle.len(), "STOP is the last byte");
        Ok((value, up.objs))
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
}
