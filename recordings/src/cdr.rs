//! `ros2msg` schema texts and the CDR wire format.
//!
//! [`MsgSchema::parse`] reads a schema text as rosbag2 and Foxglove write it (the top-level
//! definition, then each dependency after a line of `=` and a `MSG: pkg/Name` line) and compiles
//! it; [`MsgSchema::decode`] turns a CDR payload (XCDR1 or plain XCDR2, either byte order) into a
//! [`Value`]. [`CdrWriter`] is the encoder our own writer uses.

use std::collections::HashMap;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::value::Value;

/// A primitive ROS 2 type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    /// `bool`
    Bool,
    /// `byte` (octet)
    Byte,
    /// `char` (uint8 in ROS 2)
    Char,
    /// `int8`
    I8,
    /// `uint8`
    U8,
    /// `int16`
    I16,
    /// `uint16`
    U16,
    /// `int32`
    I32,
    /// `uint32`
    U32,
    /// `int64`
    I64,
    /// `uint64`
    U64,
    /// `float32`
    F32,
    /// `float64`
    F64,
    /// `string` / `string<=N`
    String,
    /// `wstring` / `wstring<=N`
    WString,
}

impl Prim {
    fn from_name(name: &str) -> Option<Prim> {
        // Bounded strings: `string<=N`.
        let base = name.split("<=").next().unwrap_or(name);
        Some(match base {
            "bool" => Prim::Bool,
            "byte" | "octet" => Prim::Byte,
            "char" => Prim::Char,
            "int8" => Prim::I8,
            "uint8" => Prim::U8,
            "int16" => Prim::I16,
            "uint16" => Prim::U16,
            "int32" => Prim::I32,
            "uint32" => Prim::U32,
            "int64" => Prim::I64,
            "uint64" => Prim::U64,
            "float32" => Prim::F32,
            "float64" => Prim::F64,
            "string" => Prim::String,
            "wstring" => Prim::WString,
            _ => return None,
        })
    }

    /// Wire size (and natural alignment) for fixed-size primitives; strings report 4 (length).
    fn size(self) -> usize {
        match self {
            Prim::Bool | Prim::Byte | Prim::Char | Prim::I8 | Prim::U8 => 1,
            Prim::I16 | Prim::U16 => 2,
            Prim::I32 | Prim::U32 | Prim::F32 | Prim::String | Prim::WString => 4,
            Prim::I64 | Prim::U64 | Prim::F64 => 8,
        }
    }
}

/// The base of a field's type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Base {
    Prim(Prim),
    /// Index into [`MsgSchema::structs`].
    Struct(usize),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Arity {
    Single,
    Fixed(usize),
    /// Unbounded or bounded sequence (the bound does not change the wire format).
    Sequence,
}

#[derive(Debug, Clone)]
struct Field {
    name: Arc<str>,
    base: Base,
    arity: Arity,
}

#[derive(Debug, Clone)]
struct StructDef {
    name: String,
    fields: Vec<Field>,
}

/// A parsed and resolved `ros2msg` schema, ready to decode CDR payloads.
#[derive(Debug, Clone)]
pub struct MsgSchema {
    name: String,
    structs: Vec<StructDef>,
    root: usize,
}

/// Deepest nesting the decoder follows (ROS forbids recursive types; this is a second guard).
const MAX_DEPTH: usize = 64;

struct RawField {
    ty: String,
    name: String,
    line: usize,
}

fn normalize(full: &str) -> String {
    // `pkg/msg/Name` -> `pkg/Name`.
    let parts: Vec<&str> = full.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", name] => format!("{pkg}/{name}"),
        _ => full.to_string(),
    }
}

fn package_of(full: &str) -> &str {
    full.split('/').next().unwrap_or("")
}

impl MsgSchema {
    /// Parses `text`, the schema data of an MCAP schema record with encoding `ros2msg`, whose
    /// record name (`sensor_msgs/msg/JointState`) is `name`.
    ///
    /// # Errors
    /// [`Error::Schema`] naming the line, for a malformed field line, an unknown type or a
    /// recursive definition.
    pub fn parse(name: &str, text: &str) -> Result<MsgSchema> {
        let err = |line: usize, reason: String| Error::Schema {
            schema: name.to_string(),
            line,
            reason,
        };
        // Split into sections: (full name, fields).
        let mut sections: Vec<(String, Vec<RawField>)> = vec![(normalize(name), Vec::new())];
        for (i, raw_line) in text.lines().enumerate() {
            let lineno = i + 1;
            let line = raw_line.trim();
            if line.len() >= 3 && line.chars().all(|c| c == '=') {
                sections.push((String::new(), Vec::new()));
                continue;
            }
            if let Some(rest) = line.strip_prefix("MSG:") {
                let Some(section) = sections.last_mut() else {
                    return Err(err(lineno, "MSG: line before any section".into()));
                };
                section.0 = normalize(rest.trim());
                continue;
            }
            let code = line.split('#').next().unwrap_or("").trim();
            if code.is_empty() {
                continue;
            }
            let mut tokens = code.split_whitespace();
            let (Some(ty), Some(field)) = (tokens.next(), tokens.next()) else {
                return Err(err(lineno, format!("expected 'TYPE NAME', got '{code}'")));
            };
            // Constants: `TYPE NAME=VALUE` or `TYPE NAME = VALUE` take no wire space.
            if field.contains('=') || tokens.next().is_some_and(|t| t.starts_with('=')) {
                continue;
            }
            let Some(section) = sections.last_mut() else {
                return Err(err(lineno, "field before any section".into()));
            };
            section.1.push(RawField {
                ty: ty.to_string(),
                name: field.to_string(),
                line: lineno,
            });
        }
        // Drop sections a writer left empty and unnamed (e.g. trailing separator).
        let mut index: HashMap<String, usize> = HashMap::new();
        let mut kept: Vec<(String, Vec<RawField>)> = Vec::new();
        for (i, (full, fields)) in sections.into_iter().enumerate() {
            if i > 0 && full.is_empty() {
                if fields.is_empty() {
                    continue;
                }
                return Err(err(0, "a section after '===' has no 'MSG:' line".into()));
            }
            index.entry(full.clone()).or_insert(kept.len());
            kept.push((full, fields));
        }
        let mut structs = Vec::with_capacity(kept.len());
        for (full, fields) in &kept {
            let pkg = package_of(full);
            let mut out = Vec::with_capacity(fields.len());
            for f in fields {
                let (base_name, arity) = split_array(&f.ty)
                    .ok_or_else(|| err(f.line, format!("bad array syntax in type '{}'", f.ty)))?;
                let base = if let Some(p) = Prim::from_name(base_name) {
                    Base::Prim(p)
                } else {
                    let candidates = resolve_candidates(base_name, pkg);
                    let Some(idx) = candidates.iter().find_map(|c| index.get(c).copied()) else {
                        return Err(err(
                            f.line,
                            format!("unknown type '{base_name}' (no MSG: section defines it)"),
                        ));
                    };
                    Base::Struct(idx)
                };
                out.push(Field {
                    name: Arc::from(f.name.as_str()),
                    base,
                    arity,
                });
            }
            structs.push(StructDef {
                name: full.clone(),
                fields: out,
            });
        }
        let schema = MsgSchema {
            name: name.to_string(),
            structs,
            root: 0,
        };
        if let Some(s) = schema.recursive_type() {
            return Err(err(0, format!("type {s} is recursive")));
        }
        Ok(schema)
    }

    /// The first type reachable from the root that contains itself, if any.
    fn recursive_type(&self) -> Option<&str> {
        // 0 = unvisited, 1 = in progress, 2 = done.
        fn visit<'s>(s: &'s MsgSchema, i: usize, state: &mut [u8]) -> Option<&'s str> {
            match state[i] {
                1 => return Some(&s.structs[i].name),
                2 => return None,
                _ => {}
            }
            state[i] = 1;
            for f in &s.structs[i].fields {
                if let Base::Struct(j) = f.base
                    && let Some(name) = visit(s, j, state)
                {
                    return Some(name);
                }
            }
            state[i] = 2;
            None
        }
        let mut state = vec![0u8; self.structs.len()];
        visit(self, self.root, &mut state)
    }

    /// The schema name it was parsed with.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Names of the top-level fields, in order.
    pub fn field_names(&self) -> Vec<&str> {
        self.structs[self.root]
            .fields
            .iter()
            .map(|f| &*f.name)
            .collect()
    }

    /// Decodes one CDR payload (with its 4-byte encapsulation header).
    ///
    /// # Errors
    /// [`Error::Cdr`] with the byte offset for a short payload, an unsupported encapsulation,
    /// invalid UTF-8 or a sequence length larger than the payload.
    pub fn decode(&self, payload: &[u8]) -> Result<Value> {
        let mut r =
            CdrReader::new(payload).map_err(|(offset, reason)| self.cdr_err(offset, reason))?;
        self.decode_struct(self.root, &mut r, 0)
            .map_err(|(offset, reason)| self.cdr_err(offset, reason))
    }

    /// Decodes only the top-level fields named in `keep` (the others are skipped without
    /// allocating); the result has just those fields, in schema order.
    ///
    /// # Errors
    /// As [`MsgSchema::decode`].
    pub fn decode_fields(&self, payload: &[u8], keep: &[&str]) -> Result<Value> {
        let mut r =
            CdrReader::new(payload).map_err(|(offset, reason)| self.cdr_err(offset, reason))?;
        let def = &self.structs[self.root];
        let mut out = Vec::with_capacity(keep.len());
        let run = |r: &mut CdrReader<'_>, out: &mut Vec<(Arc<str>, Value)>| -> DecodeResult<()> {
            for f in &def.fields {
                if keep.contains(&&*f.name) {
                    let v = match f.arity {
                        Arity::Single => self.decode_base(f.base, r, 0)?,
                        Arity::Fixed(n) => self.decode_array(f.base, n, r, 0)?,
                        Arity::Sequence => {
                            let n = r.read_u32()? as usize;
                            self.decode_array(f.base, n, r, 0)?
                        }
                    };
                    out.push((f.name.clone(), v));
                } else {
                    self.skip_field(f, r, 0)?;
                }
            }
            Ok(())
        };
        run(&mut r, &mut out).map_err(|(offset, reason)| self.cdr_err(offset, reason))?;
        Ok(Value::Struct(out))
    }

    fn skip_field(&self, f: &Field, r: &mut CdrReader<'_>, depth: usize) -> DecodeResult<()> {
        let n = match f.arity {
            Arity::Single => 1,
            Arity::Fixed(n) => n,
            Arity::Sequence => r.read_u32()? as usize,
        };
        match f.base {
            Base::Prim(p) if !matches!(p, Prim::String | Prim::WString) => {
                if n > 0 {
                    // Align once, then the elements are contiguous.
                    r.take(0, p.size())?;
                    let bytes = n
                        .checked_mul(p.size())
                        .ok_or((r.pos, "array length overflow"))?;
                    r.take(bytes, 1)?;
                }
            }
            Base::Prim(p) => {
                if n > r.remaining() {
                    return Err((r.pos, "array length exceeds payload"));
                }
                for _ in 0..n {
                    let len = r.read_u32()? as usize;
                    let len = if p == Prim::WString {
                        len.checked_mul(4).ok_or((r.pos, "length overflow"))?
                    } else {
                        len
                    };
                    r.take(len, 1)?;
                }
            }
            Base::Struct(i) => {
                if n > r.remaining() {
                    return Err((r.pos, "array length exceeds payload"));
                }
                if depth > MAX_DEPTH {
                    return Err((r.pos, "nesting too deep"));
                }
                for _ in 0..n {
                    let def = &self.structs[i];
                    if def.fields.is_empty() {
                        if r.remaining() > 0 {
                            r.take(1, 1)?;
                        }
                        continue;
                    }
                    for g in &def.fields {
                        self.skip_field(g, r, depth + 1)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn cdr_err(&self, offset: usize, reason: &'static str) -> Error {
        Error::Cdr {
            schema: self.name.clone(),
            offset,
            reason,
        }
    }

    fn decode_struct(
        &self,
        idx: usize,
        r: &mut CdrReader<'_>,
        depth: usize,
    ) -> DecodeResult<Value> {
        if depth > MAX_DEPTH {
            return Err((r.pos, "nesting too deep"));
        }
        let def = &self.structs[idx];
        if def.fields.is_empty() {
            // rosidl gives empty messages one `uint8 structure_needs_at_least_one_member`.
            if r.remaining() > 0 {
                r.read_prim(Prim::U8)?;
            }
            return Ok(Value::Struct(Vec::new()));
        }
        let mut out = Vec::with_capacity(def.fields.len());
        for f in &def.fields {
            let v = match f.arity {
                Arity::Single => self.decode_base(f.base, r, depth)?,
                Arity::Fixed(n) => self.decode_array(f.base, n, r, depth)?,
                Arity::Sequence => {
                    let n = r.read_u32()? as usize;
                    self.decode_array(f.base, n, r, depth)?
                }
            };
            out.push((f.name.clone(), v));
        }
        Ok(Value::Struct(out))
    }

    fn decode_array(
        &self,
        base: Base,
        n: usize,
        r: &mut CdrReader<'_>,
        depth: usize,
    ) -> DecodeResult<Value> {
        // Every element takes at least one byte: a length larger than what is left is corrupt,
        // and checking it first keeps a hostile length from allocating.
        let min = match base {
            Base::Prim(p) => p.size(),
            Base::Struct(_) => 1,
        };
        if n.saturating_mul(min) > r.remaining() {
            return Err((r.pos, "array length exceeds payload"));
        }
        let mut items = Vec::with_capacity(n);
        for _ in 0..n {
            items.push(self.decode_base(base, r, depth)?);
        }
        Ok(Value::Array(items))
    }

    fn decode_base(&self, base: Base, r: &mut CdrReader<'_>, depth: usize) -> DecodeResult<Value> {
        match base {
            Base::Prim(p) => r.read_prim(p),
            Base::Struct(i) => self.decode_struct(i, r, depth + 1),
        }
    }
}

fn resolve_candidates(name: &str, pkg: &str) -> Vec<String> {
    if name.contains('/') {
        return vec![normalize(name)];
    }
    let mut c = vec![format!("{pkg}/{name}")];
    match name {
        "Header" => c.push("std_msgs/Header".into()),
        "time" | "Time" => c.push("builtin_interfaces/Time".into()),
        "duration" | "Duration" => c.push("builtin_interfaces/Duration".into()),
        _ => {}
    }
    c.push(name.to_string());
    c
}

/// `float64[3]` -> (`float64`, Fixed(3)); `int32[]`, `int32[<=5]` -> Sequence.
fn split_array(ty: &str) -> Option<(&str, Arity)> {
    let Some(open) = ty.find('[') else {
        return Some((ty, Arity::Single));
    };
    let inner = ty[open + 1..].strip_suffix(']')?;
    let base = &ty[..open];
    if inner.is_empty() || inner.starts_with("<=") {
        if let Some(bound) = inner.strip_prefix("<=") {
            bound.parse::<usize>().ok()?;
        }
        return Some((base, Arity::Sequence));
    }
    Some((base, Arity::Fixed(inner.parse().ok()?)))
}

type DecodeResult<T> = std::result::Result<T, (usize, &'static str)>;

struct CdrReader<'a> {
    /// The payload after the 4-byte encapsulation header; alignment is relative to its start.
    data: &'a [u8],
    pos: usize,
    little: bool,
    /// Largest alignment: 8 for XCDR1, 4 for XCDR2.
    max_align: usize,
}

impl<'a> CdrReader<'a> {
    fn new(payload: &'a [u8]) -> DecodeResult<Self> {
        let Some((header, data)) = payload.split_first_chunk::<4>() else {
            return Err((0, "payload shorter than the 4-byte encapsulation header"));
        };
        let (little, max_align) = match (header[0], header[1]) {
            (0, 0) => (false, 8),
            (0, 1) => (true, 8),
            (0, 6) => (false, 4),
            (0, 7) => (true, 4),
            _ => return Err((0, "unsupported CDR encapsulation (only plain CDR / CDR2)")),
        };
        Ok(CdrReader {
            data,
            pos: 0,
            little,
            max_align,
        })
    }

    fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    fn take(&mut self, n: usize, align: usize) -> DecodeResult<&'a [u8]> {
        let a = align.min(self.max_align);
        let start = self.pos.div_ceil(a) * a;
        let end = start
            .checked_add(n)
            .ok_or((self.pos + 4, "length overflow"))?;
        let Some(bytes) = self.data.get(start..end) else {
            return Err((self.pos + 4, "payload ends inside a field"));
        };
        self.pos = end;
        Ok(bytes)
    }

    fn fixed<const N: usize>(&mut self) -> DecodeResult<[u8; N]> {
        let b = self.take(N, N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    fn read_u32(&mut self) -> DecodeResult<u32> {
        Ok(u32::from_le_bytes(self.fixed::<4>()?))
    }

    fn read_prim(&mut self, p: Prim) -> DecodeResult<Value> {
        Ok(match p {
            Prim::Bool => Value::Bool(self.fixed::<1>()?[0] != 0),
            Prim::Byte | Prim::Char | Prim::U8 => Value::UInt(u64::from(self.fixed::<1>()?[0])),
            Prim::I8 => Value::Int(i64::from(i8::from_le_bytes(self.fixed::<1>()?))),
            Prim::I16 => Value::Int(i64::from(i16::from_le_bytes(self.fixed::<2>()?))),
            Prim::U16 => Value::UInt(u64::from(u16::from_le_bytes(self.fixed::<2>()?))),
            Prim::I32 => Value::Int(i64::from(i32::from_le_bytes(self.fixed::<4>()?))),
            Prim::U32 => Value::UInt(u64::from(u32::from_le_bytes(self.fixed::<4>()?))),
            Prim::I64 => Value::Int(i64::from_le_bytes(self.fixed::<8>()?)),
            Prim::U64 => Value::UInt(u64::from_le_bytes(self.fixed::<8>()?)),
            Prim::F32 => Value::Float(f64::from(f32::from_le_bytes(self.fixed::<4>()?))),
            Prim::F64 => Value::Float(f64::from_le_bytes(self.fixed::<8>()?)),
            Prim::String => {
                let n = self.read_u32()? as usize;
                let at = self.pos + 4;
                let bytes = self.take(n, 1)?;
                // The length counts the terminating NUL; tolerate writers that omit it.
                let bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
                match std::str::from_utf8(bytes) {
                    Ok(s) => Value::String(s.to_string()),
                    Err(_) => return Err((at, "string is not UTF-8")),
                }
            }
            Prim::WString => {
                // Fast-CDR: a u32 count of 32-bit code units.
                let n = self.read_u32()? as usize;
                if n.saturating_mul(4) > self.remaining() {
                    return Err((self.pos + 4, "wstring length exceeds payload"));
                }
                let mut s = String::with_capacity(n);
                for _ in 0..n {
                    let c = u32::from_le_bytes(self.fixed::<4>()?);
                    if c != 0 {
                        s.push(char::from_u32(c).unwrap_or(char::REPLACEMENT_CHARACTER));
                    }
                }
                Value::String(s)
            }
        })
    }
}

/// A little-endian XCDR1 encoder (what rclcpp's Fast-DDS publishes), used by our writer.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// Starts a payload (writes the `00 01 00 00` CDR_LE encapsulation header) reusing `buf`.
    pub fn new(mut buf: Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&[0, 1, 0, 0]);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = pos.div_ceil(n) * n - pos;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }

    /// `bool`
    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.buf.push(u8::from(v));
        self
    }
    /// `uint8`
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }
    /// `int32`
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `uint32`
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `uint64`
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `float64`
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `string` (length including the NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }
    /// `string[]`
    pub fn string_seq<S: AsRef<str>>(&mut self, items: &[S]) -> &mut Self {
        self.u32(u32::try_from(items.len()).unwrap_or(u32::MAX));
        for s in items {
            self.string(s.as_ref());
        }
        self
    }
    /// `float64[]`
    pub fn f64_seq(&mut self, items: &[f64]) -> &mut Self {
        self.u32(u32::try_from(items.len()).unwrap_or(u32::MAX));
        for &v in items {
            self.f64(v);
        }
        self
    }
    /// `builtin_interfaces/Time` from nanoseconds since the epoch.
    pub fn time(&mut self, t_ns: u64) -> &mut Self {
        let sec = i32::try_from(t_ns / 1_000_000_000).unwrap_or(i32::MAX);
        self.i32(sec).u32((t_ns % 1_000_000_000) as u32)
    }
    /// `std_msgs/Header`.
    pub fn header(&mut self, t_ns: u64, frame_id: &str) -> &mut Self {
        self.time(t_ns).string(frame_id)
    }
    /// The finished payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
    /// The payload so far.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrays_and_bounds() {
        assert_eq!(
            split_array("float64[3]"),
            Some(("float64", Arity::Fixed(3)))
        );
        assert_eq!(split_array("int32[]"), Some(("int32", Arity::Sequence)));
        assert_eq!(split_array("int32[<=5]"), Some(("int32", Arity::Sequence)));
        assert_eq!(
            split_array("string<=10[<=3]"),
            Some(("string<=10", Arity::Sequence))
        );
        assert_eq!(split_array("int32[x]"), None);
    }

    #[test]
    fn nested_and_constants() {
        let text = "uint8 A=1\nstring S = \"x#y\"\nInner inner # c\nInner[2] two\n\
                    ================================================================================\n\
                    MSG: pkg/Inner\nfloat64 x 0.5\nstring<=4 s\n";
        let s = MsgSchema::parse("pkg/msg/Outer", text).unwrap();
        assert_eq!(s.field_names(), vec!["inner", "two"]);
        let mut w = CdrWriter::new(Vec::new());
        for (x, st) in [(1.0, "a"), (2.0, "bb"), (3.0, "")] {
            w.f64(x).string(st);
        }
        let v = s.decode(w.bytes()).unwrap();
        assert_eq!(v.path("two.1.x"), Some(&Value::Float(3.0)));
        assert_eq!(v.path("inner.s").and_then(Value::as_str), Some("a"));
    }

    #[test]
    fn recursive_and_unknown_types_are_errors() {
        let rec = "Node next\n===\nMSG: pkg/Node\nNode next\n";
        assert!(MsgSchema::parse("pkg/msg/Node", rec).is_err());
        assert!(MsgSchema::parse("pkg/msg/X", "Missing m\n").is_err());
    }

    #[test]
    fn hostile_lengths_do_not_allocate() {
        let s = MsgSchema::parse("pkg/msg/X", "float64[] v\n").unwrap();
        let mut w = CdrWriter::new(Vec::new());
        w.u32(u32::MAX);
        assert!(s.decode(w.bytes()).is_err());
        assert!(s.decode(&[0, 1]).is_err());
        assert!(s.decode(&[9, 9, 0, 0]).is_err());
    }

    #[test]
    fn decode_fields_matches_full_decode() {
        let text = "string s\nuint8 a\nInner[] xs\nfloat64 b\nstring[] names\nfloat64[] v\n===\nMSG: pkg/Inner\nstring t\nfloat64 y\n";
        let s = MsgSchema::parse("pkg/msg/X", text).unwrap();
        let mut w = CdrWriter::new(Vec::new());
        w.string("hello")
            .u8(3)
            .u32(2)
            .string("i")
            .f64(1.0)
            .string("jj")
            .f64(2.0)
            .f64(9.5);
        w.string_seq(&["a", "bcd"]).f64_seq(&[1.0, 2.0]);
        let full = s.decode(w.bytes()).unwrap();
        let part = s.decode_fields(w.bytes(), &["b", "v"]).unwrap();
        assert_eq!(part.field("b"), full.field("b"));
        assert_eq!(part.field("v"), full.field("v"));
        assert_eq!(part.field("s"), None);
    }

    #[test]
    fn big_endian_and_cdr2() {
        let s = MsgSchema::parse("pkg/msg/X", "uint8 a\nfloat64 b\n").unwrap();
        // XCDR1 BE: u8 then pad to 8.
        let mut be = vec![0, 0, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0];
        be.extend_from_slice(&2.5f64.to_be_bytes());
        assert_eq!(s.decode(&be).unwrap().path("b"), Some(&Value::Float(2.5)));
        // XCDR2 LE: 8-byte values align to 4.
        let mut le2 = vec![0, 7, 0, 0, 7, 0, 0, 0];
        le2.extend_from_slice(&2.5f64.to_le_bytes());
        assert_eq!(s.decode(&le2).unwrap().path("b"), Some(&Value::Float(2.5)));
    }
}
